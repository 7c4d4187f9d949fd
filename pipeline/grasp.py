"""The unscrew stage's starting state on `full_task`: the Fig. 9 pose, both grasps by contact.

The policy was trained in the Fig. 9 pose (`assets.constants.PRE_UNSCREW_POSE`): the left
grasp frame at the bottle body's centre, the right one at the cap, 0.10 m above. The pick and
cap-grasp stages end there; `set_up_unscrew` builds the same state directly (for tests and as
the pipeline's hand-over):

1. arms in the pose, the bottle (free joint) upright with its body centre at the left grasp
   point, cap on the thread, right fingers open;
2. left fingers closed beyond contact (position control: the pads press the bottle), settle;
   optionally check that the bottle follows the left gripper (down 2 cm and back);
3. K_b of Eq. 2 as the paper measures it: hold the pose with the right gripper exposed only to
   gravity (fingers open, nothing held) and average the right wrist's world-z force;
4. right fingers closed beyond contact on the cap, settle; check that the pads' friction torque
   2 * mu * N * r_cap exceeds the thread's friction torque, and that the cap sits still in the
   fingers.

Friction only, no welds. The grasp numbers (finger servo, pad contacts, friction cones) are the
`full_task` scene's, from `assets.robot` (mesh mode).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.assets import ids as I
from bottlefarm.assets import robot
from bottlefarm.mjx_env.cpu import hold_force_z
from bottlefarm.pipeline import ik, kinematics


class GraspError(RuntimeError):
    """A grasp did not hold (message: what was measured, what was needed)."""


@dataclasses.dataclass(frozen=True)
class GraspConfig:
    """How the hand-over state is made and checked."""

    left_beyond_contact_m: float = 0.011
    """Left finger target past the bottle's surface (the pads then press about 20 N each)."""
    right_beyond_contact_m: float = 0.015
    """Right finger target past the cap's surface (the pads then press about 26 N each:
    2 * 1.5 * 26 N * 15.5 mm = 1.2 N*m, 4x the thread's nominal 0.3 and 1.5x the 0.8 N*m top of
    the "real" stand-in's held-out friction, `evaluation.realism`; the target stays inside the
    fingers' 40 mm travel). The cap's friction is dry friction, so past this torque the pads slip."""
    close_time_s: float = 0.1
    """Finger targets ramp from contact to their closure over this time."""
    settle_time_s: float = 0.3
    """Hold after each closure before measuring."""
    k_b_settle_s: float = 0.3
    """K_b: hold this long before averaging (the paper: the gripper exposed only to gravity)."""
    k_b_average_s: float = 0.4
    """K_b: average the right wrist F_z over this long."""
    head_tilt_rad: float = 0.0
    """Head tilt during the unscrew (PRE_UNSCREW_POSE looks down at -0.6; there the right
    elbow comes within 1 mm of the head at the end of the turn and hits it in the lift)."""
    check_bottle_follows: bool = True
    """Move the left gripper down `follow_dz_m` and back, and check the bottle followed."""
    follow_dz_m: float = 0.02
    """Vertical test move of the left gripper (down, away from the right gripper)."""
    follow_time_s: float = 0.5
    """Duration of each leg of the test move."""
    follow_tol_m: float = 1e-3
    """Largest change of the bottle's position in the left grasp frame over the test move."""
    torque_margin: float = 1.5
    """Required ratio of the right pads' friction torque to the thread's friction torque."""
    cap_hold_tol_m: float = 5e-4
    """Largest drift of the cap in the right grasp frame over the last settle."""

    def __post_init__(self):
        for key in ("left_beyond_contact_m", "right_beyond_contact_m", "close_time_s", "settle_time_s",
                    "k_b_settle_s", "k_b_average_s", "follow_time_s", "follow_tol_m", "cap_hold_tol_m"):
            if getattr(self, key) < 0:
                raise ValueError(f"grasp config {key}={getattr(self, key)!r} must be >= 0")
        if self.torque_margin < 1.0:
            raise ValueError(f"grasp config torque_margin={self.torque_margin!r} must be >= 1")


@dataclasses.dataclass(frozen=True)
class HandOver:
    """The state `set_up_unscrew` reached and what it measured."""

    k_b_n: float  # Eq. 2 bias: mean right-wrist world F_z with the gripper under gravity only
    pad_force_n: dict[str, np.ndarray]  # side -> [2] contact normal force of each finger, N
    cap_torque_capacity_nm: float  # 2 * mu * N * r_cap with N the mean right pad force
    thread_friction_nm: float  # the cap hinge's friction torque it must beat
    bottle_in_left_m: np.ndarray  # [3] bottle centre in the left grasp frame
    cap_in_right_m: np.ndarray  # [3] cap centre in the right grasp frame
    bottle_follow_err_m: float | None  # bottle drift in the left grasp frame over the test move
    sim_time_s: float  # simulated time spent (data.time at the end)


# --- state access ---------------------------------------------------------------------------

def pin_q(model: mujoco.MjModel, data: mujoco.MjData, kin: kinematics.Kinematics | None = None) -> np.ndarray:
    """[nq] Pinocchio configuration of the robot joints read from MuJoCo `data.qpos`."""
    return (kin or kinematics.load()).q_from_mujoco(data)


def frame_in(data: mujoco.MjData, frame_body: int, body: int) -> tuple[np.ndarray, np.ndarray]:
    """Pose of `body` in the frame of `frame_body` (MuJoCo ground truth): p [3], R [3, 3]."""
    Rf = data.xmat[frame_body].reshape(3, 3)
    return Rf.T @ (data.xpos[body] - data.xpos[frame_body]), Rf.T @ data.xmat[body].reshape(3, 3)


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (rad) of the rotation taking R_a to R_b."""
    c = 0.5 * (np.trace(R_a.T @ R_b) - 1.0)
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def pad_forces(model: mujoco.MjModel, data: mujoco.MjData, side: str, body: int) -> np.ndarray:
    """[2] summed contact normal force (N) between each finger of `side` and `body`."""
    fingers = [model.body(name).id for name in C.FINGER_LINKS[side]]
    out = np.zeros(2)
    f6 = np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        b1, b2 = model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]
        for k, finger in enumerate(fingers):
            if {b1, b2} == {finger, body}:
                mujoco.mj_contactForce(model, data, i, f6)
                out[k] += f6[0]
    return out


def _pad_friction(model: mujoco.MjModel, side: str) -> float:
    finger = model.body(C.FINGER_LINKS[side][0]).id
    return float(max(model.geom_friction[g, 0] for g in range(model.ngeom) if model.geom_bodyid[g] == finger))


# --- steps ----------------------------------------------------------------------------------

def _hold(model, data, seconds: float, on_step=None) -> None:
    for _ in range(int(round(seconds / model.opt.timestep))):
        mujoco.mj_step(model, data)
        if on_step is not None:
            on_step()


def _close(model, data, arm: I.ArmIds, contact_q: float, beyond_m: float, cfg: GraspConfig) -> None:
    n = max(1, int(round(cfg.close_time_s / model.opt.timestep)))
    for k in range(n):
        data.ctrl[arm.finger_ctrl] = contact_q + beyond_m * (k + 1) / n
        mujoco.mj_step(model, data)
    _hold(model, data, cfg.settle_time_s)


def place_pre_unscrew(model: mujoco.MjModel, data: mujoco.MjData, head_tilt_rad: float | None = None) -> None:
    """Fig. 9 pose, bottle upright at the left grasp point, cap on its thread, fingers open.

    The left fingers start touching the bottle (so it does not drop while they close); every
    position target holds the current joint value. `head_tilt_rad` replaces the pose's tilt.
    """
    ids = I.scene_ids(model)
    mujoco.mj_resetData(model, data)
    data.qpos[:] = model.key("home").qpos
    robot.set_qpos_by_name(model, data.qpos, C.PRE_UNSCREW_POSE)
    if head_tilt_rad is not None:
        robot.set_qpos_by_name(model, data.qpos, {C.HEAD_JOINTS[1]: head_tilt_rad})
    for side in C.SIDES:
        data.qpos[ids.arm(side).finger_qpos] = 0.0
    data.qpos[ids.left.finger_qpos] = C.FINGER_CLOSED_ON["left"]
    mujoco.mj_kinematics(model, data)
    free = model.joint(C.BOTTLE_FREE_JOINT).qposadr[0]
    data.qpos[free : free + 3] = data.xpos[ids.left.grasp_body]
    data.qpos[free + 3 : free + 7] = [1.0, 0.0, 0.0, 0.0]  # upright, world-aligned
    data.qpos[ids.cap_slide_qpos] = 0.0
    data.qpos[ids.cap_hinge_qpos] = 0.0
    data.eq_active[ids.thread_eq] = 1
    data.qvel[:] = 0.0
    data.ctrl[:] = data.qpos[ids.actuated_qpos]
    mujoco.mj_forward(model, data)


def calibrate_k_b(model: mujoco.MjModel, data: mujoco.MjData, cfg: GraspConfig = GraspConfig()) -> float:
    """Eq. 2's K_b: hold the pose and average the right wrist's world-z force (fingers open),
    `mjx_env.cpu.hold_force_z` over `cfg.k_b_settle_s` then `cfg.k_b_average_s`.

    Call with nothing in the right gripper: the paper's reading of the end effector 'exposed
    just to gravity'.
    """
    return hold_force_z(model, data, cfg.k_b_settle_s, cfg.k_b_average_s)


def check_bottle_follows(model: mujoco.MjModel, data: mujoco.MjData, cfg: GraspConfig = GraspConfig()) -> float:
    """Move the left gripper down `cfg.follow_dz_m` and back (IK, joint ramps); returns the
    largest drift (m) of the bottle in the left grasp frame on the way. Raises `GraspError`
    when it exceeds `cfg.follow_tol_m`."""
    ids = I.scene_ids(model)
    arm = ids.left
    bottle = model.body(C.BOTTLE).id
    kin = kinematics.load()
    q_pin = pin_q(model, data, kin)
    X = kin.frame_pose(q_pin, C.GRASP_FRAME["left"])
    low = ik.solve("left", X.translation - [0.0, 0.0, cfg.follow_dz_m], X.rotation, q_seed=q_pin,
                   config=ik.IKConfig(restarts=0))
    q0 = data.ctrl[arm.ctrl].copy()
    p0, _ = frame_in(data, arm.grasp_body, bottle)
    worst = 0.0
    n = max(1, int(round(cfg.follow_time_s / model.opt.timestep)))
    for q_from, q_to in ((q0, low.q_arm), (low.q_arm, q0)):
        for k in range(n):
            s = (k + 1) / n
            s = s * s * (3 - 2 * s)  # smoothstep: no velocity jumps at the ends
            data.ctrl[arm.ctrl] = q_from + s * (q_to - q_from)
            mujoco.mj_step(model, data)
            worst = max(worst, float(np.linalg.norm(frame_in(data, arm.grasp_body, bottle)[0] - p0)))
    _hold(model, data, cfg.settle_time_s)
    if worst > cfg.follow_tol_m:
        raise GraspError(
            f"the bottle slipped {worst * 1e3:.2f} mm in the left gripper while it moved "
            f"{cfg.follow_dz_m * 1e3:.0f} mm (allowed {cfg.follow_tol_m * 1e3:.2f} mm): close the left "
            "fingers further (GraspConfig.left_beyond_contact_m) or raise the finger gain (assets/robot.py)"
        )
    return worst


def set_up_unscrew(model: mujoco.MjModel, data: mujoco.MjData, cfg: GraspConfig = GraspConfig()) -> HandOver:
    """Put `full_task` in the unscrew stage's starting state (see the module doc); returns what
    it measured. Raises `GraspError` when a grasp does not hold."""
    ids = I.scene_ids(model)
    if ids.thread_eq is None or model.nkey == 0:
        raise ValueError("set_up_unscrew needs the full_task scene (bottle, cap thread, key 'home')")
    bottle, cap = model.body(C.BOTTLE).id, model.body(C.CAP).id
    place_pre_unscrew(model, data, cfg.head_tilt_rad)

    _close(model, data, ids.left, C.FINGER_CLOSED_ON["left"], cfg.left_beyond_contact_m, cfg)
    follow = check_bottle_follows(model, data, cfg) if cfg.check_bottle_follows else None

    k_b = calibrate_k_b(model, data, cfg)

    data.ctrl[ids.right.finger_ctrl] = C.FINGER_CLOSED_ON["right"]  # open -> contact, then beyond
    _hold(model, data, cfg.close_time_s)
    _close(model, data, ids.right, C.FINGER_CLOSED_ON["right"], cfg.right_beyond_contact_m, cfg)
    p_before, _ = frame_in(data, ids.right.grasp_body, cap)
    _hold(model, data, cfg.settle_time_s)
    p_cap, _ = frame_in(data, ids.right.grasp_body, cap)

    forces = {"left": pad_forces(model, data, "left", bottle), "right": pad_forces(model, data, "right", cap)}
    mu = _pad_friction(model, "right")
    capacity = 2.0 * mu * float(np.mean(forces["right"])) * C.CAP_RADIUS_M
    friction = float(model.dof_frictionloss[ids.cap_hinge_dof])
    if capacity < cfg.torque_margin * friction:
        raise GraspError(
            f"the right pads press {forces['right'].round(2).tolist()} N on the cap: friction torque "
            f"2*mu*N*r = {capacity:.3f} N*m < {cfg.torque_margin} x the thread's {friction:.3f} N*m; close "
            "the right fingers further (GraspConfig.right_beyond_contact_m) or raise the finger gain"
        )
    drift = float(np.linalg.norm(p_cap - p_before))
    if drift > cfg.cap_hold_tol_m or min(forces["right"]) <= 0 or min(forces["left"]) <= 0:
        raise GraspError(
            f"the cap is not held: it drifted {drift * 1e3:.2f} mm in the right grasp frame over "
            f"{cfg.settle_time_s} s (allowed {cfg.cap_hold_tol_m * 1e3:.2f} mm), pad forces "
            f"left {forces['left'].round(2).tolist()} N, right {forces['right'].round(2).tolist()} N"
        )
    p_bottle, _ = frame_in(data, ids.left.grasp_body, bottle)
    return HandOver(
        k_b_n=k_b, pad_force_n=forces, cap_torque_capacity_nm=capacity, thread_friction_nm=friction,
        bottle_in_left_m=p_bottle, cap_in_right_m=p_cap, bottle_follow_err_m=follow, sim_time_s=float(data.time),
    )
