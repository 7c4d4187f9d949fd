"""The farm's update as two programs (`collect`, `learn`) against `update_chunk`'s one scan;
the per-run keys."""

import dataclasses

import jax
import numpy as np
import pytest

from bottlefarm.train import farm as F
from bottlefarm.train import ppo, sweep
from tests.toy_env import ReachEnv


@pytest.mark.slow
def test_two_programs_equal_the_update_scan_and_freeze_a_diverged_run():
    """3 updates of 3 runs (run 2 diverges: lr 1e30) through `Farm.chunk` against
    `jax.vmap(update_chunk)` of the same inputs: the healthy runs' states and metrics agree to
    rtol 1e-5 (atol 1e-6), run 2 is flagged with its params and Adam moments exactly those it had
    before its first update."""
    cfg = sweep.from_dict(dict(n_runs=3, total_timesteps=3 * 256, chunk_updates=3,
                               learning_rates=[1e-3, 3e-3, 1e30],
                               ppo=dict(n_envs=4, n_steps=64, n_epochs=2, batch_size=64)))
    env = ReachEnv()
    farm = F.build_farm(cfg, env=env, devices=jax.devices()[:1])
    state0, failed = farm.init_state()
    host0 = F.to_host(state0)
    state, failed, metrics = farm.chunk(state0, failed, 3)
    programs = dict(farm.compiled)
    state, failed, metrics = F.to_host((state, failed, metrics))

    train = ppo.make_train(cfg.ppo, env)
    ref_state, ref_metrics = jax.jit(jax.vmap(train.update_chunk, in_axes=(0, None)),
                                     static_argnums=1)(farm.shard(host0), 3)
    ref_state, ref_metrics = F.to_host((ref_state, ref_metrics))

    assert failed.tolist() == [False, False, True]
    assert set(metrics) == set(ref_metrics) and metrics["train/loss"].shape == (3, 3)
    healthy = lambda x: x[:2]  # noqa: E731
    for k in metrics:
        np.testing.assert_allclose(healthy(metrics[k]), healthy(ref_metrics[k]), rtol=1e-5,
                                   atol=1e-6, err_msg=k)
    jax.tree_util.tree_map(
        lambda a, b: np.testing.assert_allclose(healthy(a), healthy(b), rtol=1e-5, atol=1e-6),
        state, ref_state)
    assert np.abs(state.params["log_std"][0] - host0.params["log_std"][0]).max() > 0  # it learned
    for new, old in ((state.params, host0.params), (state.opt_state, host0.opt_state)):
        jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(a[2], b[2]), new, old)
    np.testing.assert_array_equal(state.env_steps, [768, 768, 768])
    # A chunk of another length runs the same two compiled programs.
    _, _, more = farm.chunk(farm.shard(state), farm.shard(failed), 1)
    assert more["train/loss"].shape == (3, 1) and farm.compiled == programs
    assert sorted(programs) == ["collect", "learn"]


def test_run_keys_do_not_depend_on_n_runs_or_padding():
    """Run i's key is `fold_in(PRNGKey(seed), i)` whatever n_runs; padding slots copy the last run."""
    env = ReachEnv()

    def farm(n_runs):
        cfg = sweep.from_dict(dict(n_runs=n_runs, seed=3, ppo=dict(n_envs=4, n_steps=16, batch_size=64)))
        return F.build_farm(cfg, env=env, devices=jax.devices()[:1])

    two, five = (np.asarray(farm(n).run_inputs()[0]) for n in (2, 5))
    np.testing.assert_array_equal(two, five[:2])
    np.testing.assert_array_equal(five[4], jax.random.fold_in(jax.random.PRNGKey(3), 4))
    # 5 runs on 2 devices: 6 slots, the last a copy of run 4 (no compile: only the inputs).
    padded = np.asarray(dataclasses.replace(farm(5), n_slots=6).run_inputs()[0])
    assert padded.shape == (6, 2)
    np.testing.assert_array_equal(padded[:5], five)
    np.testing.assert_array_equal(padded[5], five[4])
