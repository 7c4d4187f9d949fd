"""The one jax-compatibility shim for Brax's trainer, and the mapping of our PPO config to Brax."""

from __future__ import annotations

import pathlib

import jax
import numpy as np
import pytest

from bottlefarm.train import brax_ppo, sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_device_put_replicated_shim():
    brax_ppo.ensure_device_put_replicated()
    tree = {"w": np.arange(6.0).reshape(2, 3), "b": np.float32(1.5)}
    out = jax.device_put_replicated(tree, jax.local_devices())
    n = len(jax.local_devices())
    assert out["w"].shape == (n, 2, 3) and out["b"].shape == (n,)
    np.testing.assert_array_equal(out["w"][0], tree["w"])
    from brax.training.agents.ppo import train as brax_train  # imports after the shim

    assert callable(brax_train.train)


@pytest.mark.parametrize("name", ["quick", "paper"])
def test_brax_kwargs_keep_samples_per_update(name):
    cfg = sweep.load_sweep(ROOT / f"configs/{name}.yaml")
    kw = brax_ppo.brax_kwargs(cfg)
    samples = kw["batch_size"] * kw["num_minibatches"] * kw["unroll_length"]
    assert samples == cfg.ppo.samples_per_update
    assert kw["batch_size"] * kw["unroll_length"] == cfg.ppo.batch_size  # SB3's minibatch
    assert (kw["batch_size"] * kw["num_minibatches"]) % kw["num_envs"] == 0
    assert (kw["learning_rate"], kw["discounting"]) == (1e-3, 0.99)


def test_brax_trains_run_0_with_its_own_hparams():
    cfg = sweep.load_sweep(ROOT / "configs/quick.yaml", ["n_runs=2", "learning_rates=[3.0e-4, 1.0e-3]",
                                                         "ent_coefs=[0.01, 0.0]"])
    kw = brax_ppo.brax_kwargs(cfg)
    assert (kw["learning_rate"], kw["entropy_cost"]) == (3e-4, 0.01)


@pytest.mark.slow
def test_brax_trains_kinematic_env(tmp_path):
    cfg = sweep.load_sweep(ROOT / "configs/quick.yaml",
                           ["total_timesteps=8192", f"out={tmp_path}"])
    status = brax_ppo.train_sweep(cfg)
    assert status["progress"] and (tmp_path / "brax_status.json").exists()
