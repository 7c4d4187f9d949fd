"""TIAGo++ robot and scene constants: every name the rest of the project looks up.

One place for joint, body, site, sensor and camera names (MuJoCo Playground's
`aloha_constants.py` pattern). Code looks these up by name once, into an ids struct; no
integer ids or magic index ranges elsewhere. This module imports nothing heavy, so the
CPU pipeline can use it without JAX.
"""

from __future__ import annotations

import math

SIDES = ("left", "right")

TORSO_JOINT = "torso_lift_joint"
TORSO_LIFT_LINK = "torso_lift_link"
TORSO_COLUMN_LINK = "torso_fixed_column_link"  # telescoping column inside the lift link
HEAD_JOINTS = ("head_1_joint", "head_2_joint")


def arm_joints(side: str) -> tuple[str, ...]:
    """The 7 revolute joints of one arm, shoulder to wrist."""
    return tuple(f"arm_{side}_{i}_joint" for i in range(1, 8))


def finger_joints(side: str) -> tuple[str, str]:
    """The two prismatic finger joints of one parallel gripper (opening = their sum)."""
    return (f"gripper_{side}_left_finger_joint", f"gripper_{side}_right_finger_joint")


ARM_JOINTS = {s: arm_joints(s) for s in SIDES}
FINGER_JOINTS = {s: finger_joints(s) for s in SIDES}
FINGER_LINKS = {s: tuple(j.replace("_joint", "_link") for j in FINGER_JOINTS[s]) for s in SIDES}

# Frames (URDF links; MuJoCo bodies of the same name).
BASE_LINK = "base_footprint"
WRIST_FT_LINK = {s: f"wrist_{s}_ft_link" for s in SIDES}
TOOL_LINK = {s: f"wrist_{s}_ft_tool_link" for s in SIDES}
GRASP_FRAME = {s: f"gripper_{s}_grasping_frame" for s in SIDES}
CAMERA_LINK = "xtion_rgb_optical_frame"

# MuJoCo-only names added by the scene builder.
GRASP_SITE = {s: f"gripper_{s}_grasp_site" for s in SIDES}
FT_SITE = {s: f"wrist_{s}_ft_site" for s in SIDES}
FORCE_SENSOR = {s: f"wrist_{s}_force" for s in SIDES}
TORQUE_SENSOR = {s: f"wrist_{s}_torque" for s in SIDES}
HEAD_CAMERA = "head_rgbd"

# Xtion PRO Live RGB intrinsics at 640x480 (ROS camera_info of TIAGo's Xtion).
CAMERA_WIDTH = 640
CAMERA_HEIGHT = 480
CAMERA_FX = 522.0
CAMERA_FY = 522.0
CAMERA_CX = 320.0
CAMERA_CY = 240.0
CAMERA_FOVY_DEG = math.degrees(2.0 * math.atan(CAMERA_HEIGHT / (2.0 * CAMERA_FY)))
CAMERA_NEAR_M = 0.3  # the Xtion's minimum range
CAMERA_FAR_M = 3.5

# Parallel gripper (PAL gripper-like): 2 prismatic fingers, 0-40 mm travel each.
FINGER_TRAVEL_M = 0.04
FINGER_LENGTH_M = 0.09
PALM_LENGTH_M = 0.06
GRASP_OFFSET_M = PALM_LENGTH_M + FINGER_LENGTH_M - 0.015  # tool frame -> grasp point (tool x)

# Scene objects.
TABLE = "table"
BOTTLE = "bottle"
BOTTLE_BODY_GEOM = "bottle_body"
CAP = "cap"
CAP_GEOM = "cap_geom"
CAP_SLIDE_JOINT = "cap_slide"
CAP_HINGE_JOINT = "cap_hinge"
THREAD_EQUALITY = "thread"
CAP_GRASP_WELD = "cap_grasp"
CAP_GRIP = "cap_grip"  # the right gripper's hold on the cap (task scenes): welded to the gripper
CAP_GRIP_JOINT = "cap_grip_hinge"  # the cap turns with the grip through this hinge's friction
BOTTLE_FREE_JOINT = "bottle_free"

# Bottle geometry: a small ISBT-style PET bottle with a 28 mm PCO 1881 closure.
BOTTLE_RADIUS_M = 0.032
BOTTLE_BODY_HEIGHT_M = 0.17
NECK_RADIUS_M = 0.0137  # PCO 1881 neck outer diameter 27.4 mm
NECK_HEIGHT_M = 0.02
CAP_RADIUS_M = 0.0155
CAP_HEIGHT_M = 0.018

# Thread (Eq. 1, z = p * theta). PCO 1881: 2.7 mm per turn.
PCO1881_PITCH_M_PER_TURN = 0.0027
NOMINAL_PITCH_M_PER_RAD = PCO1881_PITCH_M_PER_TURN / (2.0 * math.pi)
# ISBT stabilized angle that must be covered to open (section 2.2): pi.
RELEASE_ANGLE_RAD = math.pi
# Nominal cap-on-thread friction torque (hinge frictionloss), N*m.
NOMINAL_CAP_FRICTION_NM = 0.3
# Nominal torque the right gripper's hold on the cap transmits about the cap axis before it slips
# (the grip hinge's frictionloss), N*m: well above the widest cap friction the thread is tested
# with (2 N*m), so nothing slips unless the grip bound is randomized lower.
NOMINAL_GRIP_TORQUE_NM = 5.0

TABLE_HEIGHT_M = 0.72
TABLE_SIZE_M = (0.6, 1.0, 0.03)  # x, y, top thickness
TABLE_X_M = 0.85  # table front edge at 0.55 m
FULL_TASK_BOTTLE_XY_M = (0.65, 0.10)  # nominal bottle placement on the table

# Fig. 9 pre-unscrew pose: left grasp frame at the bottle body's centre (0.45, 0, 0.85), its
# approach axis along -y; right grasp frame at the cap centre 0.10 m above, pointing down.
# Found by damped-least-squares IK over random seeds, keeping the seeds whose grippers can
# each turn furthest about the vertical in the unscrewing direction (right clockwise, left
# counter-clockwise seen from above), so that together they cover the pi an opening needs.
BOTTLE_XY_M = (0.45, 0.0)
LEFT_GRASP_Z_M = 0.85
CAP_ABOVE_GRASP_M = 0.10
PRE_UNSCREW_POSE = {
    TORSO_JOINT: 0.25,
    HEAD_JOINTS[0]: 0.0,
    HEAD_JOINTS[1]: -0.6,
    **dict(zip(ARM_JOINTS["left"], (0.8640, 0.1459, 1.7200, 1.7928, 1.6137, -0.4763, -0.2456), strict=True)),
    **dict(zip(ARM_JOINTS["right"], (1.3723, -0.9421, 1.9697, 1.4827, 0.9900, -1.4137, -0.5767), strict=True)),
}
# Finger closure (each finger's travel) holding the bottle body and the cap.
FINGER_CLOSED_ON = {"left": FINGER_TRAVEL_M - BOTTLE_RADIUS_M, "right": FINGER_TRAVEL_M - CAP_RADIUS_M}
# Joints that do not move while unscrewing: welded at the Fig. 9 pose in the lean task scenes.
IDLE_TASK_JOINTS = (TORSO_JOINT, *HEAD_JOINTS, *FINGER_JOINTS["left"], *FINGER_JOINTS["right"])
