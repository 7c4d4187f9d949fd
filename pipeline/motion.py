"""Arm motions on the CPU robot: plan (SBL), a straight joint segment or a straight grasp-frame
line (IK waypoints), time-parameterize, execute by position control."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.assets import ids as I
from bottlefarm.pipeline import collision, ik, kinematics, planning, trajectory

SETTLE_S = 0.15  # hold after each motion so the servos catch up


@dataclasses.dataclass
class Executed:
    """One executed motion: the joint path sent and the grasp-frame path reached."""

    side: str
    planner: str
    q_path: np.ndarray  # [N, 7] planned waypoints
    t_s: np.ndarray  # [M] sim times of the executed samples
    grasp_xyz: np.ndarray  # [M, 3] grasp frame position reached
    duration_s: float


def _execute(model, data, side: str, traj: trajectory.Trajectory, on_step=None) -> tuple[np.ndarray, np.ndarray]:
    arm = I.scene_ids(model).arm(side)
    sub = max(1, int(round((traj.t_s[1] - traj.t_s[0]) / model.opt.timestep))) if len(traj.t_s) > 1 else 1
    times, xyz = [], []
    for q in traj.q:
        data.ctrl[arm.ctrl] = q
        for _ in range(sub):
            mujoco.mj_step(model, data)
        times.append(data.time)
        xyz.append(data.xpos[arm.grasp_body].copy())
        if on_step is not None:
            on_step()
    for _ in range(int(round(SETTLE_S / model.opt.timestep))):
        mujoco.mj_step(model, data)
    return np.asarray(times), np.asarray(xyz)


def move(model, data, side: str, q_goal: np.ndarray, *, plan: bool = True, timeout_s: float = 20.0,
         timing: trajectory.TimingConfig | None = None, on_step=None, **plan_options) -> Executed:
    """Move `side`'s arm to `q_goal` [7]: an SBL path (or the straight joint segment with
    `plan=False`), timed within the joint velocity/acceleration limits, executed."""
    arm = I.scene_ids(model).arm(side)
    q_start = data.qpos[arm.qpos].copy()
    if plan:
        res = planning.plan_request(planning.PlanRequest(
            side=side, q_start=q_start, q_goal=np.asarray(q_goal, float), scene_qpos=data.qpos.copy(),
            timeout_s=timeout_s, **plan_options))
        path, planner = res.path, res.planner
    else:
        path, planner = np.stack([q_start, np.asarray(q_goal, float)]), "straight"
    return _run(model, data, side, path, planner, timing, on_step)


def linear_path(side: str, q: np.ndarray, q_goal: np.ndarray, rotation: np.ndarray, *, step_m: float,
                max_joint_step_rad: float, checker: collision.ArmCollisionChecker | None = None) -> np.ndarray:
    """[N, 7] joint waypoints that move `side`'s grasp frame along the straight line from its
    pose at `q` [nq] (Pinocchio configuration) to its pose at the arm joints `q_goal` [7], at the
    world orientation `rotation` [3, 3].

    A straight joint segment bows the grasp frame off the line by about a tenth of its length
    (11 mm sideways and 15 mm down over the 12 cm pick approach), enough to knock what the
    gripper reaches for. Here waypoint k, every `step_m`, is an IK solution started from the
    joint-space blend of the ends (no random restarts), so the arm's self-motion (7 joints, a
    6-D task) goes smoothly from the start's to `q_goal`'s; the last waypoint is `q_goal`.
    Raises `ik.IKError` when a waypoint has no solution, is invalid for `checker` (joint limits,
    contacts) or its joints jump by more than `max_joint_step_rad` (the IK changed branch: the
    arm would sweep between waypoints).
    """
    if step_m <= 0 or max_joint_step_rad <= 0:
        raise ValueError(f"linear_path: step_m={step_m} and max_joint_step_rad={max_joint_step_rad} must be > 0")
    kin = kinematics.load()
    idx = ik.arm_q_index(side, kin)
    q = np.asarray(q, float).copy()
    q_end = q.copy()
    q_end[idx] = q_goal
    start = kin.frame_pose(q, C.GRASP_FRAME[side]).translation.copy()
    goal = kin.frame_pose(q_end, C.GRASP_FRAME[side]).translation.copy()
    n = max(1, int(np.ceil(np.linalg.norm(goal - start) / step_m)))
    path = [q[idx].copy()]
    config = ik.IKConfig(restarts=0)
    for k in range(1, n + 1):
        xyz = start + k / n * (goal - start)
        where = (f"straight {side} grasp-frame line to {np.round(goal, 4).tolist()} m, waypoint {k}/{n} at "
                 f"{np.round(xyz, 4).tolist()} m")
        q_arm = np.asarray(q_goal, float) if k == n else _waypoint(side, xyz, rotation, q, q_end, k / n, config)
        jump = float(np.abs(q_arm - path[-1]).max())
        if jump > max_joint_step_rad:
            raise ik.IKError(f"{where} needs a {jump:.2f} rad joint jump (allowed {max_joint_step_rad} rad): the "
                             "IK changed branch; give a goal configuration nearer the start's")
        if checker is not None and not checker.is_valid(q_arm):
            hits = collision.describe(checker.contacts(q_arm)) or "outside the joint limits"
            raise ik.IKError(f"{where} collides ({hits}; clearance {checker.clearance_m * 1e3:.0f} mm)")
        path.append(q_arm)
    return np.stack(path)


def _waypoint(side, xyz, rotation, q_start, q_end, s, config) -> np.ndarray:
    return ik.solve(side, xyz, rotation, q_seed=q_start + s * (q_end - q_start), config=config).q_arm


def move_linear(model, data, side: str, q_goal: np.ndarray, rotation: np.ndarray, *, step_m: float,
                max_joint_step_rad: float, checker: collision.ArmCollisionChecker | None = None,
                timing: trajectory.TimingConfig | None = None, on_step=None) -> Executed:
    """Move `side`'s arm to `q_goal` [7] with its grasp frame on the straight line between the
    ends, at `rotation` [3, 3] (`linear_path` from the current joints), timed and executed."""
    path = linear_path(side, kinematics.load().q_from_mujoco(data), q_goal, rotation, step_m=step_m,
                       max_joint_step_rad=max_joint_step_rad, checker=checker)
    return _run(model, data, side, path, "linear", timing, on_step)


def _run(model, data, side, path, planner, timing, on_step) -> Executed:
    timing = timing or trajectory.TimingConfig(dt_s=5 * model.opt.timestep)
    traj = trajectory.arm_trajectory(side, path, timing)
    t0 = data.time
    times, xyz = _execute(model, data, side, traj, on_step)
    return Executed(side=side, planner=planner, q_path=path, t_s=times, grasp_xyz=xyz, duration_s=data.time - t0)


def hold(model, data, seconds: float, on_step=None) -> None:
    for _ in range(int(round(seconds / model.opt.timestep))):
        mujoco.mj_step(model, data)
        if on_step is not None:
            on_step()
