"""Geometric verification: robust essential-matrix fit (OpenCV) with each image's intrinsics.

Two estimators, both OpenCV's ``findEssentialMat``: ``paper`` (``cv2.RANSAC``, the settings the
paper used) and ``magsac`` (``cv2.USAC_MAGSAC``, MAGSAC++). ``bench/ransac.py`` measures both on
correspondences with known inliers; ``docs/matching.md`` says why the default is what it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vpr_mcap.choices import RansacMethod
from vpr_mcap.config import choose


@dataclass(frozen=True)
class Estimator:
    """An OpenCV robust-estimation flag and its iteration cap."""

    flag: int
    max_iters: int


RANSAC_METHODS: dict[RansacMethod, Estimator] = {
    # findEssentialMat's own defaults (1000 iterations), as the paper ran it
    RansacMethod.PAPER: Estimator(cv2.RANSAC, 1000),
    # MAGSAC++ stops by its confidence long before 10000 iterations unless outliers dominate
    RansacMethod.MAGSAC: Estimator(cv2.USAC_MAGSAC, 10000),
}
DEFAULT_RANSAC = RansacMethod.MAGSAC


def normalise_points(pts: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N,2) pixel xy -> (N,2) normalised image coordinates K^-1 [x y 1]."""
    K = np.asarray(K, dtype=np.float64)
    homogeneous = np.column_stack([np.asarray(pts, dtype=np.float64), np.ones(len(pts))])
    rays = homogeneous @ np.linalg.inv(K).T
    return rays[:, :2] / rays[:, 2:3]


def ransac_method(name: str) -> Estimator:
    """The estimator registered as ``name``; an unknown name is a ValueError listing the choices."""
    return RANSAC_METHODS[choose(RansacMethod, name)]


def essential_inliers(
    pts_a: np.ndarray,
    pts_b: np.ndarray,
    K_a: np.ndarray,
    K_b: np.ndarray,
    threshold_px: float = 1.0,
    confidence: float = 0.999,
    method: str = DEFAULT_RANSAC,
) -> np.ndarray:
    """Boolean inlier mask (N,) of the essential matrix that ``method`` fits to the matches.

    The two images may have different intrinsics (e.g. different crops): points are normalised
    first and the pixel threshold is divided by the mean focal length (what ``findEssentialMat``
    does itself with one K). Fewer than 5 matches cannot fix an essential matrix, so none is an
    inlier. Zero motion (two crops of one frame) is degenerate for the essential matrix, which
    OpenCV either cannot fit or fits with any translation; so the identity is a candidate too,
    and the mask is the larger of its support (matches within the threshold of not moving, if at
    least 5) and the fitted matrix's; if OpenCV cannot fit at all, the identity's support.
    """
    estimator = ransac_method(method)
    n = len(pts_a)
    if n != len(pts_b):
        raise ValueError(f"{n} points in image a but {len(pts_b)} in image b")
    if n < 5:
        return np.zeros(n, dtype=bool)
    na, nb = normalise_points(pts_a, K_a), normalise_points(pts_b, K_b)
    focal = float(np.mean([K_a[0][0], K_a[1][1], K_b[0][0], K_b[1][1]]))
    still = np.linalg.norm(na - nb, axis=1) * focal <= threshold_px
    try:
        E, mask = cv2.findEssentialMat(
            na, nb, np.eye(3), method=estimator.flag, prob=confidence, threshold=threshold_px / focal,
            maxIters=estimator.max_iters,
        )
    except cv2.error:  # every sample degenerate: nothing but the identity explains the matches
        return still
    fitted = np.zeros(n, dtype=bool) if E is None or mask is None else mask.reshape(-1).astype(bool)
    return still if still.sum() >= 5 and still.sum() > fitted.sum() else fitted
