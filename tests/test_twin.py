"""CPU MuJoCo twin (Gymnasium) against the MJX env on the same actions and world draws."""

import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from bottlefarm import mjx_env
from bottlefarm.mjx_env import cpu
from tests.conftest import BATCH


@pytest.mark.parametrize("name", mjx_env.ENV_NAMES)
def test_check_env(name):
    check_env(mjx_env.make_gym(name), skip_render_check=True)


def twin_gap(env, reset, step, n_worlds: int, steps: int) -> float:
    """Largest |MJX - CPU twin| of the relative angle over `steps` control steps of random
    opening-biased actions (world 0 of `n_worlds`, the twin given its pitch and friction), until
    either episode ends. `env`'s config builds the twin; `reset` and `step` are MJX's, batched."""
    cfg = env.cfg
    gym_env = mjx_env.make_gym(env.scene, **{f: getattr(cfg, f) for f in cfg.__dataclass_fields__})
    rng = np.random.default_rng(0)
    # Biased toward opening, so the thread and both arms see real motion.
    actions = np.clip(rng.normal([0.3, -0.3], 0.5, (steps, 2)), -1, 1).astype(np.float32)
    s = reset(jax.random.split(jax.random.PRNGKey(7), n_worlds))
    w = 0
    obs, _ = gym_env.reset(options={"pitch_m_per_rad": float(s.info["pitch"][w]),
                                    "friction_nm": float(s.info["friction"][w])})
    np.testing.assert_allclose(obs, np.asarray(s.obs[w]), atol=1e-5)
    worst = 0.0
    for a in actions:
        s = step(s, np.tile(a, (n_worlds, 1)))
        obs, r, term, trunc, info = gym_env.step(a)
        worst = max(worst, abs(info["relative_angle"] - float(s.info["relative_angle"][w])))
        if term or trunc or bool(s.done[w]):
            break
    assert abs(info["relative_angle"]) > 0.5  # it moved
    return worst


@pytest.mark.parametrize("fixture", ["kin_env", "thread_env"])
def test_twin_matches_mjx(fixture, request):
    benv = request.getfixturevalue(fixture)
    worst = twin_gap(benv.env, benv.reset, benv.step, BATCH, steps=50)
    assert worst < 1e-2, worst


def test_cpu_side_imports_no_jax():
    import subprocess
    import sys

    code = ("import sys; from bottlefarm import mjx_env; "
            "import bottlefarm.mjx_env.task, bottlefarm.mjx_env.cpu, bottlefarm.mjx_env.gym_env, "
            "bottlefarm.assets.scenes, bottlefarm.pipeline.kinematics, bottlefarm.pipeline.grasp; "
            "mjx_env.make_gym('unscrew_thread').reset(seed=0); "
            "bad = [m for m in ('jax', 'flax', 'brax') if m in sys.modules]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_thread_releases_cap_past_pi_and_cap_lifts_off():
    env = mjx_env.make_gym("unscrew_thread")
    env.reset(seed=0)
    sim = env.sim
    for _ in range(60):
        rel = sim.relative_angle_rad
        if sim.thread_state()["cap_angle_rad"] > sim.cfg.release_angle_rad + 0.05:
            break
        if sim.thread_state()["thread_engaged"]:
            last_engaged = sim.thread_state()
        env.step(np.array([0.5, -0.5]) if rel < 3.4 else np.array([0.2, -0.2]))
    st = sim.thread_state()
    assert st["cap_angle_rad"] > np.pi and not st["thread_engaged"]
    # It rose p * theta on the thread, up to its release near pi (afterwards Eq. 2's last
    # command, from the loaded wrist, may move the free cap by a millimetre or two).
    z, theta = last_engaged["cap_z_m"], last_engaged["cap_angle_rad"]
    assert theta > np.pi - 0.2 and abs(z - sim.pitch_m_per_rad * theta) < 1e-4
    z_before = st["cap_z_m"]
    # Lift the right gripper with the cap in its grip.
    right = sim.ids.right
    import mujoco

    for _ in range(60):
        target = sim.grippers["right"].p + np.array([0, 0, 0.001])
        q, _ = sim._ik("right", sim.grippers["right"].R, target)
        sim.data.ctrl[right.ctrl] = q
        for _ in range(25):
            mujoco.mj_step(sim.model, sim.data)
        sim.grippers["right"].R, sim.grippers["right"].p = cpu.grasp_pose(sim.data, right)
    assert sim.thread_state()["cap_z_m"] > z_before + 0.02
