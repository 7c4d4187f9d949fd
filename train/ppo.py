"""PPO with stable-baselines3's maths, as pure per-run functions to vmap over many runs.

    init, update_chunk, *_ = make_train(cfg, env)
    state = jax.vmap(init)(keys, hparams)                       # [R] runs
    state = jax.vmap(init)(keys, hparams, env_params)           # + each run's env.reset data
    chunk = jax.jit(jax.vmap(update_chunk, in_axes=(0, None)), static_argnums=1)
    state, metrics = chunk(state, 10)                           # metrics[k]: [R, 10]

One update = one rollout of n_envs * n_steps transitions (SB3's rollout buffer), GAE, then
n_epochs passes over it in minibatches drawn by a fresh random permutation per epoch, each an
Adam step on the clipped-surrogate loss after torch-style global-norm clipping (SB3 `PPO.train`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import flax.struct
import jax
import jax.numpy as jnp
import optax

from bottlefarm.train import losses, networks, rollout
from bottlefarm.train.config import PPOConfig, PPOHParams


class Env(Protocol):
    """The interface `train/` knows: a single (unbatched) `brax.envs.Env`."""

    action_size: int

    def reset(self, rng: jax.Array, env_params: Any = None) -> Any:
        """A fresh state; `env_params` is passed only where a run has some, else `reset(rng)`."""

    def step(self, state: Any, action: jax.Array) -> Any: ...


@flax.struct.dataclass
class TrainState:
    """Everything one run carries between updates; a chunk boundary loses nothing."""

    params: networks.Params
    """Policy and value params, named as SB3's state dict (see `networks`)."""
    opt_state: optax.OptState
    """Adam moments and step count."""
    hparams: PPOHParams
    """This run's traced hyperparameters."""
    env_params: Any
    """This run's opaque env pytree, every `env.reset(key, env_params)` gets it (e.g. its DR
    ranges); None (no leaves, nothing in state.npz) resets with `env.reset(key)`."""
    env_state: Any
    """Batched env state [n_envs, ...]; `env_state.obs` is the next observation to act on."""
    episode_stats: rollout.EpisodeStats
    """Running episode counters and the last-100-episodes window."""
    key: jax.Array
    """PRNG key for the next update."""
    env_steps: jax.Array
    """Env transitions collected so far (SB3 `num_timesteps`), int32 scalar."""
    n_updates: jax.Array
    """PPO updates (rollout + learning) done so far, int32 scalar."""

    @property
    def obs(self) -> jax.Array:
        """Next observations [n_envs, obs_size]."""
        return self.env_state.obs


class Rollout(NamedTuple):
    """What one update's learning needs from its collection: the flattened rollout and the key
    of its minibatch permutations."""

    data: losses.Minibatch
    """The rollout [n_envs * n_steps] (env major), advantages and returns included."""
    key: jax.Array
    """PRNG key of `learn`'s minibatch permutations."""


class PPOTrain(NamedTuple):
    """The pure per-run functions `make_train` builds."""

    init: Callable[..., TrainState]
    """init(key, hparams=None, env_params=None) -> TrainState; hparams None means
    `PPOHParams.from_config(cfg)`; env_params is stored and given to every env.reset."""
    update_chunk: Callable[[TrainState, int], tuple[TrainState, dict[str, jax.Array]]]
    """update_chunk(state, n_updates: int) -> (state, metrics {name: [n_updates]})."""
    collect: Callable[[TrainState], tuple[TrainState, Rollout, dict[str, jax.Array]]]
    """An update's first half: collect(state) -> (state, rollout, metrics): the rollout, GAE,
    the env state, counters and key moved on; params and Adam moments untouched."""
    learn_update: Callable[[TrainState, Rollout], tuple[TrainState, dict[str, jax.Array]]]
    """Its second half: learn_update(state, rollout) -> (state, metrics): the epochs of
    minibatch Adam steps. `update_chunk`'s update is `learn_update(*collect(state)[:2])`, with
    the two halves' metrics merged (the farm compiles the halves as two programs)."""


def make_optimizer(cfg: PPOConfig) -> optax.GradientTransformation:
    """Adam's direction (torch's betas 0.9, 0.999, SB3's eps); the per-run lr is applied after."""
    return optax.scale_by_adam(b1=0.9, b2=0.999, eps=cfg.adam_eps)


def minibatch_indices(key: jax.Array, cfg: PPOConfig) -> jax.Array:
    """Indices [n_epochs, n_minibatches, batch_size]: a permutation per epoch (SB3 `get`)."""
    keys = jax.random.split(key, cfg.n_epochs)
    perms = jax.vmap(lambda k: jax.random.permutation(k, cfg.samples_per_update))(keys)
    return perms.reshape(cfg.n_epochs, cfg.n_minibatches, cfg.batch_size)


def flatten_rollout(x: jax.Array) -> jax.Array:
    """[T, E, ...] -> [E * T, ...], env major, as SB3's `swap_and_flatten`."""
    return jnp.swapaxes(x, 0, 1).reshape(x.shape[0] * x.shape[1], *x.shape[2:])


def gradient_step(
    cfg: PPOConfig, params: networks.Params, opt_state: optax.OptState, hparams: PPOHParams,
    batch: losses.Minibatch,
) -> tuple[networks.Params, optax.OptState, dict[str, jax.Array]]:
    """One SB3 minibatch step: loss, backward, `clip_grad_norm_`, `optimizer.step()`."""
    grad_fn = jax.grad(losses.ppo_loss, has_aux=True)
    grads, terms = grad_fn(
        params, batch, clip_range=hparams.clip_range, ent_coef=hparams.ent_coef,
        vf_coef=hparams.vf_coef, normalize_advantage=cfg.normalize_advantage,
    )
    grads, _ = losses.clip_grad_norm(grads, hparams.max_grad_norm)
    direction, opt_state = make_optimizer(cfg).update(grads, opt_state)
    params = jax.tree_util.tree_map(lambda p, d: p - hparams.learning_rate * d, params, direction)
    return params, opt_state, terms


def learn(
    cfg: PPOConfig, params: networks.Params, opt_state: optax.OptState, hparams: PPOHParams,
    data: losses.Minibatch, key: jax.Array,
) -> tuple[networks.Params, optax.OptState, dict[str, jax.Array]]:
    """SB3 `PPO.train` on a flattened rollout `data` ([n_envs * n_steps] each).

    Logged as SB3 does: losses and clip fraction averaged over all minibatches of all epochs,
    approx_kl over the last epoch only, "loss" from the last minibatch.
    """
    indices = minibatch_indices(key, cfg)

    def step(carry, idx):
        params, opt_state = carry
        batch = jax.tree_util.tree_map(lambda x: x[idx], data)
        params, opt_state, terms = gradient_step(cfg, params, opt_state, hparams, batch)
        return (params, opt_state), terms

    def epoch(carry, epoch_indices):
        return jax.lax.scan(step, carry, epoch_indices)

    (params, opt_state), terms = jax.lax.scan(epoch, (params, opt_state), indices)
    metrics = {f"train/{k}": jnp.mean(terms[k]) for k in
               ("policy_gradient_loss", "value_loss", "entropy_loss", "clip_fraction")}
    metrics["train/approx_kl"] = jnp.mean(terms["approx_kl"][-1])
    metrics["train/loss"] = terms["loss"][-1, -1]
    return params, opt_state, metrics


def make_train(cfg: PPOConfig, env: Env, step_envs: Any = None) -> PPOTrain:
    """Build the pure per-run functions of `PPOTrain` for `env` (see module docstring);
    `step_envs` as `rollout.collect_rollout`'s (the farm gives `rollout.flat_runs_step`)."""
    optimizer = make_optimizer(cfg)

    def init(key: jax.Array, hparams: PPOHParams | None = None,
             env_params: Any = None) -> TrainState:
        if hparams is None:
            hparams = PPOHParams.from_config(cfg)
        k_params, k_env, k_next = jax.random.split(key, 3)
        del key
        env_state = rollout.reset_envs(env, jax.random.split(k_env, cfg.n_envs), env_params)
        if env_state.obs.ndim != 2:
            raise ValueError(
                f"expected a flat observation [obs_size] per env, got shape "
                f"{env_state.obs.shape[1:]}; flatten the observation in the env"
            )
        params = networks.init_params(
            k_params, env_state.obs.shape[-1], env.action_size, cfg.hidden_sizes, cfg.log_std_init
        )
        return TrainState(
            params=params,
            opt_state=optimizer.init(params),
            hparams=hparams,
            env_params=env_params,
            env_state=env_state,
            episode_stats=rollout.init_episode_stats(cfg.n_envs, cfg.stats_window),
            key=k_next,
            env_steps=jnp.zeros((), jnp.int32),
            n_updates=jnp.zeros((), jnp.int32),
        )

    def collect(state: TrainState) -> tuple[TrainState, Rollout, dict[str, jax.Array]]:
        key, k_rollout, k_learn = jax.random.split(state.key, 3)
        hp = state.hparams
        env_state, stats, traj, last_values = rollout.collect_rollout(
            env, state.params, state.env_state, state.episode_stats, k_rollout,
            n_steps=cfg.n_steps, gamma=hp.gamma,
            action_low=cfg.action_low, action_high=cfg.action_high,
            env_params=state.env_params, step_envs=step_envs,
        )
        advantages, returns = losses.compute_gae(
            traj.rewards, traj.values, traj.dones, last_values, hp.gamma, hp.gae_lambda
        )
        data = losses.Minibatch(
            obs=flatten_rollout(traj.obs), actions=flatten_rollout(traj.actions),
            old_values=flatten_rollout(traj.values), old_log_prob=flatten_rollout(traj.log_prob),
            advantages=flatten_rollout(advantages), returns=flatten_rollout(returns),
        )
        state = state.replace(
            env_state=env_state, episode_stats=stats, key=key,
            env_steps=state.env_steps + cfg.samples_per_update, n_updates=state.n_updates + 1,
        )
        metrics = {
            "time/total_timesteps": state.env_steps,
            "time/episodes": stats.n_finished,  # SB3's name: episodes finished so far
            **rollout.window_means(stats, has_success="success" in env_state.info),
        }
        return state, Rollout(data=data, key=k_learn), metrics

    def learn_update(state: TrainState, batch: Rollout) -> tuple[TrainState, dict[str, jax.Array]]:
        hp = state.hparams
        params, opt_state, train_metrics = learn(
            cfg, state.params, state.opt_state, hp, batch.data, batch.key
        )
        state = state.replace(params=params, opt_state=opt_state)
        metrics = {
            **train_metrics,
            "train/explained_variance": losses.explained_variance(batch.data.old_values,
                                                                  batch.data.returns),
            "train/std": jnp.mean(jnp.exp(params["log_std"])),
            "train/learning_rate": hp.learning_rate,
            "train/n_updates": state.n_updates * cfg.n_epochs,  # SB3 counts epochs
        }
        return state, metrics

    def update(state: TrainState, _: Any) -> tuple[TrainState, dict[str, jax.Array]]:
        state, batch, rollout_metrics = collect(state)
        state, learn_metrics = learn_update(state, batch)
        return state, {**rollout_metrics, **learn_metrics}

    def update_chunk(state: TrainState, n_updates: int) -> tuple[TrainState, dict[str, jax.Array]]:
        return jax.lax.scan(update, state, None, length=n_updates)

    return PPOTrain(init=init, update_chunk=update_chunk, collect=collect,
                    learn_update=learn_update)
