"""Actuation randomization: grip bound, servo kp factor, latency and noise drawn per world at
reset within their ranges (per run through `dr_params`), off by default, and each reaching what
it acts on."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bottlefarm import mjx_env
from bottlefarm.assets import constants as C
from bottlefarm.mjx_env import randomize, task
from tests.conftest import BATCH

N = 64


def test_draws_within_ranges_redrawn_at_reset_pitch_friction_unchanged(thread_env):
    env = thread_env.env
    dr = env.dr_params(grip_torque_range_nm=(0.2, 1.5), latency_steps_range=(0, 2), action_noise_std=0.05,
                       obs_noise=0.01)
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(3), N)
    s, s2 = reset(keys, dr), reset(jax.random.split(jax.random.PRNGKey(4), N), dr)
    grip, lat = np.asarray(s.info["grip_torque"]), np.asarray(s.info["latency_steps"])
    assert np.all((grip >= 0.2) & (grip <= 1.5)) and np.unique(grip).size == N
    assert set(lat.tolist()) == {0, 1, 2}
    assert not np.any(np.asarray(s2.info["grip_torque"]) == grip)  # redrawn at reset
    np.testing.assert_array_equal(s.info["action_noise_std"], np.full(N, 0.05, np.float32))
    np.testing.assert_array_equal(s.info["obs_noise_std"], np.full(N, 0.01, np.float32))
    # The new draws leave pitch and friction as the config's reset draws them.
    plain = reset(keys, env.dr_params())
    for k in ("pitch", "friction"):
        np.testing.assert_array_equal(s.info[k], plain.info[k])
    # Observation noise of the drawn std reaches the observation.
    np.testing.assert_allclose(np.std(np.asarray(s.obs - plain.obs)), 0.01, rtol=0.1)
    # Servo kp draws (sampling alone: this env does not randomize the servos and says so).
    ranges = randomize.config_ranges(task.TaskConfig(servo_kp_scale_range=(0.5, 1.5)))
    kp = np.asarray(jax.vmap(lambda k: randomize.sample_world(k, env.cfg, ranges))(keys).servo_kp_scale)
    assert np.all((kp >= 0.5) & (kp <= 1.5)) and np.unique(kp).size == N
    with pytest.raises(ValueError, match="servo_kp_scale_range.*built without servo"):
        env.dr_params(servo_kp_scale_range=(0.5, 1.5))
    with pytest.raises(ValueError, match="latency_steps_range"):
        env.dr_params(latency_steps_range=(0, 3))
    with pytest.raises(ValueError, match="unknown range.*'grip'"):
        env.dr_params(grip=(1.0, 2.0))


def test_off_by_default_draws_the_nominal_world(thread_env):
    """Default ranges draw exactly the nominal grip, kp 1, no latency, no noise, and the applied
    action is the clipped policy action bit for bit."""
    env = thread_env.env
    s = thread_env.reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
    for key, value in (("grip_torque", C.NOMINAL_GRIP_TORQUE_NM), ("servo_kp_scale", 1.0), ("latency_steps", 0),
                       ("action_noise_std", 0.0), ("obs_noise_std", 0.0)):
        np.testing.assert_array_equal(s.info[key], np.full(BATCH, value, np.asarray(s.info[key]).dtype), key)
    assert not env.servo_dr
    action = jax.random.uniform(jax.random.PRNGKey(1), (BATCH, 2), minval=-1.5, maxval=1.5)
    applied, queue = jax.vmap(env._actuate)(s.info, action)
    np.testing.assert_array_equal(applied, jnp.clip(action, -1, 1))
    np.testing.assert_array_equal(queue[:, 0], applied)


def test_latency_delays_the_applied_action(kin_env):
    """World 0 (latency 2) given a_t moves as world 1 (latency 0) given a_{t-2}, zeros first;
    world 2 (latency 1) as world 3 given a_{t-1}."""
    s = kin_env.reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
    s = s.replace(info={**s.info, "latency_steps": jnp.array([2, 0, 1, 0], jnp.int32)})
    acts = np.asarray(jax.random.uniform(jax.random.PRNGKey(2), (8, 2), minval=-1, maxval=1))
    zeros = np.zeros((2, 2), np.float32)
    lag2, lag1 = np.concatenate([zeros, acts])[:8], np.concatenate([zeros[:1], acts])[:8]
    moved = 0.0
    for t in range(8):
        s = kin_env.step(s, jnp.asarray(np.stack([acts[t], lag2[t], acts[t], lag1[t]])))
        obs = np.asarray(s.obs)
        np.testing.assert_allclose(obs[0], obs[1], atol=1e-6)
        np.testing.assert_allclose(obs[2], obs[3], atol=1e-6)
        moved = max(moved, float(np.abs(obs[0] - obs[2]).max()))
    assert moved > 1e-3  # the latency changed the motion


def test_servo_scale_reaches_the_model_and_the_twin():
    """The MJX world model scales the arm servos' kp by the draw (kv by its square root), the
    CPU twin writes the same gains, and softer servos lag the commanded turn."""
    env = mjx_env.make("unscrew", servo_kp_scale_range=(0.25, 1.0))
    assert env.servo_dr
    params = randomize.WorldParams(jnp.float32(4e-4), jnp.float32(0.3), servo_kp_scale=jnp.float32(0.25))
    m = jax.jit(env.world_model)(params)
    gym_env = mjx_env.make_gym("unscrew")
    gym_env.reset(options={"servo_kp_scale": 0.25})
    a = env._arm_act
    ref = gym_env.sim.model
    np.testing.assert_allclose(m.actuator_gainprm[a, 0], 0.25 * env.mj_model.actuator_gainprm[a, 0], rtol=1e-6)
    np.testing.assert_allclose(m.actuator_gainprm[a, 0], ref.actuator_gainprm[a, 0], rtol=1e-6)
    np.testing.assert_allclose(m.actuator_biasprm[a, 1:3], ref.actuator_biasprm[a, 1:3], rtol=1e-6)
    np.testing.assert_allclose(ref.actuator_biasprm[a, 2], 0.5 * env.mj_model.actuator_biasprm[a, 2], rtol=1e-6)
    turned = {}
    for kp in (1.0, 0.25):
        gym_env.reset(options={"servo_kp_scale": kp})
        for _ in range(3):
            _, _, _, _, info = gym_env.step(np.array([1.0, -1.0]))
        turned[kp] = info["relative_angle"]
    assert turned[0.25] < 0.95 * turned[1.0], turned


def test_config_checks_name_the_field():
    for field, value in (("latency_steps_range", (0, 3)), ("latency_steps_range", (0.5, 1)),
                         ("servo_kp_scale_range", (0.0, 1.0)), ("grip_torque_range_nm", (2.0, 1.0)),
                         ("action_noise_std", -0.1)):
        with pytest.raises(ValueError, match=field):
            task.make_task_config(**{field: value})
