"""Finding the bottle's region of interest (paper Fig. 5, first box) and the perception errors.

The paper detects the bottle with YOLO. Here the default `DepthDetector` needs no downloaded
weights: it fits the table plane to the depth image (RANSAC), keeps what stands on it, and
picks the bottle-sized blob. `YoloDetector` runs an ultralytics model when the user gives a
weights file. Both satisfy `BottleDetector`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Protocol

import cv2
import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.pipeline.camera import CameraIntrinsics, depth_to_points


class PerceptionError(RuntimeError):
    """The camera view does not give trustworthy bottle positions."""


class NoBottleError(PerceptionError):
    """No (whole) bottle was found in the camera view."""


class NoContrastError(PerceptionError):
    """Body and cap colours cannot be told apart, so the cap cannot be segmented."""


@dataclasses.dataclass(frozen=True)
class Box:
    """Axis-aligned pixel box, half-open: columns [x0, x1), rows [y0, y1)."""

    x0: int
    y0: int
    x1: int
    y1: int

    @classmethod
    def from_mask(cls, mask: np.ndarray) -> Box:
        rows, cols = np.nonzero(mask)
        if rows.size == 0:
            raise ValueError("empty mask has no bounding box")
        return cls(int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1)

    @property
    def width(self) -> int:
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        return self.y1 - self.y0

    @property
    def centre(self) -> tuple[float, float]:
        """(u, v) of the box centre, px."""
        return ((self.x0 + self.x1 - 1) / 2.0, (self.y0 + self.y1 - 1) / 2.0)

    @property
    def slices(self) -> tuple[slice, slice]:
        """Index an [H, W] image with `image[box.slices]`."""
        return slice(self.y0, self.y1), slice(self.x0, self.x1)

    def mask(self, shape: tuple[int, int]) -> np.ndarray:
        m = np.zeros(shape, bool)
        m[self.slices] = True
        return m

    def grown(self, px: int, shape: tuple[int, int]) -> Box:
        h, w = shape
        return Box(max(self.x0 - px, 0), max(self.y0 - px, 0), min(self.x1 + px, w), min(self.y1 + px, h))


@dataclasses.dataclass(frozen=True)
class TableConfig:
    """How the table plane is found and what counts as standing on it."""

    ransac_iterations: int = 200
    """Plane hypotheses tried."""
    ransac_sample: int = 4000
    """Valid pixels sampled to score the hypotheses."""
    inlier_tol_m: float = 0.004
    """Distance to the plane within which a point belongs to the table."""
    max_tilt_deg: float = 15.0
    """Largest angle between the table normal and the base z axis."""
    min_height_m: float = 0.008
    """Points higher than this above the table are object points."""
    max_height_m: float = 0.5
    """Points higher than this above the table are ignored (not on the table)."""
    seed: int = 0
    """RANSAC's random seed (the result is deterministic)."""


@dataclasses.dataclass(frozen=True)
class TableScene:
    """The depth image seen as a table top with objects standing on it."""

    points_base: np.ndarray
    """[H, W, 3] every pixel's point in the base frame, m."""
    valid: np.ndarray
    """[H, W] bool, depth within the sensor's range."""
    plane: np.ndarray
    """[4] table plane (n, d) with n . p + d = 0, |n| = 1, n pointing up (base frame)."""
    height_m: np.ndarray
    """[H, W] height above the table plane, m (NaN where not valid)."""
    objects: np.ndarray
    """[H, W] bool, valid points standing on the table (between min and max height)."""

    def table_z_at(self, xy: np.ndarray) -> float:
        """Base-frame z of the table plane below the point xy [2]."""
        n, d = self.plane[:3], self.plane[3]
        return float(-(d + n[0] * xy[0] + n[1] * xy[1]) / n[2])


def fit_table(depth_m: np.ndarray, intrinsics: CameraIntrinsics, T_base_cam: np.ndarray,
              cfg: TableConfig = TableConfig()) -> TableScene:
    """RANSAC the dominant near-horizontal plane and split the view into table and objects.

    Raises NoBottleError when no table plane is in view.
    """
    points = depth_to_points(depth_m, intrinsics, T_base_cam)
    valid = np.isfinite(depth_m) & (depth_m > C.CAMERA_NEAR_M) & (depth_m < C.CAMERA_FAR_M)
    flat = points[valid]
    if flat.shape[0] < 100:
        raise NoBottleError(
            "no bottle found in the camera view: the depth image has almost nothing within "
            f"{C.CAMERA_NEAR_M}-{C.CAMERA_FAR_M} m; point the head at the table."
        )
    rng = np.random.default_rng(cfg.seed)
    sample = flat[rng.choice(flat.shape[0], min(cfg.ransac_sample, flat.shape[0]), replace=False)]
    tri = sample[rng.integers(0, sample.shape[0], size=(cfg.ransac_iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-9
    normals[ok] /= norms[ok, None]
    normals *= np.where(normals[:, 2:3] < 0, -1.0, 1.0)  # point up
    ok &= normals[:, 2] > math.cos(math.radians(cfg.max_tilt_deg))
    if not ok.any():
        raise NoBottleError("no bottle found in the camera view: no horizontal table plane is in view.")
    offsets = -np.einsum("ij,ij->i", normals, tri[:, 0])
    dist = np.abs(sample @ normals.T + offsets)  # [sample, hypotheses]
    scores = np.where(ok, (dist < cfg.inlier_tol_m).sum(axis=0), -1)
    best = int(np.argmax(scores))
    # Refine by least squares on every inlier of the best hypothesis, then once more on the
    # inliers of that fit within a third of the tolerance (drops the table's edge and objects' feet).
    n, d = normals[best], offsets[best]
    for tol in (cfg.inlier_tol_m, cfg.inlier_tol_m / 3):
        inl = flat[np.abs(flat @ n + d) < tol]
        if inl.shape[0] < 3:
            break
        centroid = inl.mean(axis=0)
        centred = inl - centroid
        n = np.linalg.eigh(centred.T @ centred)[1][:, 0]  # least-variance direction
        n = n if n[2] > 0 else -n
        d = -n @ centroid
    plane = np.array([*n, d])
    height = np.where(valid, points @ n + plane[3], np.nan)
    with np.errstate(invalid="ignore"):
        objects = valid & (height > cfg.min_height_m) & (height < cfg.max_height_m)
    return TableScene(points_base=points, valid=valid, plane=plane, height_m=height, objects=objects)


class BottleDetector(Protocol):
    """Finds the bottle (body and cap) in one RGB-D frame."""

    def detect(self, rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
               T_base_cam: np.ndarray) -> Box:
        """ROI around the whole bottle; raises NoBottleError when there is none."""
        ...


@dataclasses.dataclass(frozen=True)
class DepthDetector:
    """Bottle ROI from depth alone: table plane removed, bottle-sized blob kept."""

    table: TableConfig = TableConfig()
    """Table plane fit."""
    min_area_px: int = 150
    """Smaller blobs are noise."""
    height_range_m: tuple[float, float] = (0.08, 0.40)
    """Top of a bottle above the table."""
    width_range_m: tuple[float, float] = (0.03, 0.20)
    """Horizontal extent of its visible surface (diagonal of its xy bounding box)."""
    border_px: int = 2
    """A blob this close to the image edge is cut off by it (the bottle is not wholly in view)."""

    def detect(self, rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
               T_base_cam: np.ndarray) -> Box:
        return self.detect_in(fit_table(depth_m, intrinsics, T_base_cam, self.table))

    def detect_in(self, scene: TableScene) -> Box:
        mask = cv2.morphologyEx(scene.objects.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        h, w = mask.shape
        seen, best, best_area = [], None, 0
        for i in range(1, n):
            x, y, bw, bh, area = (int(v) for v in stats[i])
            if area < self.min_area_px:
                continue
            blob = labels == i
            top_m = float(np.nanpercentile(scene.height_m[blob], 98))
            xy = scene.points_base[blob][:, :2]
            width_m = float(np.linalg.norm(np.percentile(xy, 98, axis=0) - np.percentile(xy, 2, axis=0)))
            seen.append(f"{area} px, {top_m:.2f} m tall, {width_m:.2f} m wide")
            if not (self.height_range_m[0] <= top_m <= self.height_range_m[1]
                    and self.width_range_m[0] <= width_m <= self.width_range_m[1]):
                continue
            b = self.border_px
            if x < b or y < b or x + bw > w - b or y + bh > h - b:
                seen[-1] += " (cut off by the image edge)"
                continue
            if area > best_area:
                best, best_area = Box(x, y, x + bw, y + bh), area
        if best is None:
            what = "; ".join(seen) if seen else "nothing stands on the table"
            raise NoBottleError(
                "no bottle found in the camera view: expected an object "
                f"{self.height_range_m[0]}-{self.height_range_m[1]} m tall and "
                f"{self.width_range_m[0]}-{self.width_range_m[1]} m wide standing on the table, "
                f"wholly in the image; saw: {what}."
            )
        return best


class YoloDetector:
    """Ultralytics YOLO (the paper's detector); used only when a weights file is given.

    Keeps the highest-confidence detection of `class_name` (COCO's "bottle" by default).
    """

    def __init__(self, weights_path: str, class_name: str = "bottle", min_confidence: float = 0.25):
        try:
            from ultralytics import YOLO  # lazy: an optional dependency
        except ImportError as err:
            raise ImportError(
                "YoloDetector needs the `ultralytics` package, which is not installed: "
                "`pip install ultralytics`, or use the default DepthDetector (no weights needed)."
            ) from err
        self._model = YOLO(weights_path)
        names = self._model.names
        ids = [k for k, v in names.items() if v == class_name]
        if not ids:
            raise ValueError(f"weights {weights_path!r} have no class {class_name!r}; "
                             f"they have {sorted(names.values())}")
        self._class_id = ids[0]
        self.min_confidence = min_confidence

    def detect(self, rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
               T_base_cam: np.ndarray) -> Box:
        bgr = np.ascontiguousarray(rgb[:, :, ::-1])  # ultralytics takes numpy images as BGR
        result = self._model.predict(bgr, verbose=False)[0]
        boxes = result.boxes
        keep = [(float(c), xyxy) for c, k, xyxy in zip(boxes.conf, boxes.cls, boxes.xyxy, strict=True)
                if int(k) == self._class_id and float(c) >= self.min_confidence]
        if not keep:
            raise NoBottleError(f"no bottle found in the camera view: YOLO saw no "
                                f"{self._model.names[self._class_id]!r} with confidence >= {self.min_confidence}.")
        _, xyxy = max(keep, key=lambda t: t[0])
        x0, y0, x1, y1 = (float(v) for v in xyxy)
        h, w = rgb.shape[:2]
        return Box(max(int(x0), 0), max(int(y0), 0), min(int(math.ceil(x1)), w), min(int(math.ceil(y1)), h))
