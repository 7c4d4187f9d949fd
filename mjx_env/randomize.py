"""Domain randomization per world, redrawn at every reset: thread pitch, cap friction, the grip's
torque bound, the arm servos' kp factor, actuation latency, and the action and observation
noise stds.

Ranges come from the task config, or per world from a `DRRanges` pytree (so runs of one
vmapped program can randomize over different ranges); sampling takes a key, so each vmapped
world gets its own draw, carried as data in the env state (never as hidden model attributes).
Pitch and friction come from the key's two halves as they always have; every other draw from
its own `fold_in` of the key, so adding them left the pitch and friction draws as they were.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from bottlefarm.mjx_env.task import TaskConfig


@struct.dataclass
class WorldParams:
    """One world's draw (each [] under the world's vmap). The physics ones reach the MJX model
    (`UnscrewEnv.world_model`); None keeps the model's own value."""

    pitch_m_per_rad: jax.Array  # Eq. 1's p
    friction_nm: jax.Array  # cap hinge friction torque
    grip_torque_nm: jax.Array | None = None  # torque the grip transmits before the cap slips
    servo_kp_scale: jax.Array | None = None  # factor on the arm servos' kp (kv by its sqrt)
    latency_steps: jax.Array | None = None  # int32 actuation latency, control steps
    action_noise_std: jax.Array | None = None  # Gaussian std on the action, action units
    obs_noise_std: jax.Array | None = None  # Gaussian std on the observation


@struct.dataclass
class DRRanges:
    """Uniform DR ranges as data (traced, so they may differ per vmapped world or run)."""

    pitch_m_per_rad: jax.Array
    """[2] float32 (low, high) of Eq. 1's p, as `TaskConfig.pitch_range_m_per_rad`."""
    friction_nm: jax.Array
    """[2] float32 (low, high) cap hinge friction torque, as `TaskConfig.friction_range_nm`."""
    grip_torque_nm: jax.Array
    """[2] float32 (low, high) grip torque bound, as `TaskConfig.grip_torque_range_nm`."""
    servo_kp_scale: jax.Array
    """[2] float32 (low, high) kp factor, as `TaskConfig.servo_kp_scale_range`."""
    latency_steps: jax.Array
    """[2] int32 (low, high) latency in control steps, both included, as `TaskConfig.latency_steps_range`."""
    action_noise_std: jax.Array
    """[] float32 action noise std, as `TaskConfig.action_noise_std`."""
    obs_noise_std: jax.Array
    """[] float32 observation noise std, as `TaskConfig.obs_noise`."""


def config_ranges(cfg: TaskConfig) -> DRRanges:
    """The config's ranges as a `DRRanges` of host arrays (validated by TaskConfig)."""
    f32 = lambda v: np.asarray(v, np.float32)  # noqa: E731
    return DRRanges(pitch_m_per_rad=f32(cfg.pitch_range_m_per_rad), friction_nm=f32(cfg.friction_range_nm),
                    grip_torque_nm=f32(cfg.grip_torque_range_nm), servo_kp_scale=f32(cfg.servo_kp_scale_range),
                    latency_steps=np.asarray(cfg.latency_steps_range, np.int32),
                    action_noise_std=f32(cfg.action_noise_std), obs_noise_std=f32(cfg.obs_noise))


def sample_world(key: jax.Array, cfg: TaskConfig, ranges: DRRanges | None = None) -> WorldParams:
    """Uniform draws within `ranges` (None: the config's ranges); latency uniform over the whole
    steps of its range. A degenerate range (low = high) draws exactly its value."""
    r = config_ranges(cfg) if ranges is None else ranges
    k_pitch, k_fric = jax.random.split(key)
    k_grip, k_kp, k_lat = (jax.random.fold_in(key, i) for i in (2, 3, 4))

    def uniform(k, lo_hi):
        lo, hi = lo_hi[0], lo_hi[1]
        # `where` returns the bound itself for a fixed value (uniform's lo + u * (hi - lo) may not).
        return jnp.where(lo == hi, lo, jax.random.uniform(k, (), minval=lo, maxval=hi))

    lat = jnp.asarray(r.latency_steps, jnp.int32)
    return WorldParams(
        pitch_m_per_rad=jax.random.uniform(k_pitch, (), minval=r.pitch_m_per_rad[0], maxval=r.pitch_m_per_rad[1]),
        friction_nm=jax.random.uniform(k_fric, (), minval=r.friction_nm[0], maxval=r.friction_nm[1]),
        grip_torque_nm=uniform(k_grip, jnp.asarray(r.grip_torque_nm, jnp.float32)),
        servo_kp_scale=uniform(k_kp, jnp.asarray(r.servo_kp_scale, jnp.float32)),
        latency_steps=jax.random.randint(k_lat, (), lat[0], lat[1] + 1),
        action_noise_std=jnp.asarray(r.action_noise_std, jnp.float32),
        obs_noise_std=jnp.asarray(r.obs_noise_std, jnp.float32),
    )


def arm_jitter(key: jax.Array, cfg: TaskConfig) -> jax.Array:
    """`[14]` uniform offsets for the arm joints at reset (zeros when jitter is off)."""
    return jax.random.uniform(key, (14,), minval=-cfg.init_jitter_rad, maxval=cfg.init_jitter_rad)
