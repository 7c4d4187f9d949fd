"""PPO configuration: the static `PPOConfig` and the per-run, traced `PPOHParams`.

Defaults are stable-baselines3's PPO with the paper's learning rate (1e-3) and gamma (0.99),
spread over 16 envs x 128 steps = SB3's 2048 samples per update.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from bottlefarm.common import kinds


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Static PPO settings (shapes and loop lengths); float fields are the per-run defaults."""

    n_envs: int = 16
    """Parallel envs per run (SB3 `n_envs`)."""
    n_steps: int = 128
    """Steps per env per update (SB3 `n_steps`); samples per update = n_envs * n_steps."""
    n_epochs: int = 10
    """Passes over the rollout per update (SB3 `n_epochs`)."""
    batch_size: int = 64
    """Minibatch size (SB3 `batch_size`); must divide n_envs * n_steps."""
    learning_rate: float = 1e-3
    """Adam step size, constant (the paper's; SB3's default is 3e-4). Per-run via PPOHParams."""
    gamma: float = 0.99
    """Discount factor. Per-run via PPOHParams."""
    gae_lambda: float = 0.95
    """GAE lambda. Per-run via PPOHParams."""
    clip_range: float = 0.2
    """PPO ratio clip epsilon. Per-run via PPOHParams."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient. Per-run via PPOHParams."""
    vf_coef: float = 0.5
    """Value loss coefficient. Per-run via PPOHParams."""
    max_grad_norm: float = 0.5
    """Global gradient norm clip, as torch's `clip_grad_norm_`. Per-run via PPOHParams."""
    adam_eps: float = 1e-5
    """Adam epsilon (SB3 sets 1e-5; torch's default is 1e-8)."""
    normalize_advantage: bool = True
    """Normalize advantages per minibatch with (adv - mean) / (unbiased std + 1e-8)."""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden widths of both the policy and the value MLP (SB3 `net_arch`)."""
    log_std_init: float = 0.0
    """Initial log standard deviation of the Gaussian policy."""
    action_low: float = -1.0
    """Lower bound of the action box; sampled actions are clipped to it before env.step."""
    action_high: float = 1.0
    """Upper bound of the action box."""
    stats_window: int = 100
    """Finished episodes averaged in rollout/ep_rew_mean etc. (SB3 `stats_window_size`)."""

    def __post_init__(self) -> None:
        if isinstance(self.hidden_sizes, list):
            object.__setattr__(self, "hidden_sizes", tuple(self.hidden_sizes))
        for f in dataclasses.fields(self):
            _check_type(f.name, getattr(self, f.name), f.type)
            if f.type == "float" and not math.isfinite(getattr(self, f.name)):
                raise ValueError(f"PPOConfig.{f.name} must be a finite number, got {getattr(self, f.name)!r}")
        positive = ("n_envs", "n_steps", "n_epochs", "batch_size", "learning_rate", "clip_range",
                    "max_grad_norm", "adam_eps", "stats_window")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"PPOConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("gamma", "gae_lambda"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"PPOConfig.{name} must be in [0, 1], got {getattr(self, name)!r}")
        for name in ("ent_coef", "vf_coef"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"PPOConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.samples_per_update % self.batch_size:
            raise ValueError(
                f"PPOConfig.batch_size={self.batch_size} must divide n_envs * n_steps = "
                f"{self.samples_per_update}; pick a divisor such as "
                f"{_divisors_near(self.samples_per_update, self.batch_size)}"
            )
        if not self.hidden_sizes or any(h <= 0 for h in self.hidden_sizes):
            raise ValueError(
                f"PPOConfig.hidden_sizes must be a non-empty tuple of positive ints, got "
                f"{self.hidden_sizes!r}"
            )
        if not self.action_low < self.action_high:
            raise ValueError(
                f"PPOConfig.action_low={self.action_low} must be < action_high={self.action_high}"
            )

    @property
    def samples_per_update(self) -> int:
        """Transitions collected per update, n_envs * n_steps (SB3's rollout buffer size)."""
        return self.n_envs * self.n_steps

    @property
    def n_minibatches(self) -> int:
        """Gradient steps per epoch."""
        return self.samples_per_update // self.batch_size

    @classmethod
    def from_dict(cls, overrides: Mapping[str, Any]) -> PPOConfig:
        """Defaults overridden by `overrides` (e.g. parsed YAML); unknown keys are an error."""
        allowed = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(overrides) - set(allowed))
        if unknown:
            raise KeyError(f"unknown PPOConfig key(s) {unknown}; allowed keys: {allowed}")
        return cls(**overrides)


# The kind of each PPOConfig annotation: (test, what a user should write).
_FIELD_KINDS = {
    "int": (kinds.is_whole, "a whole number"),
    "float": (kinds.is_number, "a number"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "tuple[int, ...]": (lambda v: isinstance(v, (tuple, list)) and all(map(kinds.is_whole, v)),
                        "a list of whole numbers"),
}


def _check_type(name: str, value: Any, annotation: str) -> None:
    ok, want = _FIELD_KINDS[annotation]
    if not ok(value):
        raise TypeError(f"PPOConfig.{name}: {kinds.mismatch(want, value)}")


def _divisors_near(n: int, target: int) -> list[int]:
    divisors = [d for d in range(1, n + 1) if n % d == 0]
    return sorted(divisors, key=lambda d: abs(d - target))[:3]


@flax.struct.dataclass
class PPOHParams:
    """Hyperparameters that may differ between vmapped runs; each is a float32 scalar per run."""

    learning_rate: jax.Array
    """Adam step size."""
    gamma: jax.Array
    """Discount factor (GAE and the truncation bootstrap)."""
    gae_lambda: jax.Array
    """GAE lambda."""
    clip_range: jax.Array
    """PPO ratio clip epsilon."""
    ent_coef: jax.Array
    """Entropy bonus coefficient."""
    vf_coef: jax.Array
    """Value loss coefficient."""
    max_grad_norm: jax.Array
    """Global gradient norm clip."""

    @classmethod
    def from_config(cls, cfg: PPOConfig, **overrides: float) -> PPOHParams:
        """The config's defaults as float32 arrays, with overrides (e.g. learning_rate=3e-4)."""
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(overrides) - set(names))
        if unknown:
            raise KeyError(f"unknown PPOHParams field(s) {unknown}; allowed: {names}")
        values = {n: overrides.get(n, getattr(cfg, n)) for n in names}
        return cls(**{n: jnp.asarray(v, jnp.float32) for n, v in values.items()})
