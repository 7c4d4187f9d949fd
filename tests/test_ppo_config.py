"""PPOConfig defaults are SB3's PPO with the paper's settings; bad values fail naming the field."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest
from stable_baselines3 import PPO

from bottlefarm.train import PPOConfig, PPOHParams


def test_defaults_are_sb3_with_the_papers_settings():
    cfg = PPOConfig()
    defaults = {k: v.default for k, v in inspect.signature(PPO.__init__).parameters.items()}
    assert cfg.samples_per_update == defaults["n_steps"] == 2048
    for name in ("batch_size", "n_epochs", "gae_lambda", "clip_range", "ent_coef", "vf_coef",
                 "max_grad_norm", "normalize_advantage", "stats_window_size"):
        ours = getattr(cfg, "stats_window" if name == "stats_window_size" else name)
        assert ours == defaults[name], name
    assert defaults["clip_range_vf"] is None and defaults["target_kl"] is None
    assert (cfg.learning_rate, cfg.gamma) == (1e-3, 0.99)  # the paper's
    assert cfg.n_minibatches == 32


@pytest.mark.parametrize("overrides, field", [
    ({"batch_size": 100}, "batch_size"),
    ({"gamma": 1.5}, "gamma"),
    ({"n_envs": 0}, "n_envs"),
    ({"learning_rate": "1e-3"}, "learning_rate"),
    ({"n_steps": 128.0}, "n_steps"),
    ({"normalize_advantage": 1}, "normalize_advantage"),
    ({"hidden_sizes": ()}, "hidden_sizes"),
    ({"action_low": 1.0}, "action_low"),
    ({"ent_coef": -0.1}, "ent_coef"),
])
def test_bad_values_name_the_field(overrides, field):
    with pytest.raises((ValueError, TypeError), match=f"PPOConfig.{field}"):
        PPOConfig(**overrides)


def test_from_dict_rejects_unknown_keys_and_lists_allowed():
    with pytest.raises(KeyError, match="lr.*allowed keys.*learning_rate"):
        PPOConfig.from_dict({"lr": 1e-3})
    cfg = PPOConfig.from_dict({"hidden_sizes": [32, 32], "n_envs": 4, "n_steps": 64})
    assert cfg.hidden_sizes == (32, 32)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.n_envs = 8  # type: ignore[misc]


def test_hparams_from_config_and_overrides():
    hp = PPOHParams.from_config(PPOConfig(), learning_rate=3e-4)
    assert hp.learning_rate.dtype == np.float32 and np.isclose(hp.learning_rate, 3e-4)
    assert np.isclose(hp.gamma, 0.99) and hp.ent_coef == 0.0
    with pytest.raises(KeyError, match="n_envs"):
        PPOHParams.from_config(PPOConfig(), n_envs=4)
