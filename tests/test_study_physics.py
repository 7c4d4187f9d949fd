"""The studies' physics (configs/paper.yaml's step, integrator and ramped servo targets; and
paper_no_dr.yaml's) against the 4 ms reference: the arms track without ringing, the thread holds
Eq. 1, and MJX agrees with the CPU twin there."""

import jax
import mujoco
import numpy as np
import pytest

from bottlefarm import mjx_env
from bottlefarm.train import sweep
from tests.test_thread import PITCHES_MM_PER_TURN, TOL, _grid, cpu_twin_worst_error, thread_ratios
from tests.test_twin import twin_gap

PHYSICS = ("timestep_s", "n_substeps", "integrator", "ctrl_ramp")


def _physics(name):
    """A study config's physics keys (the DR ranges stay out: each test sets its world)."""
    return {k: v for k, v in sweep.load_sweep(name).env_overrides.items() if k in PHYSICS}


STUDY = _physics("paper")          # the thread scene's three studies
NO_DR = _physics("paper_no_dr")    # the arms-alone scene's
# The 4 ms reference with the studies' ramped targets (a stepped target moves the arms another
# way: a full opening action turns them 0.19 rad a step instead of 0.155).
REFERENCE = {"ctrl_ramp": True}
OPENING = np.array([1.0, -1.0])
HALF = np.array([0.4, -0.4])


def test_the_study_configs_name_their_physics():
    for physics in (STUDY, NO_DR):
        assert set(physics) == set(PHYSICS), physics
        assert physics["integrator"] == "implicitfast" and physics["ctrl_ramp"] is True
        assert physics["n_substeps"] * physics["timestep_s"] == pytest.approx(0.1)
    for name in ("paper_nominal", "paper_full_dr"):
        assert _physics(name) == STUDY, name


def _trace(action, steps=15, scene="unscrew_thread", **overrides):
    """Per control step: relative angle (rad), left and right gripper height change (mm), and
    whether any arm joint's actuator force sits at its effort limit at the step's end."""
    env = mjx_env.make_gym(scene, **overrides)
    env.reset(seed=0, options={"pitch_m_per_rad": 2.7e-3 / (2 * np.pi), "friction_nm": 0.3}
              if scene == "unscrew_thread" else None)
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
@pytest.mark.parametrize("scene, physics", [("unscrew_thread", STUDY), ("unscrew", NO_DR)],
                         ids=["paper", "paper_no_dr"])
def test_studies_step_tracks_the_4ms_reference(action, scene, physics):
    """Up to the left wrist's joint limit (step 13 of the opening, `README` "Known limits"), the
    grippers' angle within 0.01 rad and their heights within 0.5 mm of 25 x 4 ms (measured 0.004
    rad and 0.19 mm at 8 x 1/80 s on the thread scene, 0.003 rad and 0.15 mm at 10 x 1/100 s on
    the arms alone; stepped targets at 12 x 1/120 s: 0.08 rad and 1.1 mm), and it turned."""
    ref = _trace(action, scene=scene, **REFERENCE)[:13]
    study = _trace(action, scene=scene, **physics)
    assert np.abs(study[:13, 0] - ref[:, 0]).max() < 0.01
    assert np.abs(study[:13, 1:3] - ref[:, 1:3]).max() < 0.5
    assert study[-1, 0] > 0.9 * ref[-1, 0] > 0.5


@pytest.mark.parametrize("scene, physics", [("unscrew_thread", STUDY), ("unscrew", NO_DR)],
                         ids=["paper", "paper_no_dr"])
def test_arms_do_not_ring_at_the_studies_step(scene, physics):
    """Under the study's integrator no arm joint reaches its effort limit in the first 10 steps of
    the opening; Euler at the same step, ramped or not, ends every one with joints at their limits
    (they switch between the two limits every substep; the grippers end 17-19 mm low)."""
    assert not _trace(OPENING, steps=10, scene=scene, **physics)[:, 3].any()
    euler = _trace(OPENING, steps=10, scene=scene, **{**physics, "integrator": "euler"})
    assert euler[:, 3].all()


def test_cpu_twin_holds_the_thread_at_the_studies_step():
    worst = cpu_twin_worst_error(**STUDY)
    assert worst < TOL, worst  # about 0.13 %


@pytest.fixture(scope="module")
def study_env():
    env = mjx_env.make("unscrew_thread", **STUDY)
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(env.step_batch)


def test_mjx_holds_the_thread_at_the_studies_step(study_env):
    """The whole pitch x friction x action grid in one batch (every pitch beside every other)."""
    pitch, fric, act = _grid()
    ratios = thread_ratios(*study_env, pitch, fric, act)
    assert ratios.shape == (len(pitch),) and len(set(pitch.tolist())) == len(PITCHES_MM_PER_TURN)
    assert np.abs(ratios - 1).max() < TOL, ratios


def test_mjx_matches_the_cpu_twin_at_the_studies_step(study_env):
    """Ramped targets keep the servos off their effort limits, where MJX and CPU MuJoCo part
    under implicitfast: within 1e-2 rad over 30 steps (about 0.005; stepped targets at
    10 x 1/100 s part by 0.016)."""
    worst = twin_gap(*study_env, n_worlds=2, steps=30)
    assert worst < 1e-2, worst


def test_mjx_matches_the_cpu_twin_at_the_arms_alone_studys_step():
    """paper_no_dr.yaml's 10 x 1/100 s on the arms-alone scene: within 1e-2 rad over 50 steps
    (about 0.002; at 8 x 1/80 s they part by 0.018, stepped targets at 12 x 1/120 s by 0.09)."""
    env = mjx_env.make("unscrew", **NO_DR)
    worst = twin_gap(env, jax.jit(jax.vmap(env.reset)), jax.jit(env.step_batch), n_worlds=2, steps=50)
    assert worst < 1e-2, worst


@pytest.mark.parametrize("name, value", [("euler", mujoco.mjtIntegrator.mjINT_EULER),
                                         ("implicitfast", mujoco.mjtIntegrator.mjINT_IMPLICITFAST)])
def test_the_integrator_reaches_both_models(name, value):
    env = mjx_env.make("unscrew_thread", integrator=name)
    assert env.mj_model.opt.integrator == value
    assert mjx_env.make_gym("unscrew_thread", integrator=name).unwrapped.sim.model.opt.integrator == value
