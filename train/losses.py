"""PPO maths as stable-baselines3 computes it: GAE(lambda), the clipped surrogate and its logs.

Each function names the SB3 lines it mirrors, so a reader can check them side by side.
Equation numbers refer to Schulman et al. 2017 (PPO) and 2016 (GAE).
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from bottlefarm.train import networks


@flax.struct.dataclass
class Minibatch:
    """One minibatch as SB3's `RolloutBufferSamples` (all leading axes [B])."""

    obs: jax.Array
    """Observations [B, obs_size]."""
    actions: jax.Array
    """Unclipped sampled actions [B, action_size]."""
    old_values: jax.Array
    """V(s) at collection time [B] (unused: no value clipping, kept for the SB3 mapping)."""
    old_log_prob: jax.Array
    """log pi_old(a|s) at collection time [B]."""
    advantages: jax.Array
    """GAE advantages [B], not yet normalized."""
    returns: jax.Array
    """TD(lambda) targets advantages + values [B]."""


def bootstrap_truncation(
    rewards: jax.Array, terminal_values: jax.Array, truncated: jax.Array, gamma: jax.Array
) -> jax.Array:
    """SB3's timeout bootstrap in `collect_rollouts`: r += gamma * V(terminal_obs) where truncated.

    All arrays share one shape ([T, E] or [E]); `truncated` is 1.0 where the episode ended by the
    step limit (not by termination). The step then counts as done for GAE, as in SB3.
    """
    return rewards + gamma * terminal_values * truncated


def compute_gae(
    rewards: jax.Array,
    values: jax.Array,
    dones: jax.Array,
    last_values: jax.Array,
    gamma: jax.Array,
    gae_lambda: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """GAE advantages and TD(lambda) returns, [T, E] each (GAE paper Eq. 16; PPO Eq. 11-12).

    Exactly SB3's `RolloutBuffer.compute_returns_and_advantage` where its
    `episode_starts[t + 1]` is `dones[t]` here and its final `dones` is `dones[-1]`:
        delta_t = r_t + gamma * V_{t+1} * (1 - d_t) - V_t
        A_t     = delta_t + gamma * lambda * (1 - d_t) * A_{t+1}
        R_t     = A_t + V_t
    with V_T = `last_values` [E], the value of the observation after the last step.
    """
    next_values = jnp.concatenate([values[1:], last_values[None]], axis=0)
    next_non_terminal = 1.0 - dones

    def backward(last_gae_lam, xs):
        reward, value, next_value, non_terminal = xs
        delta = reward + gamma * next_value * non_terminal - value
        last_gae_lam = delta + gamma * gae_lambda * non_terminal * last_gae_lam
        return last_gae_lam, last_gae_lam

    _, advantages = jax.lax.scan(
        backward,
        jnp.zeros_like(last_values),
        (rewards, values, next_values, next_non_terminal),
        reverse=True,
    )
    return advantages, advantages + values


def normalize_advantages(advantages: jax.Array) -> jax.Array:
    """SB3: `(adv - adv.mean()) / (adv.std() + 1e-8)`; torch's std is unbiased (ddof=1)."""
    return (advantages - jnp.mean(advantages)) / (jnp.std(advantages, ddof=1) + 1e-8)


def ppo_loss(
    params: networks.Params,
    batch: Minibatch,
    *,
    clip_range: jax.Array,
    ent_coef: jax.Array,
    vf_coef: jax.Array,
    normalize_advantage: bool = True,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The loss of one minibatch in SB3's `PPO.train` (no value clipping), and its logged terms.

    loss = L_clip (PPO Eq. 7, negated) + ent_coef * (-mean entropy) + vf_coef * MSE(returns, V).
    Terms: "policy_gradient_loss", "value_loss", "entropy_loss", "approx_kl"
    (mean((r - 1) - log r), the low-variance KL estimator SB3 logs), "clip_fraction"
    (mean |r - 1| > clip_range), "loss".
    """
    values, log_prob, entropy = networks.evaluate_actions(params, batch.obs, batch.actions)
    advantages = batch.advantages
    if normalize_advantage and advantages.shape[0] > 1:  # SB3 skips it for a minibatch of 1
        advantages = normalize_advantages(advantages)

    log_ratio = log_prob - batch.old_log_prob
    ratio = jnp.exp(log_ratio)
    policy_loss_1 = advantages * ratio
    policy_loss_2 = advantages * jnp.clip(ratio, 1.0 - clip_range, 1.0 + clip_range)
    policy_loss = -jnp.mean(jnp.minimum(policy_loss_1, policy_loss_2))
    value_loss = jnp.mean((batch.returns - values) ** 2)
    entropy_loss = -jnp.mean(entropy)
    loss = policy_loss + ent_coef * entropy_loss + vf_coef * value_loss

    log_ratio = jax.lax.stop_gradient(log_ratio)
    terms = {
        "policy_gradient_loss": policy_loss,
        "value_loss": value_loss,
        "entropy_loss": entropy_loss,
        "approx_kl": jnp.mean((jnp.exp(log_ratio) - 1.0) - log_ratio),
        "clip_fraction": jnp.mean((jnp.abs(jax.lax.stop_gradient(ratio) - 1.0) > clip_range)
                                  .astype(jnp.float32)),
        "loss": loss,
    }
    return loss, terms


def clip_grad_norm(grads, max_norm: jax.Array):
    """torch's `clip_grad_norm_(params, max_norm)`: scale by min(1, max_norm / (||g||_2 + 1e-6)).

    Differs from `optax.clip_by_global_norm` by torch's 1e-6 in the denominator. Returns
    (clipped grads, global norm before clipping).
    """
    leaves = jax.tree_util.tree_leaves(grads)
    total_norm = jnp.sqrt(sum(jnp.sum(jnp.square(g)) for g in leaves))
    coef = jnp.minimum(max_norm / (total_norm + 1e-6), 1.0)
    return jax.tree_util.tree_map(lambda g: g * coef, grads), total_norm


def explained_variance(y_pred: jax.Array, y_true: jax.Array) -> jax.Array:
    """SB3's `explained_variance`: 1 - Var[y - y_pred] / Var[y] (ddof 0); NaN if Var[y] = 0."""
    var_y = jnp.var(y_true)
    return jnp.where(var_y == 0, jnp.nan, 1.0 - jnp.var(y_true - y_pred) / var_y)
