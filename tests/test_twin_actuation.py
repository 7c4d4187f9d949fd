"""The CPU twin's actuation randomization against the MJX env's: latency and servo kp factor
give the same motion on the same actions and draws, the noise stds reach the action and the
observation, and with every draw off the twin consumes no random numbers for them."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bottlefarm import mjx_env
from bottlefarm.mjx_env import task
from tests.conftest import BATCH, batched

KP = 0.7
LATENCIES = np.array([1, 2, 1, 2], np.int32)  # per world; worlds 0 and 1 are replayed on the twin
STEPS = 30
TWIN_TOL_RAD = 1e-2  # test_twin's bound on the relative angle


@pytest.fixture(scope="module")
def servo_env():
    """`unscrew_thread` randomizing the servos and the latency (noise off)."""
    return batched("unscrew_thread", servo_kp_scale_range=(0.5, 1.0), latency_steps_range=(0, 2))


def _twin_run(gym_env, actions, options):
    gym_env.reset(options=options)
    rel = []
    for a in actions:
        _, _, _, _, info = gym_env.step(a)
        rel.append(info["relative_angle"])
    return np.asarray(rel), info


@pytest.mark.slow
@pytest.mark.parametrize("world", [0, 1])
def test_twin_latency_and_servo_scale_match_mjx(servo_env, world):
    env = servo_env.env
    assert env.servo_dr
    cfg = env.cfg
    gym_env = mjx_env.make_gym(env.scene, **{f: getattr(cfg, f) for f in cfg.__dataclass_fields__})
    actions = np.clip(np.random.default_rng(1).normal([0.4, -0.4], 0.4, (STEPS, 2)), -1, 1).astype(np.float32)
    s = servo_env.reset(jax.random.split(jax.random.PRNGKey(5), BATCH))
    s = s.replace(info={**s.info, "latency_steps": jnp.asarray(LATENCIES), "servo_kp_scale": jnp.full(BATCH, KP)})
    mjx_rel = []
    for a in actions:
        s = servo_env.step(s, jnp.tile(jnp.asarray(a), (BATCH, 1)))
        mjx_rel.append(float(s.info["relative_angle"][world]))
    options = {"pitch_m_per_rad": float(s.info["pitch"][world]), "friction_nm": float(s.info["friction"][world]),
               "servo_kp_scale": KP, "latency_steps": int(LATENCIES[world])}
    twin_rel, info = _twin_run(gym_env, actions, options)
    assert info["latency_steps"] == LATENCIES[world] and info["servo_kp_scale"] == KP
    assert abs(twin_rel[-1]) > 0.5  # it moved
    np.testing.assert_array_less(np.abs(twin_rel - np.asarray(mjx_rel)), TWIN_TOL_RAD)
    # The latency and the servo factor change the motion by far more than the tolerance.
    plain, _ = _twin_run(gym_env, actions, {**options, "servo_kp_scale": 1.0, "latency_steps": 0})
    assert np.abs(plain - twin_rel).max() > 10 * TWIN_TOL_RAD


def test_twin_latency_delays_the_action_zeros_first():
    gym_env = mjx_env.make_gym("unscrew", mode="kinematic")
    actions = np.random.default_rng(2).uniform(-1.5, 1.5, (6, 2))
    for k in (1, 2):
        gym_env.reset(options={"latency_steps": k})
        applied = [gym_env.sim.actuate(a) for a in actions]
        expected = np.concatenate([np.zeros((k, 2)), np.clip(actions, -1, 1)])[: len(actions)]
        np.testing.assert_array_equal(np.asarray(applied), expected)
    with pytest.raises(ValueError, match="latency_steps=3"):
        gym_env.reset(options={"latency_steps": 3})


def test_twin_noise_draws_reach_action_and_observation():
    std_obs, std_act = 0.01, 0.05
    gym_env = mjx_env.make_gym("unscrew", mode="kinematic", obs_noise=std_obs, action_noise_std=std_act,
                               latency_steps_range=(0, 2))
    obs_err, lat = [], []
    for seed in range(60):
        obs, info = gym_env.reset(seed=seed)
        assert (info["obs_noise_std"], info["action_noise_std"]) == (std_obs, std_act)
        lat.append(info["latency_steps"])
        g = gym_env.sim.grippers
        clean = task.observation(g["left"].R, g["left"].p, g["right"].R, g["right"].p)
        obs_err.append(obs - clean)
    assert set(lat) == {0, 1, 2}  # drawn per episode over the range's whole steps
    # Within 20 % of the configured stds (60 x 24 and 400 samples: a few % of sampling error).
    np.testing.assert_allclose(np.std(obs_err), std_obs, rtol=0.2)
    gym_env.reset(seed=0, options={"latency_steps": 0})
    noise = [gym_env.step(np.zeros(2))[4]["action_queue"][0] for _ in range(200)]
    np.testing.assert_allclose(np.std(noise), std_act, rtol=0.2)
    assert abs(np.mean(noise)) < 0.2 * std_act


def test_twin_actuation_off_by_default_draws_nothing():
    """Off, the twin's episode draws pitch and friction only (the generator's stream as it was
    without the actuation draws) and the applied action is the clipped action."""
    gym_env = mjx_env.make_gym("unscrew_thread")
    _, info = gym_env.reset(seed=4)
    ref = np.random.default_rng(4)
    ref.uniform(*gym_env.cfg.pitch_range_m_per_rad), ref.uniform(*gym_env.cfg.friction_range_nm)
    assert gym_env.np_random.bit_generator.state == ref.bit_generator.state
    assert (info["latency_steps"], info["action_noise_std"], info["obs_noise_std"], info["servo_kp_scale"]) == (
        0, 0.0, 0.0, 1.0)
    a = np.array([1.3, -0.2])
    np.testing.assert_array_equal(gym_env.sim.actuate(a), np.clip(a, -1, 1))
