"""The physics floor times the physics the env steps: `bench.floor.physics_model` stepped bare
moves the worlds as the env's own substeps do."""

from __future__ import annotations

import jax
import numpy as np
from mujoco import mjx

from bottlefarm import mjx_env
from bottlefarm.bench import floor


def test_bare_physics_is_the_envs_substeps():
    env = mjx_env.make("unscrew", n_substeps=3)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    d = state.pipeline_state
    d = d.replace(ctrl=d.ctrl + 0.05)  # moving targets: the servos and the solver do work
    ours = jax.jit(lambda d: env._substeps(env.state_world(state.info), d, batched=False))(d)
    model = floor.physics_model(env)
    bare = jax.jit(lambda d: jax.lax.fori_loop(0, 3, lambda _, dd: mjx.step(model, dd), d))(d)
    assert float(np.abs(np.asarray(d.qpos) - np.asarray(bare.qpos)).max()) > 1e-4  # it moved
    np.testing.assert_allclose(np.asarray(bare.qpos), np.asarray(ours.qpos), atol=1e-6)
    np.testing.assert_allclose(np.asarray(bare.qvel), np.asarray(ours.qvel), atol=1e-4)
    # Sensors off as in the substeps; everything else of the env's model as it is.
    assert model.opt.disableflags & mjx.DisableBit.SENSOR
    assert model.opt.replace(disableflags=env.mjx_model.opt.disableflags) == env.mjx_model.opt
