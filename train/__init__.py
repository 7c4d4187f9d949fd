"""PPO training core: stable-baselines3's PPO maths in JAX, one pure function per run.

`train/` knows the brax `Env` interface only (reset, step, action_size, State.obs/reward/done/
info["truncation"]/info["success"]), never a particular robot; per-run env data (e.g. DR
ranges) is an opaque pytree passed as `reset(key, env_params)`, built by the env's
`dr_params`.
"""

from train.config import PPOConfig, PPOHParams
from train.networks import from_sb3_state_dict, to_sb3_state_dict
from train.ppo import PPOTrain, TrainState, make_train

__all__ = [
    "PPOConfig",
    "PPOHParams",
    "PPOTrain",
    "TrainState",
    "from_sb3_state_dict",
    "make_train",
    "to_sb3_state_dict",
]
