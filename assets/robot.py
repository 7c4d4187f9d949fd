"""TIAGo++ as a MuJoCo `MjSpec`, built from the mended `example-robot-data` URDF.

Adds what the URDF lacks for this task: position actuators, gravity compensation, wrist
force/torque sensors, grasp sites and the head RGB-D camera. Collision modes:

- `"none"` (MJX scenes): no robot geom collides and mesh geoms are dropped; MJX is slow with
  meshes and the unscrew task needs no robot contacts.
- `"mesh"` (CPU full task): robot meshes collide (MuJoCo uses their convex hulls); fingers
  carry rubber-like friction and grasp by contact: a stiffer finger servo (closing beyond
  contact presses the pads), stiffer pad contacts, elliptic friction cones with hard friction
  (`impratio`) so a held cap or bottle does not creep under the thread's torque, and the
  `implicitfast` integrator, which keeps the stiffer servos stable at the 4 ms step.
"""

from __future__ import annotations

import mujoco
import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.assets import urdf

# Position-servo gains (kp N*m/rad or N/m, dampratio) per joint group; with gravity
# compensation on, these track to well under a millimetre at the grasp frame in steady state.
_GAINS = {
    "torso": (20000.0, 1.0),
    "head": (50.0, 1.0),
    "arm_big": (2000.0, 1.0),  # joints 1-4
    "arm_wrist": (300.0, 1.0),  # joints 5-7
    "finger": (500.0, 1.0),
}
FINGER_FRICTION = (1.5, 0.02, 0.001)  # sliding, torsional, rolling: rubber pads
# Contact grasps (mesh mode only). With the defaults (kp 500, solref 0.02, pyramidal cones)
# the right pads held 3.6 N on the cap, sank 4-8 mm into it and let it creep tens of degrees
# per second under the 0.3 N*m thread friction; with these and 10-11 mm of closure past
# contact the pads press 14 N on the cap (3 mm deep: the 5 g cap makes soft contacts) and
# 20 N on the bottle (0.8 mm), and neither creeps more than about a degree over an unscrew
# (pipeline/grasp.py checks the grasp, tests/test_pipeline_unscrew.py the slip).
GRIP_FINGER_GAINS = (2000.0, 1.0)  # kp N/m, dampratio
PAD_SOLREF = (0.01, 1.0)  # time constant (s), damping ratio: stiffer than the 0.02 default
GRIP_IMPRATIO = 1000.0  # friction-to-normal impedance ratio (elliptic cones): no creep


def _group(joint: str) -> str:
    if joint == C.TORSO_JOINT:
        return "torso"
    if joint in C.HEAD_JOINTS:
        return "head"
    if "finger" in joint:
        return "finger"
    idx = int(joint.split("_")[2])
    return "arm_big" if idx <= 4 else "arm_wrist"


def actuated_joints() -> tuple[str, ...]:
    """Joints with a position actuator, in actuator order."""
    out = [C.TORSO_JOINT, *C.HEAD_JOINTS]
    for side in C.SIDES:
        out += [*C.ARM_JOINTS[side], *C.FINGER_JOINTS[side]]
    return tuple(out)


def build_robot_spec(collision: str = "none") -> mujoco.MjSpec:
    """The robot alone (fixed base at the world origin) as an editable `MjSpec`."""
    if collision not in ("none", "mesh"):
        raise ValueError(f"collision must be 'none' or 'mesh', got {collision!r}")
    spec = mujoco.MjSpec.from_string(urdf.tiago_urdf_string(convert_dae=collision == "mesh"))
    spec.modelname = "tiago_dual"
    spec.option.timestep = 0.004
    # Euler: MJX and CPU MuJoCo agree to ~1e-6 with joint frictionloss (implicitfast differs
    # by ~1e-4 per 0.1 s there); joint damping is still integrated implicitly.
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.compiler.degree = False

    # MuJoCo's URDF import makes <visual> geoms non-colliding (group 1) and <collision> geoms
    # colliding (group 0); keep that split, with collision geoms in group 2 (hidden in renders).
    for geom in list(spec.geoms):
        is_visual = geom.contype == 0 and geom.conaffinity == 0
        if collision == "none":
            if geom.type == mujoco.mjtGeom.mjGEOM_MESH:
                spec.delete(geom)
                continue
            geom.contype = 0
            geom.conaffinity = 0
        geom.group = 1 if is_visual else 2
    if collision == "none":
        for mesh in list(spec.meshes):
            spec.delete(mesh)
    else:
        # The column slides inside the lift link's convex hull (17 cm deep at any height):
        # left in, that contact pushes the torso 0.2 m up, past its range.
        spec.add_exclude(bodyname1=C.TORSO_COLUMN_LINK, bodyname2=C.TORSO_LIFT_LINK)
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = GRIP_IMPRATIO

    for body in spec.bodies:
        if body.name != "world":
            body.gravcomp = 1.0

    for joint in spec.joints:
        if "finger" in joint.name:
            joint.armature = 0.01
        elif joint.type == mujoco.mjtJoint.mjJNT_HINGE:
            joint.armature = 0.05

    for name in actuated_joints():
        joint = spec.joint(name)
        kp, zeta = _GAINS[_group(name)]
        if collision == "mesh" and _group(name) == "finger":
            kp, zeta = GRIP_FINGER_GAINS
        act = spec.add_actuator(name=f"{name}_pos", target=name)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=kp, dampratio=zeta)
        act.ctrlrange = joint.range
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.actgravcomp = 1

    for side in C.SIDES:
        grasp = spec.body(C.GRASP_FRAME[side])
        grasp.add_site(name=C.GRASP_SITE[side], size=[0.005, 0, 0], rgba=[1, 0, 0, 1], group=4)
        ft = spec.body(C.WRIST_FT_LINK[side])
        ft.add_site(name=C.FT_SITE[side], size=[0.01, 0, 0], rgba=[0, 1, 0, 1], group=4)
        spec.add_sensor(
            name=C.FORCE_SENSOR[side], type=mujoco.mjtSensor.mjSENS_FORCE,
            objtype=mujoco.mjtObj.mjOBJ_SITE, objname=C.FT_SITE[side],
        )
        spec.add_sensor(
            name=C.TORQUE_SENSOR[side], type=mujoco.mjtSensor.mjSENS_TORQUE,
            objtype=mujoco.mjtObj.mjOBJ_SITE, objname=C.FT_SITE[side],
        )
        for finger in C.FINGER_JOINTS[side]:
            link = spec.body(finger.replace("_joint", "_link"))
            for geom in link.geoms:
                geom.friction = FINGER_FRICTION
                if collision == "mesh":
                    geom.solref = PAD_SOLREF
                    geom.priority = 1  # the pad's friction and solref win over the object's
                geom.rgba = [0.15, 0.15, 0.15, 1]

    # Optical frame looks along +z with +y down; a MuJoCo camera looks along -z with +y up.
    cam_body = spec.body(C.CAMERA_LINK)
    cam_body.add_camera(
        name=C.HEAD_CAMERA, quat=[0.0, 1.0, 0.0, 0.0], fovy=C.CAMERA_FOVY_DEG,
        resolution=[C.CAMERA_WIDTH, C.CAMERA_HEIGHT],
    )
    spec.visual.map.znear = C.CAMERA_NEAR_M / 10.0
    spec.visual.global_.offwidth = C.CAMERA_WIDTH
    spec.visual.global_.offheight = C.CAMERA_HEIGHT
    return spec


def set_qpos_by_name(model: mujoco.MjModel, qpos: np.ndarray, values: dict[str, float]) -> None:
    """Write joint values given by name into `qpos` (in place)."""
    for name, value in values.items():
        qpos[model.joint(name).qposadr[0]] = value
