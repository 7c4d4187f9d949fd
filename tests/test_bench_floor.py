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
    bare = jax.jit(floor.bare_substeps(env))(d)
    assert float(np.abs(np.asarray(d.qpos) - np.asarray(bare.qpos)).max()) > 1e-4  # it moved
    np.testing.assert_allclose(np.asarray(bare.qpos), np.asarray(ours.qpos), atol=1e-6)
    np.testing.assert_allclose(np.asarray(bare.qvel), np.asarray(ours.qvel), atol=1e-4)
    # Sensors off as in the substeps; everything else of the env's model as it is.
    assert model.opt.disableflags & mjx.DisableBit.SENSOR
    assert model.opt.replace(disableflags=env.mjx_model.opt.disableflags) == env.mjx_model.opt


def _farm(mode: str):
    """What `bench.farm._floor` reads of a farm: its env, width and sharding."""
    from types import SimpleNamespace

    env = SimpleNamespace(cfg=SimpleNamespace(mode=mode, n_substeps=12))
    return SimpleNamespace(env=env, n_slots=4, cfg=SimpleNamespace(ppo=SimpleNamespace(n_envs=8)), sharding=None)


def test_a_kinematic_study_has_no_physics_floor(monkeypatch):
    """The kinematic mode steps no physics: 0 physics steps and no floor or ratio, and bare
    `mjx.step` is not timed for it; a dynamic study's floor is its physics steps at the bare rate."""
    from bottlefarm.bench import farm as bench_farm

    timed = []

    def bare_rate(env, n_worlds, sharding=None):
        timed.append(n_worlds)
        return {"bare_rate_steps_per_s": 2.0e6, "bare_compile_s": 1.0, "bare_timed_s": 0.5, "bare_calls": 5}

    monkeypatch.setattr(floor, "bare_rate", bare_rate)
    kin = bench_farm._floor(_farm("kinematic"), env_steps=1000, wall_s=10.0)
    assert kin["physics_steps"] == 0 and kin["floor_s"] is None and kin["ratio"] is None and not timed
    dyn = bench_farm._floor(_farm("dynamic"), env_steps=1000, wall_s=10.0)
    assert timed == [32] and dyn["physics_steps"] == 12_000 and dyn["n_substeps"] == 12
    assert dyn["floor_s"] == 12_000 / 2.0e6 and dyn["ratio"] == 10.0 / dyn["floor_s"]
