"""Process-wide JAX settings that must be in place before JAX is first imported.

jax 0.10's CPU backend can deadlock in vmapped MJX steps (a `device_get` that never returns,
from 64 worlds up with joint frictionloss) unless XLA's concurrency-optimized CPU scheduler is
off. `prepare_jax()` adds that flag to `XLA_FLAGS` (keeping any flags already there, e.g. GPU
ones; it only touches the CPU backend) and sets the `MUJOCO_GL` default
(`assets.gl.default_mujoco_gl`: EGL where libEGL is installed). Every entry point calls it:
`bottlefarm`, `mjx_env.make`, the tests.

`HOST_COMPILER_OPTIONS` are the XLA options of the programs this project compiles for a CPU
(`SHORT_RUN_COMPILER_OPTIONS` of those that run once or step only a few dozen times);
`split_host_cpu` gives a sweep trained without an accelerator one JAX device per core.
"""

from __future__ import annotations

import os
import sys
import warnings

from bottlefarm.assets.gl import default_mujoco_gl

CPU_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"

HOST_COMPILER_OPTIONS = {"xla_backend_optimization_level": 1}
"""XLA options of the programs compiled for a CPU (the farm's chunk and the evaluations' env
steps where no accelerator is seen): LLVM at -O1 instead of XLA's default -O3.
These programs compile markedly faster and run about as fast, and a short CPU sweep or
evaluation spends more of its time compiling than stepping."""


SHORT_RUN_COMPILER_OPTIONS = {"xla_backend_optimization_level": 0}
"""XLA options of CPU programs that run once or only a few dozen steps (the farm's init, on the
host CPU whatever the accelerator; the sim side of a gap: a few episodes of ~20 control steps):
LLVM at -O0. The gap's env reset and step then compile in 5.8 s instead of 9.0 s for 10 episodes
on a 2-core CPU; stepping is slower, which only a longer evaluation (a robustness grid) would
notice."""


def host_compiler_options(short_run: bool = False) -> dict | None:
    """`HOST_COMPILER_OPTIONS` (`SHORT_RUN_COMPILER_OPTIONS` if `short_run`) where JAX's default
    backend is the CPU, else None (XLA's defaults for the accelerator)."""
    import jax

    if jax.default_backend() != "cpu":
        return None
    return dict(SHORT_RUN_COMPILER_OPTIONS if short_run else HOST_COMPILER_OPTIONS)


_warned = False


def prepare_jax() -> bool:
    """Set the flags above unless JAX is already imported (then warn if the CPU flag is
    missing: it can no longer take effect). Returns True when the flags are in effect."""
    global _warned
    default_mujoco_gl()
    flags = os.environ.get("XLA_FLAGS", "")
    has_flag = "xla_cpu_enable_concurrency_optimized_scheduler" in flags
    if "jax" in sys.modules:
        if not has_flag and not _warned:  # once per process, not at every entry point
            _warned = True
            warnings.warn(f"JAX was imported before bottlefarm (mjx_env.xla.prepare_jax): vmapped MJX on the "
                          f"CPU may hang; import bottlefarm's modules before jax, or export "
                          f"XLA_FLAGS={CPU_SCHEDULER_FLAG}", stacklevel=2)
        return has_flag
    if not has_flag:
        os.environ["XLA_FLAGS"] = f"{flags} {CPU_SCHEDULER_FLAG}".strip()
    return True


def split_host_cpu(max_devices: int) -> int | None:
    """Split this host's CPU into min(cores, `max_devices`) JAX devices before JAX's backends
    start, so that without an accelerator the farm shards its runs over the cores: each device
    steps its runs in a thread of its own, where one device's programs keep little more than one
    core busy (on 2 cores the quick sweep's chunks take about 55 % of the time). The runs'
    results agree with one device's to float32 rounding (`train.farm`), which a long training
    can amplify. `train.sweep.cpu_device_limit` says how many a sweep may use.

    Leaves the count alone (returns None) where the user set one (`JAX_NUM_CPU_DEVICES`, XLA's
    `--xla_force_host_platform_device_count`) or JAX's backends have started already (a caller
    that used JAX before, such as a test process); with an accelerator the extra CPU devices
    stay idle. Returns the count set."""
    chosen = "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "")
    if chosen or os.environ.get("JAX_NUM_CPU_DEVICES"):
        return None
    count = max(1, min(len(os.sched_getaffinity(0)), max_devices))
    import jax

    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError:  # "should be updated before backends are initialized"
        return None
    return count
