"""The "real robot" stand-in of Fig. 11: imperfections of a real TIAGo++ on top of the CPU full task.

The joint calibration error, the F/T bias and the contact grasps are never in training; the
default latency (1 step) and observation noise (0.002) lie inside `configs/paper_full_dr.yaml`'s
ranges and outside the other studies'; the servos (kp x 0.5), pitch and friction lie outside every
study's range. `evaluation.heldout` sweeps each beyond every training range.

`RealismConfig` (frozen, one docstring per field) says how large each imperfection is;
`RealWorld(cfg, seed)` draws one episode's values (pitch, friction, joint offsets, F/T bias)
and implements `pipeline.unscrew.Realism`, the hooks the CPU unscrew loop calls:

- actuation latency: the action that reaches the arms is the one the policy chose
  `latency_steps` control steps earlier (zeros before that: the arms have not moved yet);
- joint calibration error: each arm joint's encoder reads `q_true - offset` (offset drawn per
  episode); FK, the Eq. 3 observation, theta and the IK seed see the measured values, and the
  servo targets go through the same offset (so there is no jolt at the start, but every pose
  the controller believes in is slightly wrong);
- servo tracking: the arms' position gains scaled by `servo_gain_scale` (kv by its square root,
  which keeps the damping ratio), so the joints lag their targets within a control step;
- F/T sensor: a per-episode bias (drift after K_b was calibrated, so Eq. 2 does not cancel it)
  plus Gaussian noise on each reading;
- observation noise: Gaussian, on the 24 floats the policy reads;
- thread pitch and cap friction drawn from held-out ranges, outside the training DR
  (configs/paper.yaml: pitch 2.0-3.5 mm/turn, friction 0.1-0.6 N*m).

Everything is applied after the hand-over (`pipeline.grasp.set_up_unscrew`): the grasp stage is
not what is under test. This module does not import JAX (the pipeline never does).
"""

from __future__ import annotations

import collections
import dataclasses
import math
from typing import Any

import mujoco
import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.assets import ids as I
from bottlefarm.common.errors import UserError

MM_PER_TURN_TO_M_PER_RAD = 1e-3 / (2.0 * math.pi)


class RealismConfigError(UserError, ValueError):
    """A realism setting of the wrong shape, type or range; the message names it and the form it takes."""


def _plain(value: Any) -> Any:
    """Tuples as lists, as the value was typed on the command line."""
    return [_plain(v) for v in value] if isinstance(value, (list, tuple)) else value


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _pair(key: str, value: Any, example: str, whole: Any = None) -> tuple[float, float]:
    """`value` (an element of `whole`, if given) as a (low, high) pair of finite floats, else a
    RealismConfigError showing `example`."""
    if not isinstance(value, (list, tuple)) or len(value) != 2 or not all(_is_number(v) for v in value):
        shown = list(value) if isinstance(value, tuple) else value
        where = "" if whole is None else f" (item {shown!r})"
        raise RealismConfigError(f"realism {key}={_plain(value if whole is None else whole)!r}{where}: "
                                 f"expected {example}")
    return float(value[0]), float(value[1])


@dataclasses.dataclass(frozen=True)
class RealismConfig:
    """How far the "real" unscrew stage is from the training simulation (see the module doc)."""

    latency_steps: int = 1
    """Actuation latency in control steps (0.1 s each): the arms get the action chosen this many steps ago."""
    joint_offset_std_rad: float = 0.003
    """Std of the per-episode encoder offset of each arm joint (rad)."""
    servo_gain_scale: float = 0.5
    """Factor on the arm servos' kp (kv by its square root); 1 keeps the model's gains."""
    ft_noise_std_n: float = 0.5
    """Std of the Gaussian noise on each right-wrist F_z reading (N)."""
    ft_bias_max_n: float = 1.0
    """The F/T bias (drift after the K_b calibration) is drawn uniformly in +-this per episode (N)."""
    obs_noise_std: float = 0.002
    """Std of the Gaussian noise on the observation the policy reads (m for positions, unitless for R)."""
    pitch_ranges_mm_per_turn: tuple[tuple[float, float], ...] | None = ((1.8, 2.0), (3.5, 4.0))
    """Held-out thread pitches, drawn uniformly over the union of these intervals; None keeps
    the scene's nominal 2.7 mm/turn."""
    friction_range_nm: tuple[float, float] | None = (0.6, 0.8)
    """Held-out cap hinge friction torque, drawn uniformly; None keeps the nominal 0.3 N*m."""

    def __post_init__(self):
        numbers = ("joint_offset_std_rad", "servo_gain_scale", "ft_noise_std_n", "ft_bias_max_n", "obs_noise_std")
        checks = {
            "latency_steps": isinstance(self.latency_steps, int) and not isinstance(self.latency_steps, bool)
            and self.latency_steps >= 0,
            **{key: _is_number(getattr(self, key)) for key in numbers},
        }
        checks["joint_offset_std_rad"] &= checks["joint_offset_std_rad"] and self.joint_offset_std_rad >= 0
        checks["servo_gain_scale"] &= checks["servo_gain_scale"] and 0 < self.servo_gain_scale <= 10
        for key in ("ft_noise_std_n", "ft_bias_max_n", "obs_noise_std"):
            checks[key] &= checks[key] and getattr(self, key) >= 0
        for key, ok in checks.items():
            if not ok:
                raise RealismConfigError(f"realism {key}={getattr(self, key)!r} is out of range "
                                         "(latency_steps: int >= 0; servo_gain_scale in (0, 10]; the rest "
                                         "finite numbers >= 0)")
        if self.pitch_ranges_mm_per_turn is not None:
            pitch = self.pitch_ranges_mm_per_turn
            example = "a list of [low, high] intervals in mm/turn, e.g. [[1.8, 2.0], [3.5, 4.0]]"
            if not isinstance(pitch, (list, tuple)) or not pitch:
                raise RealismConfigError(f"realism pitch_ranges_mm_per_turn={pitch!r}: expected {example}")
            for interval in pitch:
                lo, hi = _pair("pitch_ranges_mm_per_turn", interval, example, whole=pitch)
                if not 0 < lo <= hi:
                    raise RealismConfigError(f"realism pitch_ranges_mm_per_turn interval {(lo, hi)}: "
                                             f"need 0 < low <= high")
        if self.friction_range_nm is not None:
            lo, hi = _pair("friction_range_nm", self.friction_range_nm, "a [low, high] pair in N*m, e.g. [0.6, 0.8]")
            if not 0 <= lo <= hi:
                raise RealismConfigError(f"realism friction_range_nm={(lo, hi)}: need 0 <= low <= high")

    @classmethod
    def off(cls) -> RealismConfig:
        """No imperfection: the plain CPU unscrew loop at the nominal pitch and friction."""
        return cls(latency_steps=0, joint_offset_std_rad=0.0, servo_gain_scale=1.0, ft_noise_std_n=0.0,
                   ft_bias_max_n=0.0, obs_noise_std=0.0, pitch_ranges_mm_per_turn=None, friction_range_nm=None)

    @classmethod
    def from_dict(cls, values: dict[str, Any], base: RealismConfig | None = None) -> RealismConfig:
        """`base` (default: the defaults) with `values` replaced; unknown keys fail naming the allowed ones."""
        allowed = {f.name for f in dataclasses.fields(cls)}
        unknown = set(values) - allowed
        if unknown:
            raise RealismConfigError(f"unknown realism option(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        v = dict(values)
        pitch = v.get("pitch_ranges_mm_per_turn")
        if isinstance(pitch, (list, tuple)):  # the shapes and numbers are checked by __post_init__
            v["pitch_ranges_mm_per_turn"] = tuple(tuple(r) if isinstance(r, (list, tuple)) else r for r in pitch)
        if isinstance(v.get("friction_range_nm"), list):
            v["friction_range_nm"] = tuple(v["friction_range_nm"])
        if isinstance(v.get("latency_steps"), float) and v["latency_steps"].is_integer():
            v["latency_steps"] = int(v["latency_steps"])
        return dataclasses.replace(base or cls(), **v)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def is_off(self) -> bool:
        return self == RealismConfig.off()


def _draw_pitch_m_per_rad(ranges, rng: np.random.Generator) -> float:
    widths = np.array([hi - lo for lo, hi in ranges], float)
    if widths.sum() > 0:
        k = int(rng.choice(len(ranges), p=widths / widths.sum()))
    else:
        k = int(rng.integers(len(ranges)))
    lo, hi = ranges[k]
    return float(rng.uniform(lo, hi)) * MM_PER_TURN_TO_M_PER_RAD


class RealWorld:
    """One "real" episode: its draws (made at construction from `seed`) and the
    `pipeline.unscrew.Realism` hooks. Call `apply_to_model` after the hand-over, then pass it
    as `run_unscrew(..., realism=world)`."""

    def __init__(self, cfg: RealismConfig, seed: int):
        self.cfg = cfg
        self.seed = int(seed)
        rng = np.random.default_rng(self.seed)
        self.pitch_m_per_rad = (None if cfg.pitch_ranges_mm_per_turn is None
                                else _draw_pitch_m_per_rad(cfg.pitch_ranges_mm_per_turn, rng))
        self.friction_nm = None if cfg.friction_range_nm is None else float(rng.uniform(*cfg.friction_range_nm))
        self.joint_offset_rad = {s: rng.normal(0.0, cfg.joint_offset_std_rad, 7) if cfg.joint_offset_std_rad > 0
                                 else np.zeros(7) for s in C.SIDES}
        self.ft_bias_n = float(rng.uniform(-cfg.ft_bias_max_n, cfg.ft_bias_max_n)) if cfg.ft_bias_max_n > 0 else 0.0
        self._rng = rng  # per-step noise continues from the same stream
        self._queue: collections.deque = collections.deque()
        self._q_index: dict[str, np.ndarray] = {}

    # --- the world ------------------------------------------------------------------------
    def apply_to_model(self, model: mujoco.MjModel) -> None:
        """Held-out pitch and friction, and the servo gain scale, written into `model` (a copy of
        `full_task`). Thread equality: hinge = slide / p, so `eq_data[thread, 1] = 1 / p`."""
        ids = I.scene_ids(model)
        if ids.thread_eq is None:
            raise ValueError("RealWorld needs a scene with the cap's thread (full_task)")
        if self.pitch_m_per_rad is not None:
            model.eq_data[ids.thread_eq, 1] = 1.0 / self.pitch_m_per_rad
        if self.friction_nm is not None:
            model.dof_frictionloss[ids.cap_hinge_dof] = self.friction_nm
        s = self.cfg.servo_gain_scale
        if s != 1.0:
            for side in C.SIDES:
                a = ids.arm(side).ctrl
                model.actuator_gainprm[a, 0] *= s
                model.actuator_biasprm[a, 1] *= s
                model.actuator_biasprm[a, 2] *= math.sqrt(s)

    def draws(self) -> dict[str, Any]:
        """This episode's drawn values, JSON-ready."""
        return {
            "seed": self.seed,
            "pitch_mm_per_turn": (None if self.pitch_m_per_rad is None
                                  else self.pitch_m_per_rad / MM_PER_TURN_TO_M_PER_RAD),
            "friction_nm": self.friction_nm,
            "joint_offset_rad": {s: self.joint_offset_rad[s].tolist() for s in C.SIDES},
            "ft_bias_n": self.ft_bias_n,
        }

    # --- pipeline.unscrew.Realism hooks ---------------------------------------------------
    def start(self, ctl) -> None:
        self._q_index = {s: np.array([ctl.kin.q_index[j] for j in C.ARM_JOINTS[s]]) for s in C.SIDES}
        self._queue = collections.deque(np.zeros(2) for _ in range(self.cfg.latency_steps))

    def measured_q(self, q: np.ndarray) -> np.ndarray:
        if self.cfg.joint_offset_std_rad == 0:
            return q
        q = q.copy()
        for s in C.SIDES:
            q[self._q_index[s]] -= self.joint_offset_rad[s]
        return q

    def command(self, side: str, q_arm: np.ndarray) -> np.ndarray:
        return np.asarray(q_arm) + self.joint_offset_rad[side]

    def observe(self, obs: np.ndarray) -> np.ndarray:
        if self.cfg.obs_noise_std == 0:
            return obs
        return (obs + self._rng.normal(0.0, self.cfg.obs_noise_std, obs.shape)).astype(obs.dtype)

    def act(self, action: np.ndarray) -> np.ndarray:
        self._queue.append(np.asarray(action, float).copy())
        return self._queue.popleft()

    def force(self, force_z_n: float) -> float:
        noise = self._rng.normal(0.0, self.cfg.ft_noise_std_n) if self.cfg.ft_noise_std_n > 0 else 0.0
        return float(force_z_n) + self.ft_bias_n + noise
