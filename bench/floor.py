"""The physics floor of a study: its physics steps at bare `mjx.step`'s rate.

`bare_rate(env, n_worlds, sharding)` times `jit(vmap(n_substeps x mjx.step))` on the env's own
MJX model as its substeps step it (`physics_model`: sensors off) at `n_worlds` worlds (the width
one farm program steps: slots x envs per run), from the env's reset pose with every actuator's
target moving `CTRL_STEP` per control step (resting arms let the solver exit early, which would
flatter the floor). The first call (compile and warm-up) is not timed; then `n_calls` control
steps are. `floor(...)` turns it into the study's floor: physics steps / bare rate, and the
ratio wall-clock / floor.

In kinematic mode the env runs no `mjx.step` at all (the arms jump to their IK targets), so
its floor is what the dynamic env would need at least, and its ratio may be below 1.
"""

from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from mujoco import mjx

CTRL_STEP = 1e-3
"""Change of every actuator's target per control step in the bare loop (ctrl units: rad)."""


def physics_model(env: Any) -> mjx.Model:
    """The env's MJX model as its physics substeps step it: with the sensors off (the env reads
    its one sensor, the right wrist's force, once per control step, after the last substep)."""
    m = env.mjx_model
    return m.replace(opt=m.opt.replace(disableflags=m.opt.disableflags | mjx.DisableBit.SENSOR))


def bare_substeps(env: Any) -> Any:
    """One world's control step of bare physics, `Data -> Data`: the env's `n_substeps` of
    `mjx.step` on `physics_model(env)` (vmap it for a batch)."""
    model, n_sub = physics_model(env), env.cfg.n_substeps
    return lambda d: jax.lax.fori_loop(0, n_sub, lambda _, dd: mjx.step(model, dd), d)


def bare_data(env: Any, n_worlds: int, sharding: NamedSharding | None = None) -> mjx.Data:
    """The env's reset pose as `n_worlds` worlds of `mjx.Data` (sharded over the leading axis
    with `sharding`; None: one device): where the bare loop starts."""
    one = jax.jit(env.reset)(jax.random.PRNGKey(0)).pipeline_state
    put = (lambda x: jax.device_put(x, sharding)) if sharding is not None else jnp.asarray
    return jax.tree_util.tree_map(lambda x: put(np.broadcast_to(np.asarray(x), (n_worlds, *np.shape(x)))), one)


def bare_rate(env: Any, n_worlds: int, sharding: NamedSharding | None = None,
              n_calls: int = 5) -> dict[str, float]:
    """Bare `mjx.step` physics steps/s at `n_worlds` worlds, sharded like the farm's runs axis
    (`sharding`, leading axis; None: one device). Returns {"bare_rate_steps_per_s",
    "bare_compile_s", "bare_timed_s", "bare_calls"}."""
    n_sub, substeps = env.cfg.n_substeps, bare_substeps(env)
    data = bare_data(env, n_worlds, sharding)

    def physics(d):
        return substeps(d.replace(ctrl=d.ctrl + CTRL_STEP))

    step = jax.jit(jax.vmap(physics))
    t0 = time.perf_counter()
    data = jax.block_until_ready(step(data))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(n_calls):
        data = step(data)
    jax.block_until_ready(data)
    timed_s = time.perf_counter() - t0
    return {"bare_rate_steps_per_s": n_worlds * n_sub * n_calls / timed_s, "bare_compile_s": compile_s,
            "bare_timed_s": timed_s, "bare_calls": n_calls}


def floor(physics_steps: int, rate: float, wall_s: float) -> dict[str, float]:
    """The floor (s) of `physics_steps` at `rate` steps/s and the ratio `wall_s` / floor."""
    floor_s = physics_steps / rate
    return {"physics_steps": int(physics_steps), "bare_rate_steps_per_s": float(rate),
            "floor_s": floor_s, "ratio": wall_s / floor_s}
