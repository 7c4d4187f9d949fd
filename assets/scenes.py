"""Task scenes: the Fig. 9 unscrew pose (with or without the bottle) and the full task.

- `unscrew` (training, Fig. 9): the robot in the pre-unscrew pose, no bottle model, as the
  paper's training simulation.
- `unscrew_thread`: the same, with the bottle fixed in the left gripper and the cap on a
  helical thread about the bottle axis, gripped by the right gripper. The grip is a body
  (`C.CAP_GRIP`) welded to the right grasp frame (a soft weld stands in for the rubber pads)
  and joined to the cap by a hinge about the cap axis whose frictionloss is the torque the grip
  transmits (`C.NOMINAL_GRIP_TORQUE_NM`, randomized per episode by the env): past it the cap
  slips in the grip. The thread is a slide and a hinge coupled by a joint equality,
  hinge = slide / p, i.e. z = p * theta (Eq. 1). The hinge axis points down, so the hinge
  angle equals the relative angle theta_left - theta_right of Eq. 5. Cap friction is the
  hinge's frictionloss; an armature on the slide keeps the equality stiff against the grip's
  pull and the arms' damping (`_TASK_SLIDE_ARMATURE_KG`). Past the ISBT angle (pi) the env
  switches the equality off and the cap is free to be lifted off.
- `full_task` (CPU pipeline): bottle standing on a table in front of the robot, arms at home,
  robot meshes colliding. The cap hinge has the same stiff friction row as in `unscrew_thread`,
  so a cap tighter than the pads' friction torque stays behind the slipping grippers.
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.assets import robot

SCENES = ("unscrew", "unscrew_thread", "full_task")

# Arms tucked beside the torso, out of the head camera's view of the table.
HOME_POSE = {
    C.TORSO_JOINT: 0.25,
    C.HEAD_JOINTS[0]: 0.0,
    C.HEAD_JOINTS[1]: -0.75,
    **dict(zip(C.ARM_JOINTS["left"], (-1.1, 1.47, 2.71, 1.71, -1.57, 1.37, 0.0), strict=True)),
    **dict(zip(C.ARM_JOINTS["right"], (-1.1, 1.47, 2.71, 1.71, -1.57, 1.37, 0.0), strict=True)),
}

BOTTLE_RGBA = (0.55, 0.8, 0.95, 1.0)  # clear-blue PET body
CAP_RGBA = (0.9, 0.15, 0.1, 1.0)  # contrasting red cap
_BOTTLE_MASS_KG = 0.1
_CAP_MASS_KG = 0.005
# Armature of the cap's slide (kg). MuJoCo softens a constraint in proportion to its inverse
# inertia along the constraint, and the thread's row reaches the 5 g slide through 1/p (4e3 rad/m
# at 1.5 mm/turn): on the bare slide the grip's pull makes the thread soft, and MJX's few float32
# solver iterations stop short of z = p * theta by several % at low pitch. 0.1 kg (the full
# task's value) holds the thread within 1 % at 4 ms under Euler.
# In the task scenes the bottle hangs from the left gripper and the right gripper holds the cap,
# so the slide shares its kinematic tree with both arms' damped joints. MuJoCo's implicitfast
# (the studies' integrator, `TaskConfig.integrator`) solves the constraints with the plain mass
# matrix and then steps with the damping-corrected one, and along the slide the difference is the
# arms' inertia coupling against the slide's own: at 1/120 s the thread drifts off Eq. 1 by up to
# 8.8 % after 10 steps with 0.1 kg, 1.0 % with 1 kg and 0.22 % with 10 kg (CPU twin, 1.5-4.5
# mm/turn x 0.05-2 N*m x actions 0.4 and 1; MJX 0.17 %). The screw's dynamics stay: about the
# hinge the armature adds 10 kg * p^2 (5e-6 kg m^2 at 4.5 mm/turn) to the hinge's 1e-4 kg m^2, and
# the trajectories at 4 ms are unchanged. The full task keeps 0.1 kg: there the pads lift the cap
# off along the slide, and 10 kg would weigh on them as inertia.
_TASK_SLIDE_ARMATURE_KG = 10.0
_FULL_TASK_SLIDE_ARMATURE_KG = 0.1
# The grip body: a small point mass (no geom) whose hinge inertia is the armature.
_GRIP_MASS_KG = 0.001
_GRIP_INERTIA_KG_M2 = 1e-7
_GRIP_ARMATURE_KG_M2 = 1e-3
# The cap's and the grip's frictionloss rows: stiff (impedance d = 0.99, the 8 ms time constant
# MuJoCo allows at the 4 ms step). A friction row holds softly: under a torque F below its bound
# its dof creeps at about (1 - d) / d * F / (I * b) rad/s (b = 2 / (d * timeconst), I the dof's
# inertia), so at MuJoCo's defaults (0.9, 20 ms) the cap's 1e-4 kg m^2 hinge creeps like a
# damper below its bound and neither the cap friction nor the grip bound would be felt. Here a
# slipping grip still drags the cap by a tenth or so of the grippers' turn (tests/test_grip.py).
# Stiffer rows (0.999), a heavier cap hinge or a stiffer grip weld leave MJX's few float32 solver
# iterations unstable when the turn reverses; the grip weld stays at 10 ms and MuJoCo's default
# impedance, so it gives a little under the torque it carries (part of `slip_rad`).
_FRICTION_SOLREF = (0.008, 1.0)
_FRICTION_SOLIMP = (0.99, 0.99, 0.001, 0.5, 2.0)


def _quat_from_mat(mat: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(mat, float).reshape(9))
    return q


def _pose_qpos(model: mujoco.MjModel, pose: dict[str, float]) -> np.ndarray:
    joints = {model.joint(j).name for j in range(model.njnt)}
    qpos = model.qpos0.copy()
    robot.set_qpos_by_name(model, qpos, {k: v for k, v in pose.items() if k in joints})
    fingers_pose = pose is C.PRE_UNSCREW_POSE
    for side in C.SIDES:
        for j in C.FINGER_JOINTS[side]:
            if j in joints:  # welded in lean scenes
                qpos[model.joint(j).qposadr[0]] = C.FINGER_CLOSED_ON[side] if fingers_pose else 0.0
    return qpos


def _frame_pose(model: mujoco.MjModel, qpos: np.ndarray, body: str) -> tuple[np.ndarray, np.ndarray]:
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    b = data.body(body)
    return b.xpos.copy(), b.xmat.reshape(3, 3).copy()


def _add_bottle(parent: mujoco.MjsBody, pos, quat, collide: bool, free: bool,
                slide_armature_kg: float) -> mujoco.MjsBody:
    """Bottle (frame at the body's centre, z up) with the cap on its thread; the cap hinge's
    friction row stiff (`_FRICTION_SOLIMP`), so the cap friction is dry friction in every scene."""
    h = C.BOTTLE_BODY_HEIGHT_M / 2
    bottle = parent.add_body(name=C.BOTTLE, pos=pos, quat=quat)
    if free:
        bottle.add_freejoint(name=C.BOTTLE_FREE_JOINT)
    con = dict(contype=1, conaffinity=1) if collide else dict(contype=0, conaffinity=0)
    bottle.add_geom(
        name=C.BOTTLE_BODY_GEOM, type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[C.BOTTLE_RADIUS_M, h, 0], rgba=BOTTLE_RGBA, mass=_BOTTLE_MASS_KG,
        friction=[1.0, 0.02, 0.001], **con,
    )
    bottle.add_geom(
        name="bottle_neck", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[C.NECK_RADIUS_M, C.NECK_HEIGHT_M / 2, 0], pos=[0, 0, h + C.NECK_HEIGHT_M / 2],
        rgba=BOTTLE_RGBA, mass=0.005, contype=0, conaffinity=0,
    )
    cap = bottle.add_body(name=C.CAP, pos=[0, 0, h + 0.005 + C.CAP_HEIGHT_M / 2])
    cap.add_joint(
        name=C.CAP_SLIDE_JOINT, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1],
        range=[-0.002, 0.05], limited=mujoco.mjtLimited.mjLIMITED_TRUE, armature=slide_armature_kg,
    )
    cap.add_joint(
        name=C.CAP_HINGE_JOINT, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, -1],
        frictionloss=C.NOMINAL_CAP_FRICTION_NM, damping=0.005, armature=1e-4,
        solref_friction=_FRICTION_SOLREF, solimp_friction=_FRICTION_SOLIMP,
    )
    cap.add_geom(
        name=C.CAP_GEOM, type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[C.CAP_RADIUS_M, C.CAP_HEIGHT_M / 2, 0], rgba=CAP_RGBA, mass=_CAP_MASS_KG,
        friction=[1.0, 0.02, 0.001], **con,
    )
    return bottle


def _add_thread(spec: mujoco.MjSpec, pitch_m_per_rad: float) -> None:
    eq = spec.add_equality(
        name=C.THREAD_EQUALITY, type=mujoco.mjtEq.mjEQ_JOINT,
        name1=C.CAP_HINGE_JOINT, name2=C.CAP_SLIDE_JOINT,
    )
    eq.data[:5] = [0.0, 1.0 / pitch_m_per_rad, 0.0, 0.0, 0.0]
    eq.solref = [0.005, 1.0]
    spec.add_exclude(bodyname1=C.BOTTLE, bodyname2=C.CAP)


def _add_grip(spec: mujoco.MjSpec) -> mujoco.MjsBody:
    """The right gripper's hold on the cap: a body at the cap's frame turning about the cap axis
    (the hinge points down, as the cap's) with the grip's torque bound as its frictionloss and a
    stiff friction row, as the cap's (`_FRICTION_SOLIMP`)."""
    grip = spec.body(C.CAP).add_body(name=C.CAP_GRIP, mass=_GRIP_MASS_KG,
                                     inertia=[_GRIP_INERTIA_KG_M2] * 3, explicitinertial=True)
    grip.add_joint(name=C.CAP_GRIP_JOINT, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, -1],
                   frictionloss=C.NOMINAL_GRIP_TORQUE_NM, armature=_GRIP_ARMATURE_KG_M2,
                   solref_friction=_FRICTION_SOLREF, solimp_friction=_FRICTION_SOLIMP)
    return grip


def _add_light_and_floor(spec: mujoco.MjSpec) -> None:
    spec.worldbody.add_light(name="top", pos=[0.5, 0, 3.0], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    spec.worldbody.add_light(name="front", pos=[2.0, 0.5, 2.0], dir=[-1, -0.2, -0.8], diffuse=[0.4, 0.4, 0.4])


def _freeze_joints(spec: mujoco.MjSpec, qpos: np.ndarray, joints: tuple[str, ...]) -> None:
    """Weld `joints` at their values in `qpos`: each child body keeps its pose, the joint and
    its actuator go (a smaller model with the same kinematics at that configuration)."""
    model = spec.compile()
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    for name in joints:
        body = model.jnt_bodyid[model.joint(name).id]
        parent = model.body_parentid[body]
        R_parent = data.xmat[parent].reshape(3, 3)
        local = spec.body(model.body(body).name)
        local.pos = R_parent.T @ (data.xpos[body] - data.xpos[parent])
        local.quat = _quat_from_mat(R_parent.T @ data.xmat[body].reshape(3, 3))
        spec.delete(spec.actuator(f"{name}_pos"))
        spec.delete(spec.joint(name))


def unscrew_spec(with_bottle: bool, pitch_m_per_rad: float = C.NOMINAL_PITCH_M_PER_RAD,
                 lean: bool = False, fuse_static: bool = False) -> mujoco.MjSpec:
    """Fig. 9 scene for MJX (no contacts, no meshes), with keyframe `pre_unscrew`.

    `lean` welds the joints that stay still while unscrewing (`C.IDLE_TASK_JOINTS`: torso, head,
    fingers) at the Fig. 9 pose and drops the robot's joint friction and joint limits (the
    position actuators' control ranges and the IK's clipping keep the arms inside them):
    23 -> 16 dofs and no robot constraint rows, the same kinematics at that pose, and about
    half the physics cost in MJX.

    `fuse_static` (lean only) compiles with MuJoCo's `fusestatic`: bodies without joints merge
    into their parents (with the bottle 50 -> 21 bodies; the F/T, cap and grip bodies stay, the
    sensors read the same), so MJX's kinematics has fewer bodies to walk. The grasp frames remain as sites
    (`ids.ArmIds.grasp_site`); the left one's body is merged into the wrist F/T link.
    """
    if fuse_static and not lean:
        raise ValueError("fuse_static applies to lean task scenes only (lean=True)")
    spec = robot.build_robot_spec(collision="none")
    _add_light_and_floor(spec)
    model = spec.compile()
    qpos_robot = _pose_qpos(model, C.PRE_UNSCREW_POSE)
    if with_bottle:
        p_l, R_l = _frame_pose(model, qpos_robot, C.GRASP_FRAME["left"])
        p_r, R_r = _frame_pose(model, qpos_robot, C.GRASP_FRAME["right"])
        # Bottle axes aligned with the world, its centre at the left grasp point.
        grasp_l = spec.body(C.GRASP_FRAME["left"])
        _add_bottle(grasp_l, pos=[0, 0, 0], quat=_quat_from_mat(R_l.T), collide=False, free=False,
                    slide_armature_kg=_TASK_SLIDE_ARMATURE_KG)
        _add_thread(spec, pitch_m_per_rad)
        _add_grip(spec)
        h = C.BOTTLE_BODY_HEIGHT_M / 2
        p_cap = p_l + np.array([0, 0, h + 0.005 + C.CAP_HEIGHT_M / 2])
        weld = spec.add_equality(
            name=C.CAP_GRASP_WELD, type=mujoco.mjtEq.mjEQ_WELD,
            name1=C.GRASP_FRAME["right"], name2=C.CAP_GRIP, objtype=mujoco.mjtObj.mjOBJ_BODY,
        )
        # eq_data: anchor (3, on body2), relpose of body2 in body1 (pos 3, quat 4), torquescale.
        rel_pos = R_r.T @ (p_cap - p_r)
        rel_quat = _quat_from_mat(R_r.T)  # grip axes = cap axes = world axes
        weld.data[:11] = [0, 0, 0, *rel_pos, *rel_quat, 1.0]
        weld.solref = [0.01, 1.0]
    if lean:
        _freeze_joints(spec, _pose_qpos(spec.compile(), C.PRE_UNSCREW_POSE), C.IDLE_TASK_JOINTS)
        for joint in spec.joints:
            if joint.name not in (C.CAP_SLIDE_JOINT, C.CAP_HINGE_JOINT, C.CAP_GRIP_JOINT):
                joint.frictionloss = 0.0
                joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    spec.compiler.fusestatic = fuse_static
    spec.add_key(name="pre_unscrew", qpos=_pose_qpos(spec.compile(), C.PRE_UNSCREW_POSE).tolist())
    return spec


def full_task_spec(bottle_xy: tuple[float, float] = C.FULL_TASK_BOTTLE_XY_M,
                   pitch_m_per_rad: float = C.NOMINAL_PITCH_M_PER_RAD) -> mujoco.MjSpec:
    """CPU full task: robot (mesh collisions), table, free bottle standing on it; key `home`."""
    spec = robot.build_robot_spec(collision="mesh")
    _add_light_and_floor(spec)
    spec.worldbody.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.05], rgba=[0.6, 0.6, 0.6, 1],
        contype=1, conaffinity=1,
    )
    sx, sy, sz = C.TABLE_SIZE_M
    table = spec.worldbody.add_body(name=C.TABLE, pos=[C.TABLE_X_M, 0, 0])
    table.add_geom(
        name="table_top", type=mujoco.mjtGeom.mjGEOM_BOX, size=[sx / 2, sy / 2, sz / 2],
        pos=[0, 0, C.TABLE_HEIGHT_M - sz / 2], rgba=[0.45, 0.3, 0.2, 1],
    )
    for i, (dx, dy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
        table.add_geom(
            name=f"table_leg{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 0.02, (C.TABLE_HEIGHT_M - sz) / 2],
            pos=[dx * (sx / 2 - 0.03), dy * (sy / 2 - 0.03), (C.TABLE_HEIGHT_M - sz) / 2], rgba=[0.3, 0.2, 0.1, 1],
        )
    z = C.TABLE_HEIGHT_M + C.BOTTLE_BODY_HEIGHT_M / 2 + 1e-3
    _add_bottle(spec.worldbody, pos=[bottle_xy[0], bottle_xy[1], z], quat=[1, 0, 0, 0], collide=True, free=True,
                slide_armature_kg=_FULL_TASK_SLIDE_ARMATURE_KG)
    _add_thread(spec, pitch_m_per_rad)
    # The right fingertips reach 15 mm past the grasp point, i.e. to the flat top of the
    # bottle's body cylinder when the right gripper holds the cap at its centre (a real
    # bottle's shoulder tapers away there). Only the left gripper holds the bottle body.
    for finger in C.FINGER_LINKS["right"]:
        spec.add_exclude(bodyname1=C.BOTTLE, bodyname2=finger)
    model = spec.compile()
    qpos = _pose_qpos(model, HOME_POSE)
    spec.add_key(name="home", qpos=qpos.tolist())
    return spec


def full_task_at(bottle_xy: tuple[float, float]) -> mujoco.MjModel:
    """The `full_task` model with the bottle standing at `bottle_xy` (m, robot base frame): a
    copy of the cached compile (`load("full_task")`) with the bottle's placement written into
    the fields the compiler derives from it (body pos, qpos0, qpos_spring, the `home` key) and
    `mj_setConst` rerun; the same bytes (`mj_saveModel`) as compiling
    `full_task_spec(bottle_xy=...)`, without compiling."""
    model = load("full_task").__copy__()
    body = model.body(C.BOTTLE).id
    adr = model.jnt_qposadr[model.body_jntadr[body]]
    xy = np.asarray(bottle_xy, float)
    model.body_pos[body, :2] = xy
    model.qpos0[adr:adr + 2] = xy
    model.qpos_spring[adr:adr + 2] = xy
    model.key_qpos[model.key("home").id, adr:adr + 2] = xy
    mujoco.mj_setConst(model, mujoco.MjData(model))
    return model


@functools.cache
def load(name: str, lean: bool = False, fuse_static: bool = False) -> mujoco.MjModel:
    """Compiled scene by name (cached; do not mutate the returned model, copy it).

    `lean` and `fuse_static` (task scenes only) are `unscrew_spec`'s smaller models for the MJX
    env and its twin.
    """
    if (lean or fuse_static) and name not in ("unscrew", "unscrew_thread"):
        raise ValueError(f"lean applies to the task scenes 'unscrew' and 'unscrew_thread', not {name!r}")
    if name == "unscrew":
        return unscrew_spec(with_bottle=False, lean=lean, fuse_static=fuse_static).compile()
    if name == "unscrew_thread":
        return unscrew_spec(with_bottle=True, lean=lean, fuse_static=fuse_static).compile()
    if name == "full_task":
        return full_task_spec().compile()
    raise ValueError(f"unknown scene {name!r}; expected one of {SCENES}")
