"""Inverse kinematics of one arm's grasp frame (Pinocchio), damped least squares.

Levenberg-Marquardt steps on the frame Jacobian in `LOCAL_WORLD_ALIGNED` (linear rows: the
frame origin's world velocity; angular rows: the world angular velocity):

    e = [p* - p ; log3(R* R^T)]                      (6, world frame)
    dq = J^T (J J^T + lambda I)^-1 e,  lambda = lambda_0 |e|^2 + lambda_min   (Sugihara 2011)

over the arm's 7 joints (and the torso lift, when asked). Each step is clamped to the URDF
joint limits; a start that stalls (typically against a limit) is followed by a random one.
With `approach` in place of `rotation` only the grasp frame's approach axis (its x axis, out of the palm: see
`assets/urdf.py`'s gripper) is constrained, a 5-D task: the angular error is a x a* and the
angular rows are projected off a, leaving the roll about the approach axis free.

A solution whose 6x7 arm Jacobian has a smallest singular value below
`IKConfig.min_singular_value` is refused: near a singularity the next small Cartesian
correction (the unscrew loop's, the approach's) needs large joint speeds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from bottlefarm.assets import constants as C
from bottlefarm.assets import scenes
from bottlefarm.pipeline import kinematics

APPROACH_AXIS = 0  # grasp frame's x axis points from the palm out between the fingers


class IKError(RuntimeError):
    """No configuration within the limits reaches the target (message: target, residual)."""


class IKSingularError(IKError):
    """The target is reached only near a singular configuration."""


@dataclasses.dataclass(frozen=True)
class IKConfig:
    pos_tol_m: float = 1e-4
    """Converged when the position error is below this."""
    rot_tol_rad: float = 1e-4
    """... and the orientation (or approach-axis) error is below this."""
    max_iters: int = 200
    """Levenberg-Marquardt iterations per start."""
    restarts: int = 20
    """Random starts tried after the seed (uniform within the joint limits)."""
    lambda_0: float = 1e-2
    """Damping per squared error (Sugihara's lambda = lambda_0 |e|^2 + lambda_min)."""
    lambda_min: float = 1e-6
    """Damping floor, keeps the step bounded near singularities."""
    max_step_rad: float = 0.3
    """Largest joint change per iteration (infinity norm)."""
    min_singular_value: float = 0.02
    """Refuse solutions whose 6x7 arm Jacobian's smallest singular value is below this."""
    seed: int = 0
    """Seed of the random restarts (solve is deterministic for a given seed)."""


@dataclasses.dataclass(frozen=True)
class IKSolution:
    q_arm: np.ndarray  # [7] arm joint values, rad, shoulder to wrist
    torso_m: float  # torso lift (unchanged unless use_torso)
    q: np.ndarray  # [nq] the full Pinocchio configuration of the solution
    pos_err_m: float
    rot_err_rad: float  # orientation error, or approach-axis angle in approach mode
    sigma_min: float  # smallest singular value of the 6x7 arm Jacobian at the solution
    iters: int  # iterations over all starts
    starts: int  # starts used (1 = converged from the seed)


def arm_q_index(side: str, kin: kinematics.Kinematics | None = None) -> np.ndarray:
    """[7] indices of one arm's joints in the Pinocchio configuration."""
    kin = kin or kinematics.load()
    return np.array([kin.q_index[j] for j in C.ARM_JOINTS[side]])


def home_q(kin: kinematics.Kinematics | None = None) -> np.ndarray:
    """[nq] Pinocchio configuration of the full task's `home` pose."""
    kin = kin or kinematics.load()
    return kin.q_from_named(scenes.HOME_POSE)


def _active(side: str, kin: kinematics.Kinematics, use_torso: bool) -> np.ndarray:
    idx = arm_q_index(side, kin)
    return np.concatenate([[kin.q_index[C.TORSO_JOINT]], idx]) if use_torso else idx


def _frame_state(kin, data, frame_id, q):
    pin.computeJointJacobians(kin.model, data, q)
    pin.updateFramePlacements(kin.model, data)
    J = pin.getFrameJacobian(kin.model, data, frame_id, pin.LOCAL_WORLD_ALIGNED)
    return data.oMf[frame_id], J


def min_singular_value(side: str, q: np.ndarray, kin: kinematics.Kinematics | None = None) -> float:
    """Smallest singular value of the 6x7 grasp-frame Jacobian of one arm at `q` [nq]."""
    kin = kin or kinematics.load()
    data = kin.model.createData()
    fid = kin.model.getFrameId(C.GRASP_FRAME[side])
    J = pin.computeFrameJacobian(kin.model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
    return float(np.linalg.svd(J[:, arm_q_index(side, kin)], compute_uv=False)[-1])


def _error(X: pin.SE3, position, rotation, approach):
    """Task error (world frame) and its row selector for the Jacobian."""
    e_p = position - X.translation
    if rotation is not None:
        e_w = pin.log3(rotation @ X.rotation.T)
        return np.concatenate([e_p, e_w]), float(np.linalg.norm(e_w)), None
    a = X.rotation[:, APPROACH_AXIS]
    cross = np.cross(a, approach)
    angle = float(np.arctan2(np.linalg.norm(cross), np.dot(a, approach)))
    # Rotate about a x a* by the full angle (the cross product alone stalls near 180 deg).
    n = np.linalg.norm(cross)
    axis = cross / n if n > 1e-12 else _any_perpendicular(a)
    e_w = axis * angle if angle > 1e-12 else np.zeros(3)
    P = np.eye(3) - np.outer(a, a)  # the roll about a is free
    return np.concatenate([e_p, e_w]), angle, P


def _any_perpendicular(v):
    w = np.array([1.0, 0.0, 0.0]) if abs(v[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(v, w)
    return u / np.linalg.norm(u)


def _target_str(position, rotation, approach) -> str:
    s = f"position {np.round(position, 4).tolist()} m"
    if rotation is not None:
        rpy = pin.rpy.matrixToRpy(rotation)
        s += f", rpy {np.round(rpy, 4).tolist()} rad"
    else:
        s += f", approach axis {np.round(approach, 4).tolist()}"
    return s


def solve(
    side: str,
    position: np.ndarray,
    rotation: np.ndarray | None = None,
    *,
    approach: np.ndarray | None = None,
    q_seed: np.ndarray | None = None,
    use_torso: bool = False,
    accept: Callable[[np.ndarray], bool] | None = None,
    config: IKConfig = IKConfig(),
) -> IKSolution:
    """Joint values that put `side`'s grasp frame at the target.

    position: [3] world position of the grasp frame, m. Give exactly one of rotation [3, 3]
    (the grasp frame's world orientation) or approach [3] (the direction its x axis must
    point; the roll about it is free). q_seed: [nq] Pinocchio configuration (default: the
    `home` pose); the other arm, head and (unless use_torso) the torso keep its values.
    accept: optional filter on a converged, non-singular candidate's arm joints [7] (e.g. a
    collision check); rejected candidates count as failed starts.

    Raises `IKSingularError` when every converged start was near-singular, `IKError` when
    none converged or none was accepted; both name the target and the best residual.
    """
    if side not in C.SIDES:
        raise ValueError(f"side must be one of {C.SIDES}, got {side!r}")
    if (rotation is None) == (approach is None):
        raise ValueError("give exactly one of rotation [3, 3] or approach [3]")
    position = np.asarray(position, float).reshape(3)
    if rotation is not None:
        rotation = np.asarray(rotation, float).reshape(3, 3)
        if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6):
            raise ValueError("rotation must be orthonormal (a rotation matrix)")
    else:
        approach = np.asarray(approach, float).reshape(3)
        if np.linalg.norm(approach) < 1e-9:
            raise ValueError("approach must be a non-zero direction")
        approach = approach / np.linalg.norm(approach)

    kin = kinematics.load()
    model = kin.model
    data = model.createData()
    fid = model.getFrameId(C.GRASP_FRAME[side])
    active = _active(side, kin, use_torso)
    arm_idx = arm_q_index(side, kin)
    lo = model.lowerPositionLimit[active]
    hi = model.upperPositionLimit[active]
    q0 = home_q(kin) if q_seed is None else np.asarray(q_seed, float).copy()
    if q0.shape != (model.nq,):
        raise ValueError(f"q_seed must be a Pinocchio configuration [{model.nq}], got shape {q0.shape}")
    rng = np.random.default_rng(config.seed)

    best = (np.inf, np.inf)  # best (pos, rot) residual of any start, for the error message
    singular_seen = 0
    rejected = 0
    iters_total = 0
    for start in range(1 + config.restarts):
        q = q0.copy()
        q[active] = np.clip(q0[active], lo, hi) if start == 0 else rng.uniform(lo, hi)
        for _ in range(config.max_iters):
            iters_total += 1
            X, J = _frame_state(kin, data, fid, q)
            e, rot_err, P = _error(X, position, rotation, approach)
            pos_err = float(np.linalg.norm(e[:3]))
            if pos_err < config.pos_tol_m and rot_err < config.rot_tol_rad:
                break
            Ja = J[:, active]
            if P is not None:
                Ja = np.vstack([Ja[:3], P @ Ja[3:]])
            lam = config.lambda_0 * float(e @ e) + config.lambda_min
            dq = Ja.T @ np.linalg.solve(Ja @ Ja.T + lam * np.eye(6), e)
            dq *= min(1.0, config.max_step_rad / max(np.abs(dq).max(), 1e-12))
            q[active] = np.clip(q[active] + dq, lo, hi)
        else:
            X, _ = _frame_state(kin, data, fid, q)
            e, rot_err, _ = _error(X, position, rotation, approach)
            pos_err = float(np.linalg.norm(e[:3]))
        if (pos_err, rot_err) < best:
            best = (pos_err, rot_err)
        if not (pos_err < config.pos_tol_m and rot_err < config.rot_tol_rad):
            continue
        sigma = min_singular_value(side, q, kin)
        if sigma < config.min_singular_value:
            singular_seen += 1
            continue
        if accept is not None and not accept(q[arm_idx].copy()):
            rejected += 1
            continue
        return IKSolution(
            q_arm=q[arm_idx].copy(), torso_m=float(q[kin.q_index[C.TORSO_JOINT]]), q=q,
            pos_err_m=pos_err, rot_err_rad=rot_err, sigma_min=sigma, iters=iters_total, starts=start + 1,
        )

    target = _target_str(position, rotation, approach)
    starts = 1 + config.restarts
    residual = f"best residual {best[0] * 1e3:.2f} mm, {best[1]:.2e} rad"
    if singular_seen and not rejected:
        raise IKSingularError(
            f"IK for {C.GRASP_FRAME[side]} to {target}: {singular_seen} of {starts} starts converged, "
            f"all near a singularity (smallest Jacobian singular value < {config.min_singular_value}); "
            f"{residual}. Move the target away from the workspace boundary or the arm's singular "
            "poses, or lower IKConfig.min_singular_value if you accept slow Cartesian corrections there."
        )
    if rejected:
        raise IKError(
            f"IK for {C.GRASP_FRAME[side]} to {target}: {rejected} converged solutions were rejected by "
            f"`accept` ({singular_seen} more near-singular) over {starts} starts; {residual}. "
            "Try more IKConfig.restarts or a target with more room around it."
        )
    raise IKError(
        f"IK for {C.GRASP_FRAME[side]} to {target} did not converge in {starts} starts x "
        f"{config.max_iters} iterations within the joint limits; {residual} "
        f"(tolerance {config.pos_tol_m * 1e3:.2f} mm, {config.rot_tol_rad:.0e} rad). "
        "The target is probably out of reach: check its frame (world, metres) and height."
    )
