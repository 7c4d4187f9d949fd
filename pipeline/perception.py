"""Stage 1 of the full task, "obtain positions" (paper section 2.3.1, Fig. 5).

RGB-D frame of the head camera -> table plane and bottle ROI (`detection`) -> watershed split
of the ROI into body and cap, seeded at the ROI centroid (`segmentation`) -> body and cap
centres in the robot base frame, through Pinocchio's forward kinematics of the head.

Centres, not surfaces: depth sees the front of each cylinder, so a centroid pixel deprojected
with its depth lies about one radius in front of the axis (32 mm for the body). Instead, each
part's visible points (base frame, off depth edges) are fitted as an upright cylinder of known
radius (`assets.constants`), telling side from top by the surface normal from depth:

- body: axis xy = least-squares circle of radius `BOTTLE_RADIUS_M` through its side points;
  z = midway between the table plane below it (it stands on the table) and its top face;
- cap: axis xy = the same fit with `CAP_RADIUS_M` (its top face's centroid where too little
  side is visible); z = its top face less half `CAP_HEIGHT_M`.

Entry points: `obtain_positions(model, data, camera, kin)` on the simulated robot, or
`locate_bottle(rgb, depth, intrinsics, T_base_cam)` on any RGB-D frame.
"""

from __future__ import annotations

import dataclasses
import time

import cv2
import mujoco
import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.pipeline import camera as cam
from bottlefarm.pipeline.detection import (  # noqa: F401  (re-exported: the stage's public API)
    BottleDetector,
    Box,
    DepthDetector,
    NoBottleError,
    NoContrastError,
    PerceptionError,
    TableConfig,
    TableScene,
    YoloDetector,
    fit_table,
)
from bottlefarm.pipeline.segmentation import Segmentation, SegmentConfig, segment  # noqa: F401


@dataclasses.dataclass(frozen=True)
class PerceptionConfig:
    """Settings of the stage."""

    table: TableConfig = TableConfig()
    """Table plane fit (shared with the default detector)."""
    segment: SegmentConfig = SegmentConfig()
    """Watershed seeds and the colour-contrast check."""
    body_radius_m: float = C.BOTTLE_RADIUS_M
    """Radius of the bottle body's cylinder."""
    cap_radius_m: float = C.CAP_RADIUS_M
    """Radius of the cap's cylinder (its height is `segment.cap_height_m`)."""


@dataclasses.dataclass(frozen=True)
class Positions:
    """What "obtain positions" hands to the grasping stages (and to the logger)."""

    bottle_body_xyz: np.ndarray
    """[3] centre of the bottle body in the base frame, m."""
    cap_xyz: np.ndarray
    """[3] centre of the cap in the base frame, m."""
    roi: Box
    """The detector's box around the whole bottle."""
    body_box: Box
    """Bounding box of the body mask."""
    cap_box: Box
    """Bounding box of the cap mask (the ROI's part above the body mask)."""
    body_mask: np.ndarray
    """[H, W] bool, watershed region of the body."""
    cap_mask: np.ndarray
    """[H, W] bool, watershed region of the cap."""
    body_centroid_px: np.ndarray
    """[2] (u, v) centroid of the body mask."""
    cap_centroid_px: np.ndarray
    """[2] (u, v) centroid of the cap mask."""
    rgb: np.ndarray
    """[H, W, 3] uint8 image the positions came from."""
    depth_m: np.ndarray
    """[H, W] float32 planar depth, m."""
    T_base_cam: np.ndarray
    """[4, 4] optical-frame pose in the base frame at capture."""
    table_plane: np.ndarray
    """[4] (n, d) of the table plane in the base frame."""
    contrast: float
    """CIELAB Delta E between body and cap (like surfaces)."""
    timings_s: dict[str, float]
    """Wall time of each step (render, detect, segment, locate), s."""


def fit_circle_fixed_radius(xy: np.ndarray, radius_m: float, init: np.ndarray, iterations: int = 20) -> np.ndarray:
    """Centre [2] of the circle of known radius nearest (least squares) to the points [N, 2].

    Gauss-Newton on r_i = |p_i - c| - R, started at `init` (which must lie on the points'
    concave side: behind the visible arc).
    """
    c = np.asarray(init, float).copy()
    for _ in range(iterations):
        d = c - xy
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
        J = d / dist[:, None]
        step = np.linalg.lstsq(J, -(dist - radius_m), rcond=None)[0]
        c += step
        if np.linalg.norm(step) < 1e-7:
            break
    return c


def _axis_xy(side_xy: np.ndarray, radius_m: float, cam_xy: np.ndarray, fallback_xy: np.ndarray,
             min_side: int = 20) -> np.ndarray:
    """Cylinder axis xy from its visible side points [N, 2]; `fallback_xy` where too few."""
    if side_xy.shape[0] < min_side:
        return fallback_xy
    mean = side_xy.mean(axis=0)
    away = mean - cam_xy
    away /= max(np.linalg.norm(away), 1e-9)
    return fit_circle_fixed_radius(side_xy, radius_m, mean + 0.5 * radius_m * away)


def locate_body(points: np.ndarray, up: np.ndarray, scene: TableScene, cam_xy: np.ndarray,
                cfg: PerceptionConfig = PerceptionConfig()) -> np.ndarray:
    """Body centre [3] (base frame) from its visible points [N, 3] and their |n_z| [N]."""
    z = points[:, 2]
    z_table = scene.table_z_at(np.median(points[:, :2], axis=0))
    side = (up < cfg.segment.vertical_max_up) & (z > z_table + 0.005)
    top = (up > cfg.segment.horizontal_min_up) & (z > z_table + 0.02)
    xy = _axis_xy(points[side, :2], cfg.body_radius_m, cam_xy, np.median(points[:, :2], axis=0))
    z_table = scene.table_z_at(xy)
    z_top = float(np.median(z[top])) if top.sum() >= 10 else float(np.percentile(z[side], 99))
    return np.array([xy[0], xy[1], 0.5 * (z_table + z_top)])


def locate_cap(points: np.ndarray, up: np.ndarray, cam_xy: np.ndarray,
               cfg: PerceptionConfig = PerceptionConfig()) -> np.ndarray:
    """Cap centre [3] (base frame) from its visible points [N, 3] and their |n_z| [N]."""
    z = points[:, 2]
    top = up > cfg.segment.horizontal_min_up
    if top.sum() < 10:
        raise PerceptionError("the cap's top face is not visible: look at the bottle from above.")
    z_top = float(np.median(z[top]))
    top_xy = points[top, :2].mean(axis=0)
    side = (up < cfg.segment.vertical_max_up) & (z < z_top - 0.002) & (z > z_top - cfg.segment.cap_height_m + 0.002)
    xy = _axis_xy(points[side, :2], cfg.cap_radius_m, cam_xy, top_xy)
    return np.array([xy[0], xy[1], z_top - 0.5 * cfg.segment.cap_height_m])


def locate_bottle(rgb: np.ndarray, depth_m: np.ndarray, intrinsics: cam.CameraIntrinsics,
                  T_base_cam: np.ndarray, detector: BottleDetector | None = None,
                  cfg: PerceptionConfig = PerceptionConfig()) -> Positions:
    """Fig. 5 on one RGB-D frame: ROI, watershed, body and cap centres in the base frame.

    Raises NoBottleError (no whole bottle in view) or NoContrastError (body and cap look alike).
    """
    detector = detector if detector is not None else DepthDetector(table=cfg.table)
    t0 = time.perf_counter()
    scene = fit_table(depth_m, intrinsics, T_base_cam, cfg.table)
    # A detector that works from the fitted table (DepthDetector) reuses it.
    detect_in = getattr(detector, "detect_in", None)
    roi = detect_in(scene) if detect_in is not None else detector.detect(rgb, depth_m, intrinsics, T_base_cam)
    t1 = time.perf_counter()
    seg = segment(rgb, scene, roi, cfg.segment)
    body, cap = seg.body, seg.cap
    t2 = time.perf_counter()
    cam_xy = T_base_cam[:2, 3]
    inner = lambda m: cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & seg.inner  # noqa: E731
    b, c = inner(body), inner(cap)
    body_xyz = locate_body(scene.points_base[b], seg.up[b], scene, cam_xy, cfg)
    cap_xyz = locate_cap(scene.points_base[c], seg.up[c], cam_xy, cfg)
    t3 = time.perf_counter()
    centroid = lambda m: np.array([np.nonzero(m)[1].mean(), np.nonzero(m)[0].mean()])  # noqa: E731
    return Positions(
        bottle_body_xyz=body_xyz, cap_xyz=cap_xyz, roi=roi,
        body_box=Box.from_mask(body), cap_box=Box.from_mask(cap), body_mask=body, cap_mask=cap,
        body_centroid_px=centroid(body), cap_centroid_px=centroid(cap),
        rgb=rgb, depth_m=depth_m, T_base_cam=T_base_cam, table_plane=scene.plane, contrast=seg.contrast,
        timings_s={"detect": t1 - t0, "segment": t2 - t1, "locate": t3 - t2},
    )


def obtain_positions(model: mujoco.MjModel, data: mujoco.MjData, camera: cam.HeadCamera, kin,
                     detector: BottleDetector | None = None, cfg: PerceptionConfig = PerceptionConfig()
                     ) -> Positions:
    """The stage on the simulated robot: render the head camera, read the joints, locate.

    `kin` is `pipeline.kinematics.load()`; the camera pose comes from its forward kinematics
    of `xtion_rgb_optical_frame` at the joint reading (as on the real robot), not from MuJoCo.
    """
    t0 = time.perf_counter()
    frame = camera.capture(data)
    t1 = time.perf_counter()
    T_base_cam = cam.camera_pose_in_base(kin, cam.joint_reading(kin, data))
    out = locate_bottle(frame.rgb, frame.depth_m, camera.intrinsics, T_base_cam, detector, cfg)
    timings = {"render": t1 - t0, **out.timings_s, "total": time.perf_counter() - t0}
    return dataclasses.replace(out, timings_s=timings)
