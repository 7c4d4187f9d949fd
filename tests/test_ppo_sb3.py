"""Reference equivalence of `train/` against stable-baselines3 itself on the same inputs.

Both sides compute in float32 (SB3's dtype, JAX's default); tolerances are 1e-5 absolute
(`ATOL`), the global gradient norm's 1e-5 relative; log_std's mapping is exact.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from bottlefarm.train import losses, networks, ppo
from bottlefarm.train.config import PPOConfig, PPOHParams
from tests.toy_env import BoxSpacesEnv

OBS_SIZE, ACTION_SIZE = 4, 2
ATOL = 1e-5


def make_model(n_envs: int = 1, n_steps: int = 64, **kwargs) -> PPO:
    env = DummyVecEnv([lambda: BoxSpacesEnv(OBS_SIZE, ACTION_SIZE)] * n_envs)
    return PPO("MlpPolicy", env, n_steps=n_steps, batch_size=64, learning_rate=1e-3,
               gamma=0.99, device="cpu", seed=0, **kwargs)


def random_params(seed: int) -> networks.Params:
    """Init params plus N(0, 0.1) noise on every leaf, so zero biases and log_std hide nothing."""
    k_init, k_noise = jax.random.split(jax.random.PRNGKey(seed))
    params = networks.init_params(k_init, OBS_SIZE, ACTION_SIZE)
    leaves, treedef = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(k_noise, len(leaves))
    noisy = [p + 0.1 * jax.random.normal(k, p.shape) for p, k in zip(leaves, keys, strict=True)]
    return jax.tree_util.tree_unflatten(treedef, noisy)


def load_into(model: PPO, params: networks.Params) -> None:
    model.policy.load_state_dict(
        {k: th.as_tensor(v) for k, v in networks.to_sb3_state_dict(params).items()}
    )


def random_minibatch(rng: np.random.Generator, params: networks.Params, size: int = 64):
    """A minibatch whose old log-probs are off by N(0, 0.3), so some ratios leave [0.8, 1.2]."""
    obs = rng.normal(size=(size, OBS_SIZE)).astype(np.float32)
    actions = (1.5 * rng.normal(size=(size, ACTION_SIZE))).astype(np.float32)
    values, log_prob, _ = networks.evaluate_actions(params, jnp.asarray(obs), jnp.asarray(actions))
    return losses.Minibatch(
        obs=obs,
        actions=actions,
        old_values=np.asarray(values),
        old_log_prob=(np.asarray(log_prob) + 0.3 * rng.normal(size=size)).astype(np.float32),
        advantages=(2.0 * rng.normal(size=size) + 0.5).astype(np.float32),
        returns=rng.normal(size=size).astype(np.float32),
    )


def sb3_minibatch_loss(policy, batch: losses.Minibatch, clip_range: float, ent_coef: float,
                       vf_coef: float) -> dict[str, th.Tensor]:
    """The lines of SB3 2.9 `PPO.train` for one minibatch (clip_range_vf None)."""
    t = {k: th.as_tensor(np.asarray(getattr(batch, k))) for k in
         ("obs", "actions", "old_log_prob", "advantages", "returns")}
    values, log_prob, entropy = policy.evaluate_actions(t["obs"], t["actions"])
    values = values.flatten()
    advantages = t["advantages"]
    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    ratio = th.exp(log_prob - t["old_log_prob"])
    policy_loss_1 = advantages * ratio
    policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
    policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()
    clip_fraction = th.mean((th.abs(ratio - 1) > clip_range).float())
    value_loss = th.nn.functional.mse_loss(t["returns"], values)
    entropy_loss = -th.mean(entropy)
    loss = policy_loss + ent_coef * entropy_loss + vf_coef * value_loss
    with th.no_grad():
        log_ratio = log_prob - t["old_log_prob"]
        approx_kl = th.mean((th.exp(log_ratio) - 1) - log_ratio)
    return {"policy_gradient_loss": policy_loss, "value_loss": value_loss,
            "entropy_loss": entropy_loss, "approx_kl": approx_kl,
            "clip_fraction": clip_fraction, "loss": loss}


def sb3_grads(policy) -> dict[str, np.ndarray]:
    return {name: p.grad.detach().numpy().copy() for name, p in policy.named_parameters()}


def assert_state_dicts_close(ours: dict[str, np.ndarray], theirs: dict, atol: float = ATOL):
    assert set(ours) == set(theirs)
    for name in ours:
        np.testing.assert_allclose(ours[name], np.asarray(theirs[name]), atol=atol, rtol=0,
                                   err_msg=name)


def test_state_dict_mapping_is_one_to_one():
    model = make_model()
    theirs = model.policy.state_dict()
    ours = networks.to_sb3_state_dict(networks.init_params(jax.random.PRNGKey(0), 4, 2))
    assert {k: v.shape for k, v in ours.items()} == {k: tuple(v.shape) for k, v in theirs.items()}
    params = random_params(1)
    back = networks.from_sb3_state_dict(networks.to_sb3_state_dict(params))
    jax.tree_util.tree_map(np.testing.assert_array_equal, back, params)
    loaded = networks.from_sb3_state_dict(theirs)  # torch tensors in
    assert jax.tree_util.tree_structure(loaded) == jax.tree_util.tree_structure(params)
    with pytest.raises(KeyError, match="features_extractor"):
        networks.from_sb3_state_dict({**theirs, "features_extractor.w": theirs["log_std"]})


@pytest.mark.parametrize("n_envs", [1, 3])
def test_gae_and_truncation_bootstrap_match_rollout_buffer(n_envs):
    """compute_gae (+ bootstrap_truncation) vs `compute_returns_and_advantage` after SB3's
    `collect_rollouts` reward fix-up `rewards[idx] += gamma * V(terminal_obs)` on truncation."""
    rng = np.random.default_rng(0)
    n_steps, gamma, gae_lambda = 40, 0.99, 0.95
    rewards = rng.normal(size=(n_steps, n_envs)).astype(np.float32)
    values = rng.normal(size=(n_steps, n_envs)).astype(np.float32)
    terminal_values = rng.normal(size=(n_steps, n_envs)).astype(np.float32)
    last_values = rng.normal(size=n_envs).astype(np.float32)
    dones = (rng.random((n_steps, n_envs)) < 0.15).astype(np.float32)
    dones[-1, 0] = 1.0  # an episode that ends on the last step of the rollout
    truncated = dones * (rng.random((n_steps, n_envs)) < 0.5)
    truncated[-1, 0] = 1.0  # ... by truncation
    assert 0 < truncated.sum() < dones.sum()
    episode_starts = np.concatenate([np.ones((1, n_envs), np.float32), dones[:-1]])

    env = BoxSpacesEnv(OBS_SIZE, ACTION_SIZE)
    buffer = RolloutBuffer(n_steps, env.observation_space, env.action_space, device="cpu",
                           gae_lambda=gae_lambda, gamma=gamma, n_envs=n_envs)
    for t in range(n_steps):
        step_rewards = rewards[t].copy()
        for idx in range(n_envs):  # as collect_rollouts
            if dones[t, idx] and truncated[t, idx]:
                step_rewards[idx] += gamma * terminal_values[t, idx]
        buffer.add(np.zeros((n_envs, OBS_SIZE), np.float32),
                   np.zeros((n_envs, ACTION_SIZE), np.float32), step_rewards, episode_starts[t],
                   th.as_tensor(values[t]), th.zeros(n_envs))
    buffer.compute_returns_and_advantage(last_values=th.as_tensor(last_values),
                                         dones=dones[-1].astype(bool))

    learner_rewards = losses.bootstrap_truncation(rewards, terminal_values, truncated, gamma)
    advantages, returns = losses.compute_gae(learner_rewards, values, dones, last_values,
                                             gamma, gae_lambda)
    np.testing.assert_allclose(advantages, buffer.advantages, atol=ATOL, rtol=0)
    np.testing.assert_allclose(returns, buffer.returns, atol=ATOL, rtol=0)


def test_policy_outputs_match_mlp_policy():
    """mean, log_std, V, log_prob, entropy vs `evaluate_actions`/`predict_values`; predict clips."""
    model = make_model()
    params = random_params(2)
    load_into(model, params)
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(32, OBS_SIZE)).astype(np.float32)
    actions = (1.5 * rng.normal(size=(32, ACTION_SIZE))).astype(np.float32)

    with th.no_grad():
        obs_t = th.as_tensor(obs)
        mean_sb3 = model.policy.get_distribution(obs_t).distribution.mean.numpy()
        values_sb3, log_prob_sb3, entropy_sb3 = model.policy.evaluate_actions(
            obs_t, th.as_tensor(actions))
        predicted_values = model.policy.predict_values(obs_t).numpy()[:, 0]
    values, log_prob, entropy = networks.evaluate_actions(params, obs, actions)
    mean = networks.policy_mean(params, obs)

    np.testing.assert_allclose(mean, mean_sb3, atol=ATOL, rtol=0)
    np.testing.assert_array_equal(params["log_std"], model.policy.log_std.detach().numpy())
    np.testing.assert_allclose(values, values_sb3.numpy()[:, 0], atol=ATOL, rtol=0)
    np.testing.assert_allclose(networks.value(params, obs), predicted_values, atol=ATOL, rtol=0)
    np.testing.assert_allclose(log_prob, log_prob_sb3.numpy(), atol=ATOL, rtol=0)
    np.testing.assert_allclose(entropy, entropy_sb3.numpy(), atol=ATOL, rtol=0)
    deterministic, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(np.clip(mean, -1, 1), deterministic, atol=ATOL, rtol=0)


@pytest.mark.parametrize("max_grad_norm", [0.5, 1e3])
def test_loss_terms_and_clipped_grads_match_ppo_train(max_grad_norm):
    """ppo_loss terms, grads and clip_grad_norm vs SB3's loss, backward, clip_grad_norm_."""
    clip_range, ent_coef, vf_coef = 0.2, 0.01, 0.5
    model = make_model()
    params = random_params(3)
    load_into(model, params)
    batch = random_minibatch(np.random.default_rng(2), params)

    theirs = sb3_minibatch_loss(model.policy, batch, clip_range, ent_coef, vf_coef)
    model.policy.optimizer.zero_grad()
    theirs["loss"].backward()
    norm_sb3 = th.nn.utils.clip_grad_norm_(model.policy.parameters(), max_grad_norm)

    grads, ours = jax.grad(losses.ppo_loss, has_aux=True)(
        params, jax.tree_util.tree_map(jnp.asarray, batch), clip_range=clip_range,
        ent_coef=ent_coef, vf_coef=vf_coef)
    grads, norm = losses.clip_grad_norm(grads, max_grad_norm)

    assert 0.0 < float(theirs["clip_fraction"]) < 1.0, "the batch must exercise the clip"
    for name, value in theirs.items():
        np.testing.assert_allclose(ours[name], value.item(), atol=ATOL, rtol=0, err_msg=name)
    np.testing.assert_allclose(norm, norm_sb3.item(), rtol=1e-5)
    assert (norm > max_grad_norm) == (max_grad_norm == 0.5), "0.5 clips, 1e3 does not"
    assert_state_dicts_close(networks.to_sb3_state_dict(grads), sb3_grads(model.policy))


def test_gradient_steps_match_torch_adam():
    """Three `gradient_step`s (loss, clip, Adam eps 1e-5, lr 1e-3) vs SB3's optimizer steps."""
    cfg = PPOConfig()
    hparams = PPOHParams.from_config(cfg, ent_coef=0.01)
    model = make_model()
    assert model.policy.optimizer.defaults["eps"] == cfg.adam_eps
    params = random_params(4)
    load_into(model, params)
    opt_state = ppo.make_optimizer(cfg).init(params)
    rng = np.random.default_rng(3)
    for _ in range(3):
        batch = random_minibatch(rng, params)
        loss = sb3_minibatch_loss(model.policy, batch, 0.2, 0.01, 0.5)["loss"]
        model.policy.optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(model.policy.parameters(), cfg.max_grad_norm)
        model.policy.optimizer.step()
        params, opt_state, _ = ppo.gradient_step(
            cfg, params, opt_state, hparams, jax.tree_util.tree_map(jnp.asarray, batch))
        assert_state_dicts_close(networks.to_sb3_state_dict(params), model.policy.state_dict())


def test_learn_matches_sb3_ppo_train(monkeypatch):
    """Buffer -> GAE -> `learn` vs SB3 `RolloutBuffer` -> `PPO.train()` on the same transitions
    and the same per-epoch permutations: final params and every logged train/ value."""
    n_envs, n_steps = 4, 32
    cfg = PPOConfig(n_envs=n_envs, n_steps=n_steps, n_epochs=3, batch_size=64)
    hparams = PPOHParams.from_config(cfg, ent_coef=0.01)
    model = make_model(n_envs=n_envs, n_steps=n_steps, n_epochs=3, ent_coef=0.01)
    params = random_params(5)
    load_into(model, params)

    rng = np.random.default_rng(4)
    obs = rng.normal(size=(n_steps, n_envs, OBS_SIZE)).astype(np.float32)
    actions = (1.5 * rng.normal(size=(n_steps, n_envs, ACTION_SIZE))).astype(np.float32)
    values, log_prob, _ = networks.evaluate_actions(params, obs, actions)
    values, log_prob = np.array(values), np.array(log_prob)  # writable, for torch
    rewards = rng.normal(size=(n_steps, n_envs)).astype(np.float32)
    dones = (rng.random((n_steps, n_envs)) < 0.1).astype(np.float32)
    last_values = rng.normal(size=n_envs).astype(np.float32)

    buffer = model.rollout_buffer
    episode_starts = np.concatenate([np.ones((1, n_envs), np.float32), dones[:-1]])
    for t in range(n_steps):
        buffer.add(obs[t], actions[t], rewards[t], episode_starts[t], th.as_tensor(values[t]),
                   th.as_tensor(log_prob[t]))
    buffer.compute_returns_and_advantage(th.as_tensor(last_values), dones[-1].astype(bool))

    advantages, returns = losses.compute_gae(rewards, values, dones, last_values,
                                             hparams.gamma, hparams.gae_lambda)
    flat = ppo.flatten_rollout
    data = losses.Minibatch(obs=flat(obs), actions=flat(actions), old_values=flat(values),
                            old_log_prob=flat(log_prob), advantages=flat(advantages),
                            returns=flat(returns))
    key = jax.random.PRNGKey(6)
    permutations = iter(np.asarray(ppo.minibatch_indices(key, cfg)).reshape(cfg.n_epochs, -1))
    monkeypatch.setattr(np.random, "permutation", lambda n: next(permutations))
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.train()
    logged = dict(model.logger.name_to_value)

    opt_state = ppo.make_optimizer(cfg).init(params)
    params, _, metrics = jax.jit(ppo.learn, static_argnums=0)(cfg, params, opt_state, hparams,
                                                              data, key)
    metrics["train/explained_variance"] = losses.explained_variance(data.old_values, data.returns)
    metrics["train/std"] = jnp.mean(jnp.exp(params["log_std"]))

    assert_state_dicts_close(networks.to_sb3_state_dict(params), model.policy.state_dict())
    for name, value in metrics.items():
        np.testing.assert_allclose(value, logged[name], atol=ATOL, rtol=0, err_msg=name)
