"""`TaskConfig.integrator`: at the studies' coarse step (1/120 s, 12 substeps) Euler lets the arms
ring and sag, implicitfast keeps them where 4 ms does (CPU twin, force control off)."""

import mujoco
import numpy as np
import pytest

from bottlefarm import mjx_env

COARSE = dict(timestep_s=1 / 120, n_substeps=12, force_control=False)


def _right_height_mm(**overrides) -> float:
    """Mean right gripper height change (mm) over the first 12 steps of the opening action
    (1, -1), while the thread still holds the cap."""
    env = mjx_env.make_gym("unscrew_thread", **overrides)
    obs, _ = env.reset(seed=0)
    z0, dz = obs.reshape(2, 3, 4)[1, 2, 3], []
    for _ in range(12):
        obs, *_ = env.step(np.array([1.0, -1.0]))
        dz.append(obs.reshape(2, 3, 4)[1, 2, 3] - z0)
    return float(np.mean(dz)) * 1e3


def test_implicitfast_tracks_at_the_coarse_step_and_euler_sags():
    implicit = _right_height_mm(integrator="implicitfast", **COARSE)
    euler = _right_height_mm(integrator="euler", **COARSE)
    assert abs(implicit) < 0.6, implicit  # about 0.3 mm, as at 4 ms
    assert euler < -1.0, euler  # about 1.5 mm low from the first step on


@pytest.mark.parametrize("name, value", [("euler", mujoco.mjtIntegrator.mjINT_EULER),
                                         ("implicitfast", mujoco.mjtIntegrator.mjINT_IMPLICITFAST)])
def test_the_integrator_reaches_both_models(name, value):
    env = mjx_env.make("unscrew_thread", integrator=name)
    assert env.mj_model.opt.integrator == value
    assert mjx_env.make_gym("unscrew_thread", integrator=name).unwrapped.sim.model.opt.integrator == value
