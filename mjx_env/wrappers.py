"""Batched-training wrappers: Brax's vmap + episode limit + auto-reset around the env."""

from __future__ import annotations

from brax.envs.base import State, Wrapper
from brax.envs.wrappers import training as brax_training

from bottlefarm.mjx_env.unscrew import UnscrewEnv


class _DoneOnSuccessOnly(Wrapper):
    """Leave the step limit to Brax's EpisodeWrapper, which flags truncation only when the
    env itself is not done; the env's own limit would otherwise hide every truncation."""

    def _strip(self, state: State) -> State:
        info = {**state.info, "truncation": state.info["truncation"] * 0}
        return state.replace(done=state.info["success"], info=info)

    def reset(self, rng):
        return self._strip(self.env.reset(rng))

    def step(self, state, action):
        return self._strip(self.env.step(state, action))


def wrap_for_training(env: UnscrewEnv, episode_length: int | None = None, action_repeat: int = 1):
    """Brax's training stack (what `brax.training.agents.ppo.train` applies) around `env`.

    `episode_length` defaults to the env's own `max_episode_steps`.
    """
    return brax_training.wrap(
        _DoneOnSuccessOnly(env), episode_length=episode_length or env.cfg.max_episode_steps,
        action_repeat=action_repeat,
    )
