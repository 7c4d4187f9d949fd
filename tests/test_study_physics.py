"""The studies' physics (configs/paper.yaml's step and integrator) against the 4 ms reference: the
arms track without ringing, the thread holds Eq. 1, and MJX agrees with the CPU twin there."""

import jax
import mujoco
import numpy as np
import pytest

from bottlefarm import mjx_env
from bottlefarm.train import sweep
from tests.test_thread import PITCHES_MM_PER_TURN, TOL, _grid, cpu_twin_worst_error, thread_ratios
from tests.test_twin import twin_gap

# The physics keys of the shipped study (timestep, substeps, integrator); the DR ranges stay out,
# each test sets its world.
STUDY = {k: v for k, v in sweep.load_sweep("paper").env_overrides.items()
         if k in ("timestep_s", "n_substeps", "integrator")}
OPENING = np.array([1.0, -1.0])
HALF = np.array([0.4, -0.4])


def test_the_study_configs_name_their_physics():
    assert STUDY["integrator"] == "implicitfast" and STUDY["n_substeps"] * STUDY["timestep_s"] == pytest.approx(0.1)
    for name in ("paper_nominal", "paper_full_dr"):
        overrides = sweep.load_sweep(name).env_overrides
        assert {k: overrides[k] for k in STUDY} == STUDY, name


def _trace(action, steps=15, **overrides):
    """Per control step: relative angle (rad), left and right gripper height change (mm), and
    whether any arm joint's actuator force sits at its effort limit at the step's end."""
    env = mjx_env.make_gym("unscrew_thread", **overrides)
    env.reset(options={"pitch_m_per_rad": 2.7e-3 / (2 * np.pi), "friction_nm": 0.3})
    sim = env.unwrapped.sim
    m, d = sim.model, sim.data
    joints = m.actuator_trnid[np.concatenate([sim.ids.left.ctrl, sim.ids.right.ctrl]), 0]
    dofs, limits = m.jnt_dofadr[joints], m.jnt_actfrcrange[joints, 1]
    z0 = {s: sim.grippers[s].p[2] for s in ("left", "right")}
    rows = []
    for _ in range(steps):
        _, _, _, _, info = env.step(action)
        rows.append((info["relative_angle"], *(1e3 * (sim.grippers[s].p[2] - z0[s]) for s in ("left", "right")),
                     np.any(np.abs(d.qfrc_actuator[dofs]) >= 0.999 * limits)))
    return np.array(rows)


@pytest.mark.parametrize("action", [OPENING, HALF], ids=["opening", "half"])
def test_studies_step_tracks_the_4ms_reference(action):
    """Up to the left wrist's joint limit (step 13 of the opening, `README` "Known limits"), the
    grippers' angle within 0.15 rad and their heights within 2.5 mm of 25 x 4 ms (measured 0.08
    rad and 1.1 mm; Euler at 1/120 s ends 19 mm low)."""
    ref = _trace(action)
    study = _trace(action, **STUDY)
    assert np.abs(study[:, 0] - ref[:, 0]).max() < 0.15
    assert np.abs(study[:, 1:3] - ref[:, 1:3]).max() < 2.5
    assert study[-1, 0] > 0.9 * ref[-1, 0] > 0.9  # it turned


def test_arms_do_not_ring_at_the_studies_step():
    """Under the study's integrator no arm joint reaches its effort limit in the first 10 steps of
    the opening; Euler at the same step ends every one with joints at their limits (they switch
    between the two limits every substep)."""
    assert not _trace(OPENING, steps=10, **STUDY)[:, 3].any()
    euler = _trace(OPENING, steps=10, **{**STUDY, "integrator": "euler"})
    assert euler[:, 3].all()


def test_cpu_twin_holds_the_thread_at_the_studies_step():
    worst = cpu_twin_worst_error(**STUDY)
    assert worst < TOL, worst  # about 0.2 %


@pytest.fixture(scope="module")
def study_env():
    env = mjx_env.make("unscrew_thread", **STUDY)
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(env.step_batch)


def test_mjx_holds_the_thread_at_the_studies_step(study_env):
    """The whole pitch x friction x action grid in one batch (every pitch beside every other)."""
    pitch, fric, act = _grid()
    ratios = thread_ratios(*study_env, pitch, fric, act)
    assert ratios.shape == (len(pitch),) and len(set(pitch.tolist())) == len(PITCHES_MM_PER_TURN)
    assert np.abs(ratios - 1).max() < TOL, ratios  # about 0.2 %


def test_mjx_matches_the_cpu_twin_at_the_studies_step(study_env):
    worst = twin_gap(*study_env, n_worlds=2, steps=30)
    assert worst < 1e-2, worst


@pytest.mark.parametrize("name, value", [("euler", mujoco.mjtIntegrator.mjINT_EULER),
                                         ("implicitfast", mujoco.mjtIntegrator.mjINT_IMPLICITFAST)])
def test_the_integrator_reaches_both_models(name, value):
    env = mjx_env.make("unscrew_thread", integrator=name)
    assert env.mj_model.opt.integrator == value
    assert mjx_env.make_gym("unscrew_thread", integrator=name).unwrapped.sim.model.opt.integrator == value


# A coarser step with the servo targets ramped over the substeps (`TaskConfig.ctrl_ramp`).
RAMPED = {"timestep_s": 0.0125, "n_substeps": 8, "integrator": "implicitfast", "ctrl_ramp": True}


@pytest.mark.parametrize("action", [OPENING, HALF], ids=["opening", "half"])
def test_ramped_targets_track_the_4ms_reference_at_8_substeps(action):
    """With ramped targets, 8 x 1/80 s follows 25 x 4 ms (ramped too) within 0.01 rad and 0.5 mm
    up to the left wrist's limit (measured 0.004 rad and 0.19 mm; stepped targets at 12 x 1/120 s:
    0.08 rad and 1.1 mm), the arms do not ring, and the thread holds Eq. 1 (about 0.13 %)."""
    ref = _trace(action, ctrl_ramp=True)[:13]
    coarse = _trace(action, **RAMPED)
    assert np.abs(coarse[:13, 0] - ref[:, 0]).max() < 0.01
    assert np.abs(coarse[:13, 1:3] - ref[:, 1:3]).max() < 0.5
    assert not coarse[:10, 3].any() and coarse[-1, 0] > 0.9  # no joint at its effort limit; it turned
    assert cpu_twin_worst_error(**RAMPED) < TOL


@pytest.mark.slow
@pytest.mark.parametrize("scene, n_substeps, steps", [("unscrew_thread", 8, 30), ("unscrew", 10, 50)])
def test_mjx_matches_the_cpu_twin_with_ramped_targets(scene, n_substeps, steps):
    """Ramped targets keep the servos off their effort limits, where MJX and CPU MuJoCo part
    under implicitfast: they agree within 1e-2 rad, the thread scene at 8 x 1/80 s over 30 steps
    (about 0.005; stepped targets at 10 x 1/100 s part by 0.016) and the arms-alone scene at
    10 x 1/100 s over 50 (about 0.002; stepped at 12 x 1/120 s, 0.09)."""
    env = mjx_env.make(scene, **{**RAMPED, "timestep_s": 0.1 / n_substeps, "n_substeps": n_substeps})
    worst = twin_gap(env, jax.jit(jax.vmap(env.reset)), jax.jit(env.step_batch), n_worlds=2, steps=steps)
    assert worst < 1e-2, worst
