"""The TIAGo++ in a rerun recording: its URDF once, then link transforms over time.

rerun 0.41 loads URDFs itself (`rerun.urdf.UrdfTree`): it logs every link's visual meshes once
(static, embedded in the file) and each joint's origin as a static named-frame transform
(`parent_frame=<parent link>`, `child_frame=<child link>`) on `robot/tf_static`. A pose over time
is a `Transform3D` with the same named `child_frame`, logged on one entity per link,
`robot/links/<link>` (rerun requires a child frame's temporal transforms to stay on one entity).
The URDF root frame `base_footprint` is attached to the root entity frame `tf#/` by a static
identity, so what is logged in entity-path frames (camera, points, paths) and the robot share one
world.

Link poses (from any FK) become parent-relative transforms here; joint values go through rerun's
own URDF joint model (`UrdfJoint.compute_transform_columns`). Both are queued per link and sent
with `send_columns`, a batch at a time: one `log` call per link and step would cost far more.
"""

from __future__ import annotations

import pathlib
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Mapping

import numpy as np
import pinocchio as pin
import rerun as rr

from bottlefarm.assets import urdf as urdf_assets

SIM_TIMELINE = "sim"
STEP_TIMELINE = "step"
ROBOT_PREFIX = "robot"
ROOT_FRAME = "tf#/"  # the implicit frame of the root entity path "/": the world (= base)


def write_urdf(directory: pathlib.Path, collision_geometry: bool = False) -> pathlib.Path:
    """Write the mended TIAGo++ URDF (`assets.urdf`, absolute mesh paths) for rerun's loader.

    Without `collision_geometry` the `<collision>` elements are dropped: rerun would embed every
    collision mesh too (nearly doubling the file), and its viewer hides them by default.
    """
    root = ET.fromstring(urdf_assets.tiago_urdf_string(with_mujoco_tag=False))
    if not collision_geometry:
        for link in root.findall("link"):
            for col in link.findall("collision"):
                link.remove(col)
    path = pathlib.Path(directory) / "tiago_dual.urdf"
    path.write_text(ET.tostring(root, encoding="unicode"))
    return path


def relative_pose(T_world_parent: np.ndarray, T_world_child: np.ndarray) -> np.ndarray:
    """T_parent_child = T_world_parent^-1 @ T_world_child, both [4, 4] rigid transforms."""
    parent, child = pin.SE3(np.asarray(T_world_parent, float)), pin.SE3(np.asarray(T_world_child, float))
    return (parent.inverse() * child).homogeneous


def quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) [N, 4] of rotation matrices [N, 3, 3] (Eigen's, via Pinocchio).

    rerun's `Transform3D.columns` takes quaternions in this order; given `mat3x3` instead it
    converts the column row by row in Python, which is slower.
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    return np.array([pin.Quaternion(r).normalized().coeffs() for r in R]).reshape(-1, 4)


def as_pose(T: np.ndarray, what: str) -> np.ndarray:
    """`T` as a float [4, 4] array; a ValueError naming `what` otherwise."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{what}: expected a 4x4 homogeneous transform, got shape {T.shape}")
    return T


class RobotView:
    """The URDF logged into `rec` once, and its links moved over time (queued, sent in batches)."""

    def __init__(self, rec: rr.RecordingStream, scratch_dir: pathlib.Path, collision_geometry: bool,
                 transform_batch: int) -> None:
        """Log the URDF now. `scratch_dir`: where a temporary URDF file may go (removed again).
        `transform_batch`: poses are sent every this many `poses`/`joint_values` calls and at
        `flush`."""
        self.rec = rec
        self.transform_batch = transform_batch
        # rerun's loader reads the file (and the meshes it names) while logging; the meshes are
        # embedded in the recording, so the temporary URDF can go right after.
        with tempfile.TemporaryDirectory(prefix=".urdf_", dir=scratch_dir) as tmp:
            tree = rr.urdf.UrdfTree.from_file_path(write_urdf(pathlib.Path(tmp), collision_geometry), ROBOT_PREFIX,
                                                   static_transform_entity_path=f"{ROBOT_PREFIX}/tf_static")
            tree.log_urdf_to_recording(rec)
        self.joints: dict[str, rr.urdf.UrdfJoint] = {j.name: j for j in tree.joints()}
        self.parent_link: dict[str, str] = {j.child_link: j.parent_link for j in self.joints.values()}
        self.root_link = tree.root_link().name
        rec.log(f"{ROBOT_PREFIX}/root", rr.Transform3D(parent_frame=ROOT_FRAME, child_frame=self.root_link),
                static=True)
        self._pose_rows: dict[tuple[str, bool], list] = {}  # (link, has step) -> (t, step, T, parent)
        self._joint_rows: dict[tuple[str, bool], list] = {}  # (joint, has step) -> (t, step, value)
        self._calls = 0

    def poses(self, t: float, step: int | None, link_transforms: Mapping[str, np.ndarray]) -> None:
        """Queue link poses in the base frame ({URDF link name: [4, 4]}); see `RunLogger.robot`."""
        unknown = sorted(set(link_transforms) - set(self.parent_link))
        if unknown:
            raise KeyError(f"robot(): not links of the URDF below its root: {unknown}. Use URDF link names.")
        poses = {k: as_pose(v, f"link_transforms[{k!r}]") for k, v in link_transforms.items()}
        for link, T in poses.items():
            parent = self.parent_link[link]
            if parent in poses:
                T, frame = relative_pose(poses[parent], T), parent
            else:
                frame = self.root_link
            self._pose_rows.setdefault((link, step is not None), []).append((float(t), step, T, frame))
        self._count()

    def joint_values(self, t: float, step: int | None, values: Mapping[str, float]) -> None:
        """Queue joint values ({URDF joint name: rad or m}); see `RunLogger.joints`."""
        for name in values:
            if name not in self.joints:
                raise KeyError(f"joints(): {name!r} is not a joint of the URDF")
        for name, value in values.items():
            self._joint_rows.setdefault((name, step is not None), []).append((float(t), step, float(value)))
        self._count()

    def _count(self) -> None:
        self._calls += 1
        if self._calls >= self.transform_batch:
            self.flush()

    def flush(self) -> None:
        """Send every queued row (one `send_columns` per link and per kind of row)."""
        for (link, has_step), rows in self._pose_rows.items():
            T = np.stack([r[2] for r in rows])
            columns = rr.Transform3D.columns(translation=T[:, :3, 3], quaternion=quat_xyzw(T[:, :3, :3]),
                                             parent_frame=[r[3] for r in rows], child_frame=[link] * len(rows))
            self._send(link, has_step, rows, columns)
        for (name, has_step), rows in self._joint_rows.items():
            joint = self.joints[name]
            # Values past a limit are shown as given (clamp=False), as the simulation reached them.
            columns = joint.compute_transform_columns([r[2] for r in rows], clamp=False)
            self._send(joint.child_link, has_step, rows, columns)
        self._pose_rows.clear()
        self._joint_rows.clear()
        self._calls = 0

    def _send(self, link: str, has_step: bool, rows: list, columns) -> None:
        indexes = [rr.TimeColumn(SIM_TIMELINE, duration=[r[0] for r in rows])]
        if has_step:
            indexes.append(rr.TimeColumn(STEP_TIMELINE, sequence=[int(r[1]) for r in rows]))
        self.rec.send_columns(f"{ROBOT_PREFIX}/links/{link}", indexes=indexes, columns=columns)
