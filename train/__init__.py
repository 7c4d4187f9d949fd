"""PPO training core: stable-baselines3's PPO maths in JAX, one pure function per run.

`train/` knows the brax `Env` interface only (reset, step, action_size, State.obs/reward/done/
info["truncation"]/info["success"]), never a particular robot; per-run env data (e.g. DR
ranges) is an opaque pytree passed as `reset(key, env_params)`, built by the env's
`dr_params`.

Importing this package does not import JAX: its names load on first use, so `train.keyvalue`
(YAML values) works without it. `train.sweep` imports `train.config` and so JAX, but checks a
config before any env is built or anything compiles.
"""

import importlib

_EXPORTS = {
    "PPOConfig": "config",
    "PPOHParams": "config",
    "from_sb3_state_dict": "networks",
    "to_sb3_state_dict": "networks",
    "PPOTrain": "ppo",
    "TrainState": "ppo",
    "make_train": "ppo",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
