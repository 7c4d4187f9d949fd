"""The networks' orthogonal init: jax's initializer's values, without LAPACK in the program."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bottlefarm.train import ppo
from bottlefarm.train.config import PPOConfig
from bottlefarm.train.networks import orthogonal
from tests.toy_env import ReachEnv


@pytest.mark.parametrize("shape", [(24, 64), (64, 2), *(pytest.param(s, marks=pytest.mark.slow)
                                                    for s in ((64, 64), (64, 1), (3, 5)))])
def test_orthogonal_matches_jax_initializer(shape):
    for seed in range(3):
        key = jax.random.PRNGKey(seed)
        ours = np.asarray(orthogonal(key, shape, scale=np.sqrt(2.0)))
        ref = np.asarray(jax.nn.initializers.orthogonal(scale=np.sqrt(2.0))(key, shape, jnp.float32))
        np.testing.assert_allclose(ours, ref, atol=2e-5)
        small = min(shape)
        gram = ours.T @ ours if shape[0] >= shape[1] else ours @ ours.T
        np.testing.assert_allclose(gram, 2.0 * np.eye(small), atol=1e-5)


def test_batched_init_program_calls_no_lapack():
    """A vmapped QR runs LAPACK on XLA's CPU intra-op pool, which fans out into that same pool;
    two at once on a 2-core machine can deadlock the farm's init (both workers waiting)."""
    train = ppo.make_train(PPOConfig(n_envs=2, n_steps=8, batch_size=8), ReachEnv())
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    text = jax.jit(jax.vmap(train.init)).lower(keys).as_text()
    assert "lapack" not in text.lower()
    assert "custom_call" not in text


def test_checkpoint_keys_and_sb3_names_round_trip():
    """A checkpoint's `.npz` keys are the params' dotted paths; SB3's names swap kernel for weight."""
    from bottlefarm.train import networks, results

    params = networks.init_params(jax.random.PRNGKey(0), 5, 2, hidden_sizes=(8, 8))
    flat = results.flat_params(params)
    layers = [f"mlp_extractor.{net}.{i}" for net in ("policy_net", "value_net") for i in (0, 2)]
    layers += ["action_net", "value_net"]
    assert sorted(flat) == sorted([f"{x}.{p}" for x in layers for p in ("kernel", "bias")] + ["log_std"])
    assert flat["mlp_extractor.policy_net.0.kernel"].shape == (5, 8)
    back = results.unflat_params(flat)
    jax.tree_util.tree_map(np.testing.assert_array_equal, back, jax.tree_util.tree_map(np.asarray, params))
    state_dict = networks.to_sb3_state_dict(params)
    assert state_dict["action_net.weight"].shape == (2, 8) and "action_net.kernel" not in state_dict
    again = networks.from_sb3_state_dict(state_dict)
    jax.tree_util.tree_map(np.testing.assert_array_equal, again, params)
