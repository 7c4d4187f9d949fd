"""Pinocchio model of TIAGo++ from the same mended URDF that MuJoCo loads.

Reduced to torso, head and both arms (the gripper fingers are locked open), as the
pipeline's IK/FK need. Frame names are those of `assets.constants`.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pinocchio as pin

from bottlefarm.assets import constants as C
from bottlefarm.assets import urdf

KINEMATIC_JOINTS = (C.TORSO_JOINT, *C.HEAD_JOINTS, *C.ARM_JOINTS["left"], *C.ARM_JOINTS["right"])


@dataclasses.dataclass(frozen=True)
class Kinematics:
    model: pin.Model
    q_index: dict[str, int]  # joint name -> index into q

    def q_from_named(self, values: dict[str, float]) -> np.ndarray:
        q = pin.neutral(self.model)
        for name, v in values.items():
            if name in self.q_index:
                q[self.q_index[name]] = v
        return q

    def q_from_mujoco(self, data) -> np.ndarray:
        """[nq] configuration read by joint name from a MuJoCo `MjData` of the same robot."""
        return self.q_from_named({name: float(data.joint(name).qpos[0]) for name in self.q_index})

    def frame_pose(self, q: np.ndarray, frame: str) -> pin.SE3:
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, q)
        return data.oMf[self.model.getFrameId(frame)]


@functools.cache
def load() -> Kinematics:
    full = pin.buildModelFromXML(urdf.tiago_urdf_string(with_mujoco_tag=False))
    lock = [full.getJointId(j) for s in C.SIDES for j in C.FINGER_JOINTS[s]]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    q_index = {}
    for name in KINEMATIC_JOINTS:
        jid = model.getJointId(name)
        if jid >= model.njoints:
            raise KeyError(f"joint {name!r} missing from the Pinocchio model")
        q_index[name] = model.joints[jid].idx_q
    return Kinematics(model=model, q_index=q_index)
