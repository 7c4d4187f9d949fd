"""Domain randomization: thread pitch and cap friction per world, redrawn at every reset.

Ranges come from the task config, or per world from a `DRRanges` pytree (so runs of one
vmapped program can randomize over different ranges); sampling takes a key, so each vmapped
world gets its own draw, carried as data in the env state (never as hidden model attributes).
"""

from __future__ import annotations

import jax
import numpy as np
from flax import struct

from bottlefarm.mjx_env.task import TaskConfig


@struct.dataclass
class WorldParams:
    pitch_m_per_rad: jax.Array  # [] Eq. 1's p
    friction_nm: jax.Array  # [] cap hinge friction torque


@struct.dataclass
class DRRanges:
    """Uniform DR ranges as data (traced, so they may differ per vmapped world or run)."""

    pitch_m_per_rad: jax.Array
    """[2] float32 (low, high) of Eq. 1's p, as `TaskConfig.pitch_range_m_per_rad`."""
    friction_nm: jax.Array
    """[2] float32 (low, high) cap hinge friction torque, as `TaskConfig.friction_range_nm`."""


def config_ranges(cfg: TaskConfig) -> DRRanges:
    """The config's ranges as a `DRRanges` of float32 host arrays [2] (validated by TaskConfig)."""
    return DRRanges(pitch_m_per_rad=np.asarray(cfg.pitch_range_m_per_rad, np.float32),
                    friction_nm=np.asarray(cfg.friction_range_nm, np.float32))


def sample_world(key: jax.Array, cfg: TaskConfig, ranges: DRRanges | None = None) -> WorldParams:
    """Uniform draw of pitch and friction within `ranges` (None: the config's ranges)."""
    k_pitch, k_fric = jax.random.split(key)
    if ranges is None:
        (p_lo, p_hi), (f_lo, f_hi) = cfg.pitch_range_m_per_rad, cfg.friction_range_nm
    else:
        (p_lo, p_hi), (f_lo, f_hi) = ranges.pitch_m_per_rad, ranges.friction_nm
    return WorldParams(
        pitch_m_per_rad=jax.random.uniform(k_pitch, (), minval=p_lo, maxval=p_hi),
        friction_nm=jax.random.uniform(k_fric, (), minval=f_lo, maxval=f_hi),
    )


def arm_jitter(key: jax.Array, cfg: TaskConfig) -> jax.Array:
    """`[14]` uniform offsets for the arm joints at reset (zeros when jitter is off)."""
    return jax.random.uniform(key, (14,), minval=-cfg.init_jitter_rad, maxval=cfg.init_jitter_rad)
