"""Watershed split of the bottle's ROI into body and cap (paper Fig. 5, second box).

The paper seeds OpenCV's watershed at the ROI centroid and relies on the colour contrast
between body and cap. Rendered (and real) cylinders are shaded: the lit top of the body and
its dark side differ more than body and cap do, so seeded at the centroid alone (or with the
cap's top) the watershed gave the cap's shaded side to the body, or the body's lit shoulder to
the cap. Here depth supplies a seed for each surface (`surface_regions`), the watershed on the
colour image assigns what lies between them (neck, creases, rims), and the colour contrast the
method assumes is checked explicitly, on like surfaces, before any of it is trusted.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.pipeline.detection import Box, NoBottleError, NoContrastError, PerceptionError, TableScene

_BG, _BODY, _CAP = 1, 2, 3  # watershed marker labels


@dataclasses.dataclass(frozen=True)
class SegmentConfig:
    """Watershed seeds and the colour-contrast check."""

    window_margin_px: int = 8
    """Segmentation works in the ROI grown by this much."""
    body_seed_frac: float = 0.15
    """Radius of the body seed disk at the ROI centroid, as a fraction of the ROI width."""
    cap_seed_band_m: float = 0.004
    """Horizontal points within this of the highest one are the cap's top face."""
    cap_min_height_m: float = 0.008
    """Horizontal points more than this below the cap's top are the body's top face."""
    cap_height_m: float = C.CAP_HEIGHT_M
    """Height of the cap's cylinder: vertical surfaces this far below its top are its side."""
    horizontal_min_up: float = 0.97
    """|n_z| above which a surface counts as horizontal."""
    vertical_max_up: float = 0.1
    """|n_z| below which a surface counts as vertical."""
    max_step_m: float = 0.01
    """Neighbour-to-neighbour 3D step beyond which a pixel sits on a depth edge (no normal)."""
    min_contrast: float = 10.0
    """Smallest CIELAB colour difference (Delta E 1976) between body and cap on like surfaces.
    Same-coloured parts of the scene differ by under 4; red on dark red (0.9 vs 0.6 albedo) by about 18."""
    min_compare_px: int = 20
    """Fewest pixels per surface for a colour comparison."""
    min_part_px: int = 30
    """Fewest pixels a segmented part (body or cap) may have."""


def _largest_component(mask: np.ndarray) -> np.ndarray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros_like(mask, bool)
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def _disk(radius_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))


def _lab(rgb_pixels: np.ndarray) -> np.ndarray:
    """[N, 3] uint8 RGB -> [N, 3] CIELAB (L 0..100)."""
    px = (rgb_pixels.reshape(-1, 1, 3).astype(np.float32)) / 255.0
    return cv2.cvtColor(px, cv2.COLOR_RGB2Lab).reshape(-1, 3)


@dataclasses.dataclass(frozen=True)
class Segmentation:
    """Watershed result and the depth-derived regions that seeded it ([H, W] bool each)."""

    body: np.ndarray
    """Body mask (watershed label of the body seeds)."""
    cap: np.ndarray
    """Cap mask."""
    contrast: float
    """CIELAB Delta E between body and cap, compared on like surfaces."""
    up: np.ndarray
    """[H, W] |n_z| of the surface normal (base frame) from depth."""
    inner: np.ndarray
    """[H, W] bool, silhouette pixels off depth edges (their points and normals are sound)."""


def surface_regions(points: np.ndarray, height_m: np.ndarray, silhouette: np.ndarray,
                    cfg: SegmentConfig) -> dict[str, np.ndarray]:
    """Depth-only regions of the bottle's silhouette ([h, w] arrays of an image window).

    `up`: |n_z| of the surface normal (central differences of the base-frame points);
    `inner`: silhouette pixels off depth edges; `cap_top`: the highest horizontal plateau;
    `body_top`: horizontal surfaces more than `cap_min_height_m` lower (the body's shoulder
    around the cap); `cap_side`: vertical surfaces within the cap's height below its top.
    """
    du = np.zeros_like(points)
    dv = np.zeros_like(points)
    du[:, 1:-1] = points[:, 2:] - points[:, :-2]
    dv[1:-1] = points[2:] - points[:-2]
    normal = np.cross(du, dv)
    with np.errstate(invalid="ignore", divide="ignore"):
        up = np.nan_to_num(np.abs(normal[..., 2]) / np.linalg.norm(normal, axis=-1))
    smooth = (np.linalg.norm(du, axis=-1) < cfg.max_step_m) & (np.linalg.norm(dv, axis=-1) < cfg.max_step_m)
    inner = cv2.erode(silhouette.astype(np.uint8), _disk(1)).astype(bool) & smooth
    height = np.where(inner, height_m, -np.inf)
    top_m = float(np.percentile(height_m[inner], 99.5)) if inner.any() else 0.0
    horizontal = inner & (up > cfg.horizontal_min_up)
    vertical = inner & (up < cfg.vertical_max_up)
    return {
        "up": up,
        "inner": inner,
        "cap_top": horizontal & (height > top_m - cfg.cap_seed_band_m),
        "body_top": horizontal & (height < top_m - cfg.cap_min_height_m) & (height > 0.5 * top_m),
        "cap_side": vertical & (height > top_m - cfg.cap_height_m + 0.003) & (height < top_m - 0.003),
    }


def _colour_difference(rgb: np.ndarray, a: np.ndarray, b: np.ndarray, min_px: int) -> float | None:
    if a.sum() < min_px or b.sum() < min_px:
        return None
    return float(np.linalg.norm(np.median(_lab(rgb[a]), axis=0) - np.median(_lab(rgb[b]), axis=0)))


def _centroid_disk(silhouette: np.ndarray, inner: np.ndarray, radius_px: int) -> np.ndarray:
    """Disk of `inner` pixels at the silhouette's centroid (the paper's watershed seed)."""
    v, u = np.nonzero(silhouette)
    uc, vc = u.mean(), v.mean()
    if not inner[int(round(vc)), int(round(uc))]:  # odd silhouette: take its nearest inner pixel
        iv, iu = np.nonzero(inner)
        k = int(np.argmin((iu - uc) ** 2 + (iv - vc) ** 2))
        uc, vc = float(iu[k]), float(iv[k])
    disk = np.zeros(silhouette.shape, np.uint8)
    cv2.circle(disk, (int(round(uc)), int(round(vc))), max(2, radius_px), 1, thickness=-1)
    return disk.astype(bool) & inner


def _claim_leftovers(body: np.ndarray, cap: np.ndarray, silhouette: np.ndarray, max_px: int = 30
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Give silhouette pixels the watershed left to the background (or to its -1 borders) to
    the nearer part, growing both a pixel at a time. Depth already says they are bottle."""
    body, cap = body.copy(), cap.copy()
    rest = silhouette & ~(body | cap)
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(max_px):
        if not rest.any():
            break
        grow_body = cv2.dilate(body.astype(np.uint8), kernel).astype(bool) & rest
        grow_cap = cv2.dilate(cap.astype(np.uint8), kernel).astype(bool) & rest & ~grow_body
        body |= grow_body
        cap |= grow_cap
        rest &= ~(grow_body | grow_cap)
    return body, cap


def segment(rgb: np.ndarray, scene: TableScene, roi: Box, cfg: SegmentConfig = SegmentConfig()
            ) -> Segmentation:
    """Watershed split of the ROI into body and cap masks.

    Markers: background = outside the bottle's depth silhouette (table, floor, beyond the ROI);
    body = a disk at the ROI centroid plus the body's top face; cap = the cap's top face and
    side (from depth, `surface_regions`). The watershed on the colour image gives the pixels
    between the seeds to the part they match in colour.

    Contrast is measured between like surfaces (top face with top face, side with side), so
    shading does not pass for colour. Raises NoContrastError when it is below `min_contrast`.
    Works in a window around the ROI; the masks it returns are full-size.
    """
    shape = rgb.shape[:2]
    win = roi.grown(cfg.window_margin_px, shape)
    sl = win.slices
    obj = _largest_component(scene.objects[sl])
    if obj.sum() < 2 * cfg.min_part_px:
        raise NoBottleError(f"no bottle found in the camera view: the ROI {roi} holds only "
                            f"{int(obj.sum())} pixels standing on the table.")
    rgb_w = np.ascontiguousarray(rgb[sl])
    regions = surface_regions(scene.points_base[sl], scene.height_m[sl], obj, cfg)
    cap_top, body_top, cap_side = regions["cap_top"], regions["body_top"], regions["cap_side"]
    body_side = _centroid_disk(obj, regions["inner"], int(round(cfg.body_seed_frac * roi.width))) & ~cap_top
    if cap_top.sum() < 3 or body_side.sum() < 3:
        raise NoBottleError("no bottle found in the camera view: the object in the ROI shows no "
                            "cap-like top face above a body.")

    diffs = [d for d in (_colour_difference(rgb_w, cap_top, body_top, cfg.min_compare_px),
                         _colour_difference(rgb_w, cap_side, body_side, cfg.min_compare_px))
             if d is not None]
    if not diffs:
        raise PerceptionError("cannot compare body and cap colours: neither both top faces nor both "
                              "sides are visible; look at the bottle from above, as from the home pose.")
    contrast = max(diffs)
    if contrast < cfg.min_contrast:
        raise NoContrastError(
            f"body and cap colours cannot be told apart: their CIELAB difference is {contrast:.1f} "
            f"(< {cfg.min_contrast}) on like surfaces. The cap is segmented by colour, so it must "
            "contrast with the bottle body (e.g. a red cap on a clear-blue bottle)."
        )
    markers = np.zeros(obj.shape, np.int32)
    markers[~obj] = _BG
    markers[body_side | body_top] = _BODY
    markers[cap_top | cap_side] = _CAP
    labels = cv2.watershed(rgb_w, markers)
    body_w, cap_w = _claim_leftovers((labels == _BODY) & obj, (labels == _CAP) & obj, obj)

    def full(a: np.ndarray) -> np.ndarray:
        out = np.zeros(shape, a.dtype)
        out[sl] = a
        return out

    body, cap = full(body_w), full(cap_w)
    for name, m in (("body", body), ("cap", cap)):
        if m.sum() < cfg.min_part_px:
            raise PerceptionError(f"the watershed left the {name} only {int(m.sum())} px "
                                  f"(expected >= {cfg.min_part_px}); is the bottle partly hidden?")
    return Segmentation(body=body, cap=cap, contrast=contrast, up=full(regions["up"]),
                        inner=full(regions["inner"]))
