"""The head RGB-D camera on the CPU: intrinsics, offscreen rendering, pose in the base frame.

Conventions (paper Fig. 5, "obtain positions"):

- Images are row-major, row 0 at the top; pixel (u, v) = (column, row) has its centre at
  integer (u, v) (OpenCV's convention).
- The optical frame `xtion_rgb_optical_frame` looks along +z with +x right and +y down. The
  MuJoCo camera `head_rgbd` sits on that body rotated 180 deg about x (it looks along -z with
  +y up), so `R_optical = cam_xmat @ diag(1, -1, -1)`.
- Depth is planar (the optical-frame z of the surface point, metres), as an RGB-D sensor
  reports it; MuJoCo's depth rendering gives exactly that.

MuJoCo reads `MUJOCO_GL` once, when it is first imported; this module sets the project's
default (`assets.gl.default_mujoco_gl`: EGL, which Mesa renders on the CPU, where libEGL is
installed) for the case where it is imported first.
"""

from __future__ import annotations

import dataclasses
import math
import os

from bottlefarm.assets.gl import default_mujoco_gl

default_mujoco_gl()  # before mujoco's import, which reads MUJOCO_GL

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from bottlefarm.assets import constants as C  # noqa: E402

# Geom groups the perception camera sees: 0 = scene objects (table, bottle), 1 = robot visual
# meshes. Group 2 holds the robot's collision primitives (assets/robot.py); sites (group 4:
# grasp and F/T markers) are hidden too.
VISIBLE_GEOM_GROUPS = (0, 1)

# MuJoCo camera axes (x right, y up, looking along -z) -> optical axes (x right, y down, +z).
_MJ_CAM_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])


@dataclasses.dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in OpenCV's pixel-centre convention."""

    width: int
    """Image width, px."""
    height: int
    """Image height, px."""
    fx: float
    """Focal length along u, px."""
    fy: float
    """Focal length along v, px."""
    cx: float
    """Principal point column, px (pixel centres at integers)."""
    cy: float
    """Principal point row, px."""

    @classmethod
    def from_model(cls, model: mujoco.MjModel, camera: str = C.HEAD_CAMERA) -> CameraIntrinsics:
        """Intrinsics that match what MuJoCo renders for `camera` (square pixels).

        fy = (H / 2) / tan(fovy / 2). MuJoCo's principal point is the image centre, which in
        pixel-centre coordinates is ((W - 1) / 2, (H - 1) / 2): half a pixel off the ROS
        camera_info's (320, 240) in `assets.constants`, about 0.7 mm at 0.75 m.
        """
        cam = model.camera(camera)
        width, height = (int(v) for v in model.cam_resolution[cam.id])
        if width <= 0 or height <= 0:
            width, height = C.CAMERA_WIDTH, C.CAMERA_HEIGHT
        fy = 0.5 * height / math.tan(math.radians(float(cam.fovy[0])) / 2.0)
        return cls(width=width, height=height, fx=fy, fy=fy, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0)

    @property
    def K(self) -> np.ndarray:
        """[3, 3] camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def deproject(self, u: np.ndarray, v: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """Pixels and planar depths [N] -> points in the optical frame [N, 3], m."""
        z = np.asarray(depth_m, float)
        x = (np.asarray(u, float) - self.cx) * z / self.fx
        y = (np.asarray(v, float) - self.cy) * z / self.fy
        return np.stack([x, y, z], axis=-1)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Points in the optical frame [N, 3] -> pixels (u, v) [N, 2]."""
        p = np.atleast_2d(points_cam)
        return np.stack([self.fx * p[:, 0] / p[:, 2] + self.cx, self.fy * p[:, 1] / p[:, 2] + self.cy], axis=-1)


def depth_to_points(depth_m: np.ndarray, intrinsics: CameraIntrinsics, T_base_cam: np.ndarray) -> np.ndarray:
    """Depth image [H, W] -> points in the base frame [H, W, 3] (every pixel, valid or not)."""
    h, w = depth_m.shape
    v, u = np.mgrid[0:h, 0:w]
    p_cam = intrinsics.deproject(u, v, depth_m)
    return p_cam @ T_base_cam[:3, :3].T + T_base_cam[:3, 3]


@dataclasses.dataclass(frozen=True)
class Frame:
    """One RGB-D capture."""

    rgb: np.ndarray
    """[H, W, 3] uint8, RGB."""
    depth_m: np.ndarray
    """[H, W] float32 planar depth, m (far plane where nothing was hit)."""


class HeadCamera:
    """Offscreen renderer of the head RGB-D camera (one per model; reuse it, it owns a GL context).

    Collision and site groups are hidden, so the images show what the real camera would.
    """

    def __init__(self, model: mujoco.MjModel, camera: str = C.HEAD_CAMERA, shadows: bool = True):
        """`shadows=False` skips the shadow pass, the costliest part of a frame on llvmpipe (Mesa's CPU GL)."""
        self.model = model
        self.camera = camera
        self.shadows = shadows
        self.camera_id = model.camera(camera).id
        self.intrinsics = CameraIntrinsics.from_model(model, camera)
        try:
            self._renderer = mujoco.Renderer(model, height=self.intrinsics.height, width=self.intrinsics.width)
        except (mujoco.FatalError, ImportError) as err:
            raise RuntimeError(
                f"offscreen rendering failed ({err}). MuJoCo picks its GL backend when it is first "
                f"imported, and MUJOCO_GL was {os.environ.get('MUJOCO_GL')!r}: set MUJOCO_GL=egl in the "
                "environment before anything imports mujoco (Debian needs libegl1 libegl-mesa0 "
                "libgl1-mesa-dri)."
            ) from err
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = 0
        for g in VISIBLE_GEOM_GROUPS:
            self._option.geomgroup[g] = 1
        self._option.sitegroup[:] = 0

    def capture(self, data: mujoco.MjData) -> Frame:
        """Render RGB and depth at `data`'s current kinematics (call mj_forward first)."""
        r = self._renderer
        r.update_scene(data, camera=self.camera_id, scene_option=self._option)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
        r.disable_depth_rendering()
        rgb = r.render()
        r.enable_depth_rendering()
        depth = r.render()
        r.disable_depth_rendering()
        return Frame(rgb=rgb, depth_m=depth)

    def optical_pose_world(self, data: mujoco.MjData) -> np.ndarray:
        """[4, 4] pose of the optical frame in the world, from MuJoCo's rendering camera."""
        T = np.eye(4)
        T[:3, :3] = data.cam_xmat[self.camera_id].reshape(3, 3) @ _MJ_CAM_TO_OPTICAL
        T[:3, 3] = data.cam_xpos[self.camera_id]
        return T

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> HeadCamera:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def camera_pose_in_base(kin, q: np.ndarray) -> np.ndarray:
    """[4, 4] T_base_cam of the optical frame by Pinocchio forward kinematics.

    `kin` is a `pipeline.kinematics.Kinematics`; `q` its configuration (torso and head set).
    """
    return np.asarray(kin.frame_pose(q, C.CAMERA_LINK).homogeneous)


def joint_reading(kin, data: mujoco.MjData) -> np.ndarray:
    """The robot's joint encoders as Pinocchio's q (the joints `kin` models, read by name)."""
    return kin.q_from_mujoco(data)
