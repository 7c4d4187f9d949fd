"""The unscrew task: MJX envs (`make`), a CPU MuJoCo twin (`make_gym`), shared definition (`task`).

Importing this package (or `task`) does not import JAX; `make` does.
"""

from __future__ import annotations

from bottlefarm.mjx_env.task import ENV_NAMES


def make(name: str, **overrides):
    """An MJX env by name; `overrides` are `mjx_env.task.TaskConfig` fields.

    `unscrew`: the paper's training setup (no bottle model). `unscrew_thread`: bottle, cap on
    its helical thread, Z force control of the right gripper (Eq. 2).
    """
    if name not in ENV_NAMES:
        raise ValueError(f"unknown env {name!r}; expected one of {ENV_NAMES}")
    from bottlefarm.mjx_env import task
    from bottlefarm.mjx_env.xla import prepare_jax

    prepare_jax()  # before the first JAX import (see mjx_env/xla.py)
    from bottlefarm.mjx_env.unscrew import UnscrewEnv

    return UnscrewEnv(name, task.make_task_config(**overrides))


def jit_batched(env, width: int, short_run: bool = False) -> tuple:
    """`(env, reset, step, width)`: `env`'s reset and step jitted and vmapped over `width`
    worlds, as the evaluations' `batched` arguments take them (one compile serves every batch
    of that width); compiled with `xla.HOST_COMPILER_OPTIONS` on a CPU, or with
    `xla.SHORT_RUN_COMPILER_OPTIONS` if `short_run` (a few episodes in all)."""
    import jax

    from bottlefarm.mjx_env.xla import host_compiler_options

    options = host_compiler_options(short_run)
    return (env, jax.jit(jax.vmap(env.reset), compiler_options=options),
            jax.jit(env.step_batch, compiler_options=options), width)


def make_gym(name: str, **overrides):
    """The CPU MuJoCo twin of `make(name)` as a Gymnasium env."""
    if name not in ENV_NAMES:
        raise ValueError(f"unknown env {name!r}; expected one of {ENV_NAMES}")
    from bottlefarm.mjx_env import task
    from bottlefarm.mjx_env.gym_env import UnscrewGymEnv

    return UnscrewGymEnv(name, task.make_task_config(**overrides))
