"""Experience collection as SB3's `collect_rollouts`, over `n_envs` copies of one brax-style env.

The env is a single, unbatched `brax.envs.Env`-like object (`reset(key)`, `step(state, action)`,
`State.obs/reward/done/info`); this module vmaps it and auto-resets it itself, so the terminal
observation of a step-limit end is still at hand for SB3's truncation bootstrap.

`env_params` is an opaque per-run pytree (e.g. one run's domain-randomization ranges) that
every reset of the run's envs gets as `env.reset(key, env_params)`; None calls `env.reset(key)`,
so envs whose reset takes only a key keep working.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from bottlefarm.train import losses, networks


@flax.struct.dataclass
class Transition:
    """What the learner needs from a rollout, each [n_steps, n_envs, ...] (time major)."""

    obs: jax.Array
    """Observation the action was taken from [T, E, obs_size]."""
    actions: jax.Array
    """Unclipped Gaussian samples [T, E, action_size] (log-probs refer to these, as in SB3)."""
    rewards: jax.Array
    """Env reward, plus gamma * V(terminal obs) where the episode was truncated [T, E]."""
    dones: jax.Array
    """1.0 where the episode ended at this step, by termination or truncation [T, E]."""
    values: jax.Array
    """V(obs) under the collecting params [T, E]."""
    log_prob: jax.Array
    """log pi(actions | obs) under the collecting params [T, E]."""


@flax.struct.dataclass
class EpisodeStats:
    """Running episode counters per env, and SB3's `ep_info_buffer` as a ring of W episodes."""

    running_return: jax.Array
    """Undiscounted env reward of the unfinished episode, per env [E] (Monitor's sum)."""
    running_length: jax.Array
    """Steps of the unfinished episode, per env [E] int32."""
    window_return: jax.Array
    """Returns of the last W finished episodes [W] (ring buffer)."""
    window_length: jax.Array
    """Lengths of the last W finished episodes [W] int32 (ring buffer)."""
    window_success: jax.Array
    """`info["success"]` at the end of the last W finished episodes [W] (ring buffer)."""
    n_finished: jax.Array
    """Episodes finished so far, int32 scalar; ring slot of the next one is n_finished % W."""


def init_episode_stats(n_envs: int, window: int) -> EpisodeStats:
    """Empty counters for `n_envs` envs and a window of `window` episodes."""
    return EpisodeStats(
        running_return=jnp.zeros((n_envs,), jnp.float32),
        running_length=jnp.zeros((n_envs,), jnp.int32),
        window_return=jnp.zeros((window,), jnp.float32),
        window_length=jnp.zeros((window,), jnp.int32),
        window_success=jnp.zeros((window,), jnp.float32),
        n_finished=jnp.zeros((), jnp.int32),
    )


def record_finished(
    stats: EpisodeStats, dones: jax.Array, returns: jax.Array, lengths: jax.Array,
    success: jax.Array,
) -> EpisodeStats:
    """Append the episodes that ended (dones [T, E]) to the ring, in SB3's order (time, then env).

    When more than W end in one call only the last W are written, as a deque(maxlen=W) keeps.
    """
    window = stats.window_return.shape[0]
    done = dones.reshape(-1) > 0.5
    rank = jnp.cumsum(done) - 1
    n_new = jnp.sum(done, dtype=jnp.int32)
    keep = done & (n_new - rank <= window)
    slot = jnp.where(keep, (stats.n_finished + rank) % window, window)  # `window` is dropped

    def put(ring, values):
        return ring.at[slot].set(values.reshape(-1).astype(ring.dtype), mode="drop")

    return stats.replace(
        window_return=put(stats.window_return, returns),
        window_length=put(stats.window_length, lengths),
        window_success=put(stats.window_success, success),
        n_finished=stats.n_finished + n_new,
    )


def window_means(stats: EpisodeStats, has_success: bool) -> dict[str, jax.Array]:
    """SB3's `rollout/ep_rew_mean`, `ep_len_mean`, `success_rate` (NaN while empty)."""
    window = stats.window_return.shape[0]
    valid = jnp.arange(window) < stats.n_finished
    count = jnp.sum(valid)

    def mean(x):
        total = jnp.sum(jnp.where(valid, x, 0.0))
        return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.nan)

    return {
        "rollout/ep_rew_mean": mean(stats.window_return),
        "rollout/ep_len_mean": mean(stats.window_length.astype(jnp.float32)),
        "rollout/success_rate": mean(stats.window_success) if has_success else jnp.float32(jnp.nan),
    }


def flat_runs_step(env: Any) -> Any:
    """`jax.vmap(env.step)` for a program that vmaps runs around the rollout (the farm): under
    that outer vmap it steps the runs' envs [R, E] as one flat batch [R * E] (`batch_step`), so
    the env's program is traced once at that size instead of being batched a second time from
    the per-run trace, which shortens the farm's trace and compile.

    Its unbatched meaning is the identity (`env.step` returns the state's structure and
    shapes), so that the per-run trace costs nothing; only its batched rule steps, and
    running it outside a vmap raises."""

    def unbatched(state, action):
        def refuse():
            raise RuntimeError("rollout.flat_runs_step ran outside the farm's runs vmap; "
                               "use rollout.batch_step(env) there")

        jax.debug.callback(refuse)
        return state

    step = jax.custom_batching.custom_vmap(unbatched)
    batched = batch_step(env)

    @step.def_vmap
    def _flat(axis_size, in_batched, state, action):
        def merge(x, b):
            x = x if b else jnp.broadcast_to(x, (axis_size,) + x.shape)
            return x.reshape((axis_size * x.shape[1],) + x.shape[2:])

        state, action = jax.tree_util.tree_map(merge, (state, action), tuple(in_batched))
        out = batched(state, action)
        out = jax.tree_util.tree_map(
            lambda x: x.reshape((axis_size, x.shape[0] // axis_size) + x.shape[1:]), out)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return step


def batch_step(env: Any) -> Any:
    """The env's step over a leading batch axis: its own `step_batch` where it has one (the MJX
    env's traces its physics loop once, outside the vmap), else `jax.vmap(env.step)`."""
    return getattr(env, "step_batch", None) or jax.vmap(env.step)


def reset_envs(env: Any, keys: jax.Array, env_params: Any = None) -> Any:
    """`env.reset` vmapped over keys [E, 2]; `env_params` (None or one run's pytree, shared by
    the E envs) is passed as reset's second argument unless None."""
    if env_params is None:
        return jax.vmap(env.reset)(keys)
    return jax.vmap(env.reset, in_axes=(0, None))(keys, env_params)


def _select_reset(done: jax.Array, reset_state: Any, next_state: Any) -> Any:
    if jax.tree_util.tree_structure(reset_state) != jax.tree_util.tree_structure(next_state):
        raise ValueError(
            "env.reset and env.step return states of different pytree structure, so the rollout "
            "cannot auto-reset with jnp.where; make reset() create every info/metrics key that "
            f"step() writes.\nreset: {jax.tree_util.tree_structure(reset_state)}\n"
            f"step:  {jax.tree_util.tree_structure(next_state)}"
        )

    def where(r, s):
        return jnp.where(done.reshape(done.shape + (1,) * (s.ndim - 1)) > 0.5, r, s)

    return jax.tree_util.tree_map(where, reset_state, next_state)


def collect_rollout(
    env: Any,
    params: networks.Params,
    env_state: Any,
    stats: EpisodeStats,
    key: jax.Array,
    *,
    n_steps: int,
    gamma: jax.Array,
    action_low: float,
    action_high: float,
    env_params: Any = None,
    step_envs: Any = None,
) -> tuple[Any, EpisodeStats, Transition, jax.Array]:
    """Run `n_steps` steps of all envs (batched `env_state`, [E, ...]) with the Gaussian policy.

    Per step, as SB3: sample a ~ N(mu(s), std); step the env with clip(a, low, high); where the
    episode was truncated add gamma * V(terminal obs) to the reward; where done, continue from a
    fresh `env.reset` (given `env_params` unless None, see module docstring). `step_envs` steps
    the batch (default `batch_step(env)`; the farm's `flat_runs_step`). Returns (env_state,
    stats, transitions [T, E], V(last obs) [E]).
    """
    step_envs = batch_step(env) if step_envs is None else step_envs
    n_envs = env_state.done.shape[0]
    has_truncation = "truncation" in env_state.info
    has_success = "success" in env_state.info

    def step(carry, step_key):
        env_state, running_return, running_length = carry
        k_action, k_reset = jax.random.split(step_key)
        obs = env_state.obs
        actions, values, log_prob = networks.sample_actions(params, obs, k_action)
        next_state = step_envs(env_state, jnp.clip(actions, action_low, action_high))
        done = next_state.done.astype(jnp.float32)
        reward = next_state.reward.astype(jnp.float32)
        if has_truncation:
            truncated = done * next_state.info["truncation"]
            terminal_values = networks.value(params, next_state.obs)
            learner_reward = losses.bootstrap_truncation(reward, terminal_values, truncated, gamma)
        else:
            learner_reward = reward
        reset_state = reset_envs(env, jax.random.split(k_reset, n_envs), env_params)
        env_state = _select_reset(done, reset_state, next_state)

        ep_return = running_return + reward
        ep_length = running_length + 1
        success = next_state.info["success"] if has_success else jnp.zeros_like(done)
        finished = (done, ep_return, ep_length, success)
        not_done = done < 0.5
        carry = (env_state, jnp.where(not_done, ep_return, 0.0), jnp.where(not_done, ep_length, 0))
        transition = Transition(obs, actions, learner_reward, done, values, log_prob)
        return carry, (transition, finished)

    carry = (env_state, stats.running_return, stats.running_length)
    (env_state, running_return, running_length), (transitions, finished) = jax.lax.scan(
        step, carry, jax.random.split(key, n_steps)
    )
    stats = record_finished(stats, *finished).replace(
        running_return=running_return, running_length=running_length
    )
    return env_state, stats, transitions, networks.value(params, env_state.obs)
