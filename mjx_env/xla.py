"""Process-wide JAX settings that must be in place before JAX is first imported.

jax 0.10's CPU backend can deadlock in vmapped MJX steps (a `device_get` that never returns,
from 64 worlds up with joint frictionloss) unless XLA's concurrency-optimized CPU scheduler is
off. `prepare_jax()` adds that flag to `XLA_FLAGS` (keeping any flags already there, e.g. GPU
ones; it only touches the CPU backend) and sets the `MUJOCO_GL` default
(`assets.gl.default_mujoco_gl`: EGL where libEGL is installed). Every entry point calls it:
`bottlefarm`, `mjx_env.make`, the tests.
"""

from __future__ import annotations

import os
import sys
import warnings

from bottlefarm.assets.gl import default_mujoco_gl

CPU_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"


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
