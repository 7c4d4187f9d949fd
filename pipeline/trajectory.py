"""Time parameterization of a joint-space polyline under velocity and acceleration limits.

The planner's path is a polyline (straight segments in joint space, collision-checked as
such). Following it exactly means stopping at each corner: a velocity that turns a corner
at speed needs an unbounded acceleration. So each straight segment q(s) = q0 + s (q1 - q0),
s in [0, 1], gets a rest-to-rest trapezoidal (or triangular) profile in s, shared by all
joints (synchronized: they start, cruise and stop together), with

    s' <= min_j v_j / |dq_j|,   s'' <= min_j a_j / |dq_j|

so every joint stays within its own limits and the fastest-limited joint sets the pace.
Collinear waypoints (the planner's interpolated states) are merged first, so the robot stops
only at the path's true corners (the simplified path's few vertices).
Sampled at the control period, finite differences of the samples are averages of the exact
velocity and acceleration, hence within the limits too.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.pipeline import kinematics


@dataclasses.dataclass(frozen=True)
class TimingConfig:
    accel_limit_rad_s2: float = 2.0
    """Joint acceleration limit, rad/s^2 (the URDF has none)."""
    velocity_scale: float = 1.0
    """Fraction of the URDF velocity limits to use (0, 1]."""
    dt_s: float = 0.01
    """Control period at which the trajectory is sampled."""
    collinear_tol: float = 1e-6
    """Consecutive segments whose unit directions differ by less than this are merged."""

    def __post_init__(self):
        if not self.accel_limit_rad_s2 > 0:
            raise ValueError(f"accel_limit_rad_s2 must be > 0, got {self.accel_limit_rad_s2}")
        if not 0 < self.velocity_scale <= 1:
            raise ValueError(f"velocity_scale must be in (0, 1], got {self.velocity_scale}")
        if not self.dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {self.dt_s}")


@dataclasses.dataclass(frozen=True)
class Trajectory:
    t_s: np.ndarray  # [M] sample times, 0, dt, ..., >= duration
    q: np.ndarray  # [M, n] positions, rad
    qd: np.ndarray  # [M, n] exact velocities, rad/s
    vertices: np.ndarray  # [K, n] corners the motion stops at (start and goal included)
    vertex_t_s: np.ndarray  # [K] when each corner is reached
    duration_s: float


def arm_velocity_limits(side: str) -> np.ndarray:
    """[7] URDF velocity limits of one arm's joints, rad/s (Pinocchio's `velocityLimit`)."""
    kin = kinematics.load()
    return np.array([kin.model.velocityLimit[kin.q_index[j]] for j in C.ARM_JOINTS[side]])


def merge_collinear(path: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Corners of the polyline `path` [N, n] (first and last kept; repeated points dropped)."""
    path = np.asarray(path, float)
    pts = [path[0]]
    for p in path[1:]:
        if np.linalg.norm(p - pts[-1]) > 1e-12:
            pts.append(p)
    if len(pts) < 3:
        return np.array(pts if len(pts) > 1 else [path[0], path[-1]])
    out = [pts[0]]
    for i in range(1, len(pts) - 1):
        u1 = pts[i] - out[-1]
        u2 = pts[i + 1] - pts[i]
        if np.linalg.norm(u1 / np.linalg.norm(u1) - u2 / np.linalg.norm(u2)) > tol:
            out.append(pts[i])
    out.append(pts[-1])
    return np.array(out)


def _segment_profile(dq: np.ndarray, v_max: np.ndarray, a_max: np.ndarray):
    """(duration, accel-phase time, s'_peak, s''_max) of the rest-to-rest profile in s."""
    mag = np.abs(dq)
    moving = mag > 0
    sd_max = np.min(v_max[moving] / mag[moving])
    sdd_max = np.min(a_max[moving] / mag[moving])
    t_acc = sd_max / sdd_max
    if sdd_max * t_acc**2 >= 1.0:  # triangle: the cruise speed is never reached
        t_acc = np.sqrt(1.0 / sdd_max)
        return 2 * t_acc, t_acc, sdd_max * t_acc, sdd_max
    cruise = (1.0 - sdd_max * t_acc**2) / sd_max
    return 2 * t_acc + cruise, t_acc, sd_max, sdd_max


def _s_of_t(t, T, t_acc, sd_peak, sdd):
    """Position s(t) and speed s'(t) of one profile at times t (array, 0 <= t <= T)."""
    t = np.clip(t, 0.0, T)
    s = np.where(
        t < t_acc, 0.5 * sdd * t**2,
        np.where(t <= T - t_acc, 0.5 * sdd * t_acc**2 + sd_peak * (t - t_acc), 1.0 - 0.5 * sdd * (T - t) ** 2),
    )
    sd = np.where(t < t_acc, sdd * t, np.where(t <= T - t_acc, sd_peak, sdd * (T - t)))
    return s, sd


def time_parameterize(path: np.ndarray, v_max: np.ndarray, a_max, dt_s: float,
                      collinear_tol: float = 1e-6) -> Trajectory:
    """Sample a rest-to-rest, corner-stopping timing of `path` [N, n] every `dt_s` seconds.

    v_max: [n] joint velocity limits, rad/s; a_max: scalar or [n] acceleration limits, rad/s^2.
    The last sample is the goal, held from `duration_s` to the next multiple of dt_s.
    """
    path = np.asarray(path, float)
    if path.ndim != 2 or len(path) < 1:
        raise ValueError(f"path must be [N, n] with N >= 1, got shape {path.shape}")
    n = path.shape[1]
    v_max = np.broadcast_to(np.asarray(v_max, float), (n,))
    a_max = np.broadcast_to(np.asarray(a_max, float), (n,))
    if np.any(v_max <= 0) or np.any(a_max <= 0):
        raise ValueError(f"limits must be positive, got v_max {v_max}, a_max {a_max}")
    verts = merge_collinear(path, collinear_tol)
    if np.all(verts == verts[0]):  # nothing to move
        verts = verts[:1]
    profiles = [_segment_profile(verts[i + 1] - verts[i], v_max, a_max) for i in range(len(verts) - 1)]
    ends = np.cumsum([0.0] + [p[0] for p in profiles])
    duration = float(ends[-1])
    m = int(np.ceil(duration / dt_s - 1e-9)) + 1
    t = np.arange(m) * dt_s
    q = np.repeat(verts[-1][None], m, axis=0)
    qd = np.zeros((m, n))
    for i, (T, t_acc, sd_peak, sdd) in enumerate(profiles):
        mask = (t >= ends[i]) & (t < ends[i + 1])
        s, sd = _s_of_t(t[mask] - ends[i], T, t_acc, sd_peak, sdd)
        dq = verts[i + 1] - verts[i]
        q[mask] = verts[i] + s[:, None] * dq
        qd[mask] = sd[:, None] * dq
    return Trajectory(t_s=t, q=q, qd=qd, vertices=verts, vertex_t_s=ends, duration_s=duration)


def arm_trajectory(side: str, path: np.ndarray, config: TimingConfig = TimingConfig()) -> Trajectory:
    """Timing of one arm's joint path [N, 7] within its URDF velocity limits (scaled) and
    `config.accel_limit_rad_s2`, sampled at `config.dt_s`."""
    path = np.asarray(path, float)
    if path.ndim != 2 or path.shape[1] != 7:
        raise ValueError(f"path must be [N, 7] (one arm), got shape {path.shape}")
    v = arm_velocity_limits(side) * config.velocity_scale
    return time_parameterize(path, v, config.accel_limit_rad_s2, config.dt_s, config.collinear_tol)
