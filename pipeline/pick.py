"""Stages 2 and 3 of Fig. 2 (section 2.3.2): pick the bottle with the left arm, grasp the cap
with the right.

Pick (Fig. 6): pre-pick pose in front of the bottle (the left gripper approaching along +x,
fingers horizontal: the Fig. 9 orientation turned 90 degrees about the vertical, so the bottle
stays upright when carried there), straight approach, close, lift, verify the bottle moved
with the gripper, then an SBL path (bottle attached) to the Fig. 9 pre-unscrew pose. Grasp: the
cap's position is predicted from the bottle's known translation since detection (as the paper
does), the right arm plans to a pre-grasp beside it, moves in, and (after K_b calibration, in
`pipeline.run`) closes on it.

The approach, the lift and the move in to the cap keep the grasp frame on a straight line
(`motion.move_linear`), so the open fingers never brush the bottle or the cap: the bottle is
then closed on where perception saw it, centred in the fingers, and the translation-only cap
prediction stays within 5 mm of the cap.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.assets import ids as I
from bottlefarm.mjx_env import task
from bottlefarm.pipeline import collision, grasp, ik, kinematics, motion


class PickError(RuntimeError):
    """The pick or the cap grasp failed (what, where, and what was measured)."""


@dataclasses.dataclass(frozen=True)
class PickConfig:
    approach_offset_m: float = 0.12
    """Pre-pick distance of the left grasp point from the bottle axis (toward the robot, -x)."""
    lift_m: float = 0.10
    """Lift after closing, before carrying to the pre-unscrew pose."""
    pre_grasp_side_m: float = 0.06
    """Right pre-grasp distance beside the cap, across the finger-closing direction, so the
    open fingers slide around it (from above, the Fig. 9 pose is at the edge of the right
    arm's reach and the elbow meets the head)."""
    pre_grasp_rise_m: float = 0.01
    """Right pre-grasp height above the cap centre."""
    linear_step_m: float = 0.02
    """Waypoint spacing of the straight grasp-frame moves (pick approach and lift, cap
    approach). A single joint-space segment from the pre-pick pose bows off the straight line
    by more than the 8 mm between an open finger and the bottle: the finger would push the
    bottle off-centre before the grasp, and the cap predicted from the gripper's translation
    would be off by as much."""
    linear_max_joint_step_rad: float = 0.3
    """Largest joint change between two waypoints of a straight move (more: an IK branch change)."""
    follow_tol_m: float = 0.01
    """The lifted bottle must rise with the gripper to within this."""
    plan_timeout_s: float = 20.0
    """SBL time budget per motion."""


@dataclasses.dataclass
class PickResult:
    motions: list[motion.Executed]
    bottle_translation_m: np.ndarray  # [3] left grasp frame (FK) now minus where it closed on the bottle


def fig9_rotations() -> dict[str, np.ndarray]:
    """Grasp-frame orientations of the Fig. 9 pre-unscrew pose (both arms)."""
    kin = kinematics.load()
    q = kin.q_from_named(C.PRE_UNSCREW_POSE)
    return {s: kin.frame_pose(q, C.GRASP_FRAME[s]).rotation.copy() for s in C.SIDES}


def pick_rotation() -> np.ndarray:
    """[3, 3] left grasp-frame orientation of the pick: the Fig. 9 one turned 90 degrees about
    the vertical, so the gripper approaches along +x with its fingers horizontal."""
    return task.rot_z(np.pi / 2) @ fig9_rotations()["left"]


def _checker(side, model, data, allowed=(), clearance_m=0.01, attached=None) -> collision.ArmCollisionChecker:
    """The planner's collision checker for `side` in the current scene."""
    return collision.ArmCollisionChecker(model, side, data.qpos.copy(), clearance_m=clearance_m,
                                         allowed_bodies=allowed, attached_body=attached)


def _ik(side, xyz, R, model, data, seed_pose: dict | None = None, allowed=(), clearance_m=0.01,
        attached=None) -> np.ndarray:
    """IK for a collision-free arm configuration (the planner's checker, same clearance)."""
    checker = _checker(side, model, data, allowed, clearance_m, attached)
    q_seed = grasp.pin_q(model, data)
    if seed_pose is not None:
        kin = kinematics.load()
        for j in C.ARM_JOINTS[side]:
            q_seed[kin.q_index[j]] = seed_pose[j]
    try:
        return ik.solve(side, xyz, R, q_seed=q_seed, accept=checker.is_valid).q_arm
    except ik.IKError as exc:
        raise PickError(f"no IK solution for the {side} gripper at {np.round(xyz, 3).tolist()}: {exc}") from exc


def _linear(side, q_goal, R, model, data, cfg: PickConfig, on_step, allowed=(), attached=None) -> motion.Executed:
    """To `q_goal` with the grasp frame on a straight line (`motion.move_linear`), every waypoint
    penetration-free (near the bottle, the table and the torso: no clearance, as the grasp
    poses themselves)."""
    checker = _checker(side, model, data, allowed, clearance_m=0.0, attached=attached)
    try:
        return motion.move_linear(model, data, side, q_goal, R, step_m=cfg.linear_step_m,
                                  max_joint_step_rad=cfg.linear_max_joint_step_rad, checker=checker, on_step=on_step)
    except ik.IKError as exc:
        raise PickError(f"no straight {side} gripper path: {exc}") from exc


def pick_bottle(model, data, bottle_xyz: np.ndarray, cfg: PickConfig = PickConfig(), on_step=None) -> PickResult:
    """Left arm: pre-pick, approach, close, lift, carry to the Fig. 9 pose."""
    ids = I.scene_ids(model)
    bottle = model.body(C.BOTTLE).id
    R = pick_rotation()
    bottle_xyz = np.asarray(bottle_xyz, float)
    motions = []
    data.ctrl[ids.left.finger_ctrl] = 0.0
    # Seeded at the Fig. 9 pose: the wrist then starts on the branch it carries the bottle to
    # (seeded at `home`, a bottle at y = 0.15 m gets a flipped wrist, and the carry's 200-degree
    # wrist turn rolls the bottle in the fingers, moving the cap off its prediction).
    pre = _ik("left", bottle_xyz - [cfg.approach_offset_m, 0, 0], R, model, data, seed_pose=C.PRE_UNSCREW_POSE)
    motions.append(motion.move(model, data, "left", pre, timeout_s=cfg.plan_timeout_s, on_step=on_step))
    at = _ik("left", bottle_xyz, R, model, data, allowed=(C.BOTTLE,), clearance_m=0.0)
    motions.append(_linear("left", at, R, model, data, cfg, on_step, allowed=(C.BOTTLE,)))
    # What the robot knows of the bottle's motion from here on: its own grasp frame (FK).
    kin = kinematics.load()
    grasp_at = kin.frame_pose(grasp.pin_q(model, data, kin), C.GRASP_FRAME["left"]).copy()
    grasp._close(model, data, ids.left, C.FINGER_CLOSED_ON["left"], grasp.GraspConfig().left_beyond_contact_m,
                 grasp.GraspConfig())
    z0 = data.xpos[bottle][2]
    # 1 cm clear of everything with the bottle in hand: the carry's planner starts here.
    up = _ik("left", grasp_at.translation + [0, 0, cfg.lift_m], R, model, data, attached=C.BOTTLE)
    motions.append(_linear("left", up, R, model, data, cfg, on_step, attached=C.BOTTLE))
    rose = data.xpos[bottle][2] - z0
    if abs(rose - cfg.lift_m) > cfg.follow_tol_m:
        raise PickError(f"grasp not verified: the gripper rose {cfg.lift_m * 100:.0f} cm but the bottle "
                        f"{rose * 100:.1f} cm (slipped or missed)")
    q_fig9 = np.array([C.PRE_UNSCREW_POSE[j] for j in C.ARM_JOINTS["left"]])
    motions.append(motion.move(model, data, "left", q_fig9, timeout_s=cfg.plan_timeout_s, attached_body=C.BOTTLE,
                               on_step=on_step))
    # The paper predicts the cap from the bottle's known translation: here the translation of
    # the gripper holding it (FK). The gripper's full rigid motion (its 90-degree turn included)
    # would predict worse: small tilts of the gripper swing the cap, 0.1 m above the grasp
    # point, by millimetres.
    grasp_now = kin.frame_pose(grasp.pin_q(model, data, kin), C.GRASP_FRAME["left"])
    return PickResult(motions=motions, bottle_translation_m=grasp_now.translation - grasp_at.translation)


def reach_cap(model, data, cap_detected_xyz: np.ndarray, translation_m: np.ndarray,
              cfg: PickConfig = PickConfig(), on_step=None) -> tuple[list[motion.Executed], np.ndarray]:
    """Right arm to the cap predicted from the bottle's translation since detection (fingers
    open, not closed)."""
    ids = I.scene_ids(model)
    R = fig9_rotations()["right"]
    cap = np.asarray(cap_detected_xyz, float) + np.asarray(translation_m, float)
    data.ctrl[ids.right.finger_ctrl] = 0.0
    # The Fig. 9 right pose is near the arm's reach: seed both solves from it.
    at = _ik("right", cap, R, model, data, seed_pose=C.PRE_UNSCREW_POSE, allowed=(C.CAP,), clearance_m=0.0)
    # Near the head and the left arm: penetration-free rather than 1 cm clear.
    pre, last = None, None
    for sign in (-1.0, 1.0):  # tool z is horizontal and across the fingers' travel
        offset = sign * cfg.pre_grasp_side_m * R[:, 2] + [0, 0, cfg.pre_grasp_rise_m]
        try:
            pre = _ik("right", cap + offset, R, model, data, seed_pose=C.PRE_UNSCREW_POSE, clearance_m=0.0)
            break
        except PickError as exc:
            last = exc
    if pre is None:
        raise last
    bottle = model.body(C.BOTTLE).id
    held0 = grasp.frame_in(data, ids.left.grasp_body, bottle)[0]
    moves = [motion.move(model, data, "right", pre, timeout_s=cfg.plan_timeout_s, clearance_m=0.0, on_step=on_step)]
    moves.append(_linear("right", at, R, model, data, cfg, on_step, allowed=(C.CAP,)))
    moved = np.linalg.norm(grasp.frame_in(data, ids.left.grasp_body, bottle)[0] - held0)
    if moved > cfg.follow_tol_m:
        raise PickError(f"the right arm knocked the bottle {moved * 1e3:.1f} mm in the left gripper on its way to "
                        "the cap")
    return moves, cap
