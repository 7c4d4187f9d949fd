"""The CPU twin as a Gymnasium env: same model, observation, reward, control law and actuation
as MJX.

Pitch, friction, the grip's torque bound, the servo kp factor and the actuation latency are
drawn per episode from the task config's ranges (NumPy generator seeded through
`reset(seed=...)`; all but pitch and friction only where their range is not a single value, so
with them off the generator's stream is what it was without them); the action and observation
noise stds are the config's `action_noise_std` and `obs_noise`, as the MJX env draws them.
`reset(options={"pitch_m_per_rad": p, "friction_nm": f, "grip_torque_nm": g,
"servo_kp_scale": s, "latency_steps": k, "action_noise_std": a, "obs_noise_std": o})` fixes
any of them, so an episode can replay an MJX world's draw. `info` carries the draw under the
MJX env's `state.info` names (`pitch`, `friction`, `grip_torque`, `servo_kp_scale`,
`latency_steps`, `action_noise_std`, `obs_noise_std`) and, after a step, `action_queue`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from bottlefarm.mjx_env import task as T
from bottlefarm.mjx_env.cpu import UnscrewSim


def _draw(rng: np.random.Generator, low_high: tuple[float, float]) -> float:
    """Uniform in [low, high]; the value itself, with no draw, for a single-value range."""
    lo, hi = low_high
    return float(lo) if lo == hi else float(rng.uniform(lo, hi))


def _draw_steps(rng: np.random.Generator, low_high: tuple[int, int]) -> int:
    """Uniform over the whole steps of [low, high], both included; the value itself, with no
    draw, for a single-value range."""
    lo, hi = (int(v) for v in low_high)
    return lo if lo == hi else int(rng.integers(lo, hi + 1))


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
        grip = options.get("grip_torque_nm", _draw(rng, self.cfg.grip_torque_range_nm))
        kp = options.get("servo_kp_scale", _draw(rng, self.cfg.servo_kp_scale_range))
        latency = options.get("latency_steps", _draw_steps(rng, self.cfg.latency_steps_range))
        self.sim.rng = rng
        self.sim.set_world_params(pitch, friction, grip, kp, latency, options.get("action_noise_std"),
                                  options.get("obs_noise_std"))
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
            "grip_torque": self.sim.grip_torque_nm,
            "servo_kp_scale": self.sim.servo_kp_scale,
            "latency_steps": self.sim.latency_steps,
            "action_noise_std": self.sim.action_noise_std,
            "obs_noise_std": self.sim.obs_noise_std,
            **self.sim.thread_state(),
        }

    def step(self, action):
        if np.shape(action) != self.action_space.shape:
            raise ValueError(f"action of shape {np.shape(action)}: the task takes {T.ACTION_SIZE} values "
                             f"(the left and right grippers' angle increments, each in [-1, 1])")
        out = self.sim.step(action)
        terminated = out["success"]
        truncated = out["truncated"] and not terminated
        return out["obs"], out["reward"], terminated, truncated, {**self._info(out),
                                                                  "action_queue": self.sim.action_queue.copy()}
