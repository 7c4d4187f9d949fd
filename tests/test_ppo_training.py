"""PPO on the toy reaching env: learning, determinism, chunked resume, rollout bookkeeping."""

from __future__ import annotations

import collections

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bottlefarm.train import PPOConfig, PPOHParams, make_train, networks, rollout
from tests.toy_env import ReachEnv

CHUNK = 3
N_CHUNKS = 7
LEARNING_RATES = (1e-3, 1e-3, 1e-3, 1e-3, 0.0)  # four learners and a control that cannot learn


def tree_equal(a, b) -> bool:
    leaves_a, leaves_b = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(leaves_a) == len(leaves_b) and all(
        np.array_equal(x, y, equal_nan=True) for x, y in zip(leaves_a, leaves_b, strict=True))


@pytest.fixture(scope="module")
def farm():
    """Jitted vmapped init and update_chunk for 5 runs, and one training of N_CHUNKS chunks."""
    cfg = PPOConfig(n_envs=8, n_steps=64)
    init, update_chunk, *_ = make_train(cfg, ReachEnv())
    init_runs = jax.jit(jax.vmap(init))
    chunk = jax.jit(jax.vmap(update_chunk, in_axes=(0, None)), static_argnums=1)
    keys = jax.random.split(jax.random.PRNGKey(0), len(LEARNING_RATES))
    hparams = jax.vmap(lambda lr: PPOHParams.from_config(cfg).replace(learning_rate=lr))(
        jnp.asarray(LEARNING_RATES, jnp.float32))
    start = init_runs(keys, hparams)
    state, history = start, []
    for _ in range(N_CHUNKS):
        state, metrics = chunk(state, CHUNK)
        history.append(jax.device_get(metrics))  # the farm's loop writes these to disk
    metrics = {k: np.concatenate([m[k] for m in history], axis=1) for k in history[0]}
    return dict(cfg=cfg, init_runs=init_runs, chunk=chunk, keys=keys, hparams=hparams,
                start=start, final=state, metrics=metrics, first_chunk=history[0])


def test_vmapped_training_improves_episode_reward(farm):
    metrics, cfg = farm["metrics"], farm["cfg"]
    n_updates = CHUNK * N_CHUNKS
    assert metrics["rollout/ep_rew_mean"].shape == (len(LEARNING_RATES), n_updates)
    np.testing.assert_array_equal(metrics["time/total_timesteps"][0],
                                  cfg.samples_per_update * np.arange(1, n_updates + 1))
    assert all(np.isfinite(v).all() for v in metrics.values())
    reward, success = metrics["rollout/ep_rew_mean"], metrics["rollout/success_rate"]
    learners, control = slice(0, 4), 4
    print("ep_rew_mean first/last:", reward[:, 0], reward[:, -1])
    assert np.all(reward[learners, 0] < -15.0), "a random policy rarely reaches the target"
    assert np.all(reward[learners, -1] > reward[learners, 0] + 12.0)
    assert np.all(success[learners, -1] > 0.9)
    assert np.all(reward[learners, -1] > reward[control, -1] + 10.0)
    # learning_rate is a per-run input: the lr = 0 run never moves its params
    final_control = jax.tree_util.tree_map(lambda x: x[control], farm["final"].params)
    start_control = jax.tree_util.tree_map(lambda x: x[control], farm["start"].params)
    assert tree_equal(final_control, start_control)
    assert np.all(metrics["train/learning_rate"][control] == 0.0)


def test_same_key_gives_identical_metrics(farm):
    state = farm["init_runs"](farm["keys"], farm["hparams"])
    _, metrics = farm["chunk"](state, CHUNK)
    assert tree_equal(jax.device_get(metrics), farm["first_chunk"])
    other = farm["init_runs"](jax.random.split(jax.random.PRNGKey(1), len(LEARNING_RATES)),
                              farm["hparams"])
    _, other_metrics = farm["chunk"](other, CHUNK)
    assert not np.array_equal(other_metrics["train/value_loss"],
                              farm["first_chunk"]["train/value_loss"])


@pytest.mark.slow
def test_two_chunks_of_three_equal_one_chunk_of_six(farm):
    start = farm["start"]
    state_3, metrics_a = farm["chunk"](start, CHUNK)
    state_3, metrics_b = farm["chunk"](state_3, CHUNK)
    state_6, metrics_6 = farm["chunk"](start, 2 * CHUNK)
    assert tree_equal(state_3, state_6)  # params, Adam moments, env state, keys, episode window
    joined = {k: np.concatenate([metrics_a[k], metrics_b[k]], axis=1) for k in metrics_a}
    assert tree_equal(joined, jax.device_get(metrics_6))


@pytest.mark.slow
@pytest.mark.parametrize("n_envs, n_steps", [(1, 2048), (16, 128)])
def test_sb3_sized_update_runs(n_envs, n_steps):
    """SB3's 2048-sample update, from one env (SB3 default) and from 16 envs (our default)."""
    cfg = PPOConfig(n_envs=n_envs, n_steps=n_steps)
    init, update_chunk, *_ = make_train(cfg, ReachEnv())
    state = jax.jit(init)(jax.random.PRNGKey(0))
    state, metrics = jax.jit(update_chunk, static_argnums=1)(state, 1)
    assert int(state.env_steps) == 2048 and int(state.n_updates) == 1
    assert state.env_state.obs.shape == (n_envs, 4) and state.obs.shape == (n_envs, 4)
    assert int(metrics["train/n_updates"][0]) == cfg.n_epochs
    assert all(np.isfinite(v).all() for v in metrics.values())


def constant_value_params(value_c: float) -> networks.Params:
    params = networks.init_params(jax.random.PRNGKey(0), 4, 2)
    return {**params, "value_net": {"kernel": jnp.zeros((64, 1)), "bias": jnp.full((1,), value_c)}}


def run_rollout(env: ReachEnv, params, n_envs: int, n_steps: int, gamma: float):
    keys = jax.random.split(jax.random.PRNGKey(1), n_envs)
    env_state = jax.vmap(env.reset)(keys)
    stats = rollout.init_episode_stats(n_envs, window=100)
    fn = jax.jit(lambda p, s, st, k: rollout.collect_rollout(
        env, p, s, st, k, n_steps=n_steps, gamma=jnp.float32(gamma), action_low=-1.0,
        action_high=1.0))
    return fn(params, env_state, stats, jax.random.PRNGKey(2))


def test_rollout_bootstraps_truncation_and_auto_resets():
    """Step limit 3, no success: every episode is truncated, so each episode's learner rewards sum
    to its env return + gamma * V(terminal obs); with V == c that is Monitor's return + gamma c."""
    gamma, value_c, n_envs, n_steps = 0.99, 2.5, 2, 6
    env_state, stats, traj, last_values = run_rollout(
        ReachEnv(episode_length=3, success_radius_m=0.0), constant_value_params(value_c),
        n_envs, n_steps, gamma)
    expected_dones = np.zeros((n_steps, n_envs))
    expected_dones[[2, 5]] = 1.0
    np.testing.assert_array_equal(traj.dones, expected_dones)
    np.testing.assert_allclose(traj.values, value_c, rtol=1e-6)
    np.testing.assert_allclose(last_values, value_c, rtol=1e-6)
    episode_sums = np.asarray(traj.rewards).reshape(2, 3, n_envs).sum(axis=1)  # [episode, env]
    # the window is filled in SB3's order: step 2 (env 0, env 1), then step 5 (env 0, env 1)
    monitor_returns = np.asarray(stats.window_return[:4]).reshape(2, n_envs)
    np.testing.assert_allclose(episode_sums, monitor_returns + gamma * value_c, atol=1e-5)
    assert int(stats.n_finished) == 4
    np.testing.assert_array_equal(stats.window_length[:4], 3)
    np.testing.assert_array_equal(stats.running_length, 0)
    np.testing.assert_array_equal(env_state.info["steps"], 0.0)  # reset after the last step
    means = rollout.window_means(stats, has_success=True)
    assert float(means["rollout/ep_len_mean"]) == 3.0
    assert float(means["rollout/success_rate"]) == 0.0


def test_rollout_does_not_bootstrap_terminations():
    """Success radius 10 m: every step ends by success, never truncation: no bootstrap."""
    env_state, stats, traj, _ = run_rollout(
        ReachEnv(episode_length=3, success_radius_m=10.0), constant_value_params(2.5), 2, 4, 0.99)
    np.testing.assert_array_equal(traj.dones, 1.0)
    np.testing.assert_allclose(np.asarray(traj.rewards).reshape(-1),
                               np.asarray(stats.window_return[:8]), atol=1e-6)
    assert float(rollout.window_means(stats, has_success=True)["rollout/success_rate"]) == 1.0


def test_episode_window_matches_sb3_deque():
    """The ring buffer keeps what SB3's deque(maxlen=W) keeps, also when > W end in one call."""
    window, n_envs = 5, 3
    rng = np.random.default_rng(0)
    stats = rollout.init_episode_stats(n_envs, window)
    reference: collections.deque = collections.deque(maxlen=window)
    assert np.isnan(rollout.window_means(stats, True)["rollout/ep_rew_mean"])
    for n_steps in (2, 1, 4, 3):
        dones = (rng.random((n_steps, n_envs)) < 0.5).astype(np.float32)
        returns = rng.normal(size=(n_steps, n_envs)).astype(np.float32)
        lengths = rng.integers(1, 50, size=(n_steps, n_envs)).astype(np.int32)
        success = (rng.random((n_steps, n_envs)) < 0.5).astype(np.float32)
        stats = rollout.record_finished(stats, dones, returns, lengths, success)
        for t in range(n_steps):
            for e in range(n_envs):
                if dones[t, e]:
                    reference.append((returns[t, e], lengths[t, e], success[t, e]))
        means = rollout.window_means(stats, has_success=True)
        ref = np.array(reference)
        np.testing.assert_allclose(means["rollout/ep_rew_mean"], ref[:, 0].mean(), rtol=1e-6)
        np.testing.assert_allclose(means["rollout/ep_len_mean"], ref[:, 1].mean(), rtol=1e-6)
        np.testing.assert_allclose(means["rollout/success_rate"], ref[:, 2].mean(), rtol=1e-6)
    assert int(stats.n_finished) > 2 * window
