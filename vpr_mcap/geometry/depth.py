"""3-D points for image keypoints from a projected LiDAR submap: the multi-scale box search of method.md.

For each keypoint, square boxes of side 3, 5, ..., 51 px centred on it grow until one holds a pixel with
depth. The smallest such box follows from the chessboard (L-inf) distance transform of the depth mask,
and every box larger than 3 px then holds its points on its border ring only (the box two pixels
smaller was empty), so the search costs one distance transform plus a gather of one ring per keypoint.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from enum import IntEnum

import cv2
import numpy as np

from vpr_mcap.config import ConfigError, check, setting
from vpr_mcap.geometry.projection import DepthImage, Lens, zbuffer_project
from vpr_mcap.geometry.se3 import transform_points


class DepthReason(IntEnum):
    """Why a keypoint did or did not get a 3-D point."""

    FOUND = 0
    NO_DEPTH = 1  # no pixel with depth in the largest box (or the keypoint is outside the image)
    BOX_TOO_WIDE = 2  # the box spans more than x_max_m / y_max_m at its depth
    DEPTH_SPREAD = 3  # the depths found spread more than max_depth_std_m


FOUND, NO_DEPTH, BOX_TOO_WIDE, DEPTH_SPREAD = (int(r) for r in DepthReason)


def odd(value: int) -> None:
    """A box side: odd, so the box has a centre pixel."""
    if value % 2 == 0:
        raise ValueError(f"must be odd, not {value}")


@dataclass
class DepthConfig:
    """Box search parameters (method.md, section 3)."""

    min_side_px: int = setting(3, ge=1, check=odd)  # smallest box side
    max_side_px: int = setting(51, ge=1, le=1001, check=odd)  # largest box side; sides grow in steps of 2
    x_max_m: float = setting(0.2, gt=0)  # largest metric width of the box at its depth: d * side / f_x
    y_max_m: float = setting(0.2, gt=0)  # largest metric height: d * side / f_y
    max_depth_std_m: float = setting(0.15, ge=0)  # largest standard deviation (ddof 0) of the depths in the box
    min_depth_m: float = setting(0.1, ge=0)  # points nearer than this to the image plane are not projected

    def __post_init__(self) -> None:
        check(self)
        if self.max_side_px < self.min_side_px:
            raise ConfigError("max_side_px", f"must be at least min_side_px ({self.min_side_px}), "
                                             f"not {self.max_side_px}")


def lookup_points(
    submap_camera: np.ndarray,
    K: np.ndarray,
    G_camera_image: np.ndarray,
    image_size: tuple[int, int],
    keypoints: np.ndarray,
    cfg: DepthConfig | None = None,
    lens: Lens | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """3-D points (M, 3) in the camera frame for keypoints (M, 2) ``(u, v)`` px, NaN where none, and a
    :class:`DepthReason` code (M,) int8 per keypoint. ``submap_camera`` is (N, 3) in the camera frame; ``lens``
    the image's distortion (the keypoints are in the image as stored)."""
    cfg = cfg or DepthConfig()
    depth_image = zbuffer_project(submap_camera, K, G_camera_image, image_size, cfg.min_depth_m, lens)
    points_image, reason = lookup_in_depth_image(depth_image, K, keypoints, cfg)
    return transform_points(G_camera_image, points_image), reason


def lookup_in_depth_image(
    depth_image: DepthImage, K: np.ndarray, keypoints: np.ndarray, cfg: DepthConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Box search on an existing projection: points (M, 3) in the *image* frame, NaN where none, and reasons."""
    cfg = cfg or DepthConfig()
    height, width = depth_image.index.shape
    keypoints = np.asarray(keypoints, dtype=float).reshape(-1, 2)
    m = len(keypoints)
    out = np.full((m, 3), np.nan)
    reason = np.full(m, NO_DEPTH, dtype=np.int8)
    if m == 0 or len(depth_image.points) == 0:
        return out, reason
    u = np.rint(keypoints[:, 0]).astype(np.int64)
    v = np.rint(keypoints[:, 1]).astype(np.int64)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    # chessboard distance to the nearest pixel with depth: a box of half-side h holds one iff dist <= h
    empty = (depth_image.index < 0).astype(np.uint8)
    dist = cv2.distanceTransform(empty, cv2.DIST_C, 3)
    half = np.zeros(m, dtype=np.int64)
    half[inside] = np.rint(dist[v[inside], u[inside]]).astype(np.int64)
    min_half, max_half = cfg.min_side_px // 2, cfg.max_side_px // 2
    half = np.maximum(half, min_half)
    searchable = inside & (half <= max_half)
    for h in np.unique(half[searchable]):
        sel = np.flatnonzero(searchable & (half == h))
        mean, code = _box_statistics(depth_image.index, depth_image.points, K, u[sel], v[sel], int(h),
                                     h == min_half, cfg)
        reason[sel] = code
        out[sel[code == FOUND]] = mean[code == FOUND]
    return out, reason


@functools.lru_cache(maxsize=64)
def _box_offsets(h: int, full: bool) -> tuple[np.ndarray, np.ndarray]:
    """Pixel offsets (du, dv) of the whole (2h+1)^2 box, or of its border ring only (interior known empty)."""
    du, dv = np.meshgrid(np.arange(-h, h + 1), np.arange(-h, h + 1))
    du, dv = du.ravel(), dv.ravel()
    if not full:
        ring = np.maximum(np.abs(du), np.abs(dv)) == h
        du, dv = du[ring], dv[ring]
    return du, dv


def _box_statistics(
    index: np.ndarray,
    points: np.ndarray,
    K: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    h: int,
    full: bool,
    cfg: DepthConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean point (n, 3) and reason code (n,) of the boxes of half-side ``h`` around pixels (u, v)."""
    height, width = index.shape
    du, dv = _box_offsets(h, full)
    uu, vv = u[:, None] + du[None, :], v[:, None] + dv[None, :]
    idx = index.ravel().take(np.clip(vv, 0, height - 1) * width + np.clip(uu, 0, width - 1))
    if u.min() < h or v.min() < h or u.max() >= width - h or v.max() >= height - h:
        idx[(uu < 0) | (uu >= width) | (vv < 0) | (vv >= height)] = -1  # box pixels off the image
    box, slot = np.nonzero(idx >= 0)
    found = points[idx[box, slot]]
    n = len(u)
    count = np.bincount(box, minlength=n)
    safe = np.maximum(count, 1)
    mean = np.stack([np.bincount(box, found[:, k], minlength=n) for k in range(3)], axis=1) / safe[:, None]
    d = mean[:, 2]  # the box's representative depth: the mean depth of the points found
    var = np.maximum(np.bincount(box, found[:, 2] ** 2, minlength=n) / safe - d**2, 0.0)
    side = 2 * h + 1
    too_wide = (d * side / K[0, 0] > cfg.x_max_m) | (d * side / K[1, 1] > cfg.y_max_m)
    spread = var > cfg.max_depth_std_m**2
    code = np.where(count == 0, NO_DEPTH, np.where(too_wide, BOX_TOO_WIDE, np.where(spread, DEPTH_SPREAD, FOUND)))
    return mean, code
