"""Name -> index lookup, done once per model (no integer ids anywhere else)."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from bottlefarm.assets import constants as C


@dataclasses.dataclass(frozen=True)
class ArmIds:
    qpos: np.ndarray  # [7] qpos addresses of the arm joints
    dof: np.ndarray  # [7] dof addresses
    ctrl: np.ndarray  # [7] actuator ids
    q_low: np.ndarray  # [7] joint limits, rad
    q_high: np.ndarray
    finger_qpos: np.ndarray  # [2]
    finger_ctrl: np.ndarray  # [2]
    grasp_site: int  # site at the grasp frame (identity pose in it): read poses from this
    grasp_body: int  # body that carries the grasp site (the grasp frame's own body unless
    # the lean task scenes fused it into the wrist link: use it for Jacobians, not for poses)
    ft_site: int
    force_adr: int  # sensordata address of the 3-axis wrist force
    torque_adr: int


@dataclasses.dataclass(frozen=True)
class SceneIds:
    left: ArmIds
    right: ArmIds
    actuated_qpos: np.ndarray  # [nu] qpos address of each position actuator's joint
    cap_slide_qpos: int | None
    cap_hinge_qpos: int | None
    cap_hinge_dof: int | None
    cap_body: int | None
    grip_hinge_qpos: int | None  # the right gripper's hold on the cap (slip angle, rad)
    grip_hinge_dof: int | None
    thread_eq: int | None
    camera: int

    def arm(self, side: str) -> ArmIds:
        return self.left if side == "left" else self.right


def _arm(model: mujoco.MjModel, side: str) -> ArmIds:
    joints = [model.joint(j) for j in C.ARM_JOINTS[side]]
    names = {model.joint(j).name for j in range(model.njnt)}
    fingers = [model.joint(j) for j in C.FINGER_JOINTS[side] if j in names]  # none in lean scenes
    grasp_site = model.site(C.GRASP_SITE[side]).id
    force = model.sensor(C.FORCE_SENSOR[side])
    torque = model.sensor(C.TORQUE_SENSOR[side])
    return ArmIds(
        qpos=np.array([j.qposadr[0] for j in joints]),
        dof=np.array([j.dofadr[0] for j in joints]),
        ctrl=np.array([model.actuator(f"{j}_pos").id for j in C.ARM_JOINTS[side]]),
        q_low=np.array([j.range[0] for j in joints]),
        q_high=np.array([j.range[1] for j in joints]),
        finger_qpos=np.array([j.qposadr[0] for j in fingers], int),
        finger_ctrl=np.array([model.actuator(f"{j.name}_pos").id for j in fingers], int),
        grasp_site=grasp_site,
        grasp_body=int(model.site_bodyid[grasp_site]),
        ft_site=model.site(C.FT_SITE[side]).id,
        force_adr=int(force.adr[0]),
        torque_adr=int(torque.adr[0]),
    )


def _optional(fn, name):
    try:
        return fn(name)
    except KeyError:
        return None


def scene_ids(model: mujoco.MjModel) -> SceneIds:
    slide = _optional(model.joint, C.CAP_SLIDE_JOINT)
    hinge = _optional(model.joint, C.CAP_HINGE_JOINT)
    cap = _optional(model.body, C.CAP)
    thread = _optional(model.equality, C.THREAD_EQUALITY)
    grip = _optional(model.joint, C.CAP_GRIP_JOINT)
    return SceneIds(
        left=_arm(model, "left"),
        right=_arm(model, "right"),
        actuated_qpos=model.jnt_qposadr[model.actuator_trnid[:, 0]].copy(),
        cap_slide_qpos=None if slide is None else int(slide.qposadr[0]),
        cap_hinge_qpos=None if hinge is None else int(hinge.qposadr[0]),
        cap_hinge_dof=None if hinge is None else int(hinge.dofadr[0]),
        cap_body=None if cap is None else cap.id,
        grip_hinge_qpos=None if grip is None else int(grip.qposadr[0]),
        grip_hinge_dof=None if grip is None else int(grip.dofadr[0]),
        thread_eq=None if thread is None else thread.id,
        camera=model.camera(C.HEAD_CAMERA).id,
    )
