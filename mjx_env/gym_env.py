"""The CPU twin as a Gymnasium env: same model, observation, reward and control law as MJX.

Pitch and friction are drawn per episode from the task config's ranges (NumPy generator
seeded through `reset(seed=...)`), or fixed with `reset(options={"pitch_m_per_rad": p,
"friction_nm": f})` so an episode can replay an MJX world's draw.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from bottlefarm.mjx_env import task as T
from bottlefarm.mjx_env.cpu import UnscrewSim


class UnscrewGymEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, scene: str = "unscrew", cfg: T.TaskConfig | None = None):
        self.cfg = cfg or T.TaskConfig()
        self.sim = UnscrewSim(scene, self.cfg)
        self.observation_space = gym.spaces.Box(T.OBS_LOW, T.OBS_HIGH, (T.OBS_SIZE,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (T.ACTION_SIZE,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        rng = self.np_random
        pitch = options.get("pitch_m_per_rad", rng.uniform(*self.cfg.pitch_range_m_per_rad))
        friction = options.get("friction_nm", rng.uniform(*self.cfg.friction_range_nm))
        self.sim.rng = rng
        self.sim.set_world_params(pitch, friction)
        offset = options.get("arm_qpos_offset")
        if offset is None and self.cfg.init_jitter_rad > 0:
            offset = rng.uniform(-self.cfg.init_jitter_rad, self.cfg.init_jitter_rad, 14)
        obs = self.sim.reset(offset)
        return obs, self._info({"relative_angle": 0.0, "success": False})

    def _info(self, out: dict) -> dict:
        return {
            "relative_angle": out["relative_angle"],
            "is_success": out["success"],
            "pitch": self.sim.pitch_m_per_rad,
            "friction": self.sim.friction_nm,
            **self.sim.thread_state(),
        }

    def step(self, action):
        out = self.sim.step(action)
        terminated = out["success"]
        truncated = out["truncated"] and not terminated
        return out["obs"], out["reward"], terminated, truncated, self._info(out)
