"""Process-wide JAX settings that must be in place before JAX is first imported.

jax 0.10's CPU backend can deadlock in vmapped MJX steps (a `device_get` that never returns,
from 64 worlds up with joint frictionloss) unless XLA's concurrency-optimized CPU scheduler is
off. `prepare_jax()` adds that flag to `XLA_FLAGS` (keeping any flags already there, e.g. GPU
ones; it only touches the CPU backend) and sets the `MUJOCO_GL` default
(`assets.gl.default_mujoco_gl`: EGL where libEGL is installed). Every entry point calls it:
`bottlefarm`, `mjx_env.make`, the tests.

`HOST_COMPILER_OPTIONS` are the XLA options of every program this project compiles for a CPU.
"""

from __future__ import annotations

import os
import sys
import warnings

from bottlefarm.assets.gl import default_mujoco_gl

CPU_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"

HOST_COMPILER_OPTIONS = {"xla_backend_optimization_level": 1}
"""XLA options of the programs compiled for a CPU (the farm's init everywhere, its chunk and the
evaluations' env steps where no accelerator is seen): LLVM at -O1 instead of XLA's default -O3.
These programs compile markedly faster and run about as fast, and a short CPU sweep or
evaluation spends more of its time compiling than stepping."""


def host_compiler_options() -> dict | None:
    """`HOST_COMPILER_OPTIONS` where JAX's default backend is the CPU, else None (XLA's
    defaults for the accelerator)."""
    import jax

    return dict(HOST_COMPILER_OPTIONS) if jax.default_backend() == "cpu" else None


def prepare_jax() -> bool:
    """Set the flags above unless JAX is already imported (then warn if the CPU flag is
    missing: it can no longer take effect). Returns True when the flags are in effect."""
    default_mujoco_gl()
    flags = os.environ.get("XLA_FLAGS", "")
    has_flag = "xla_cpu_enable_concurrency_optimized_scheduler" in flags
    if "jax" in sys.modules:
        if not has_flag:
            warnings.warn(f"JAX was imported before mjx_env.xla.prepare_jax(): vmapped MJX on the "
                          f"CPU may hang; export XLA_FLAGS={CPU_SCHEDULER_FLAG}", stacklevel=2)
        return has_flag
    if not has_flag:
        os.environ["XLA_FLAGS"] = f"{flags} {CPU_SCHEDULER_FLAG}".strip()
    return True
