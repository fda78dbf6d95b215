"""Geometric verification: RANSAC on the essential matrix (OpenCV) with each image's intrinsics."""

from __future__ import annotations

import cv2
import numpy as np


def normalise_points(pts: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N,2) pixel xy -> (N,2) normalised image coordinates K^-1 [x y 1]."""
    K = np.asarray(K, dtype=np.float64)
    homogeneous = np.column_stack([np.asarray(pts, dtype=np.float64), np.ones(len(pts))])
    rays = homogeneous @ np.linalg.inv(K).T
    return rays[:, :2] / rays[:, 2:3]


def essential_inliers(
    pts_a: np.ndarray,
    pts_b: np.ndarray,
    K_a: np.ndarray,
    K_b: np.ndarray,
    threshold_px: float = 1.0,
    confidence: float = 0.999,
) -> np.ndarray:
    """Boolean inlier mask (N,) of the essential matrix that RANSAC fits to the matches.

    The two images may have different intrinsics (e.g. different crops): points are normalised
    first and the pixel threshold is divided by the mean focal length. Fewer than 5 matches
    cannot fix an essential matrix, so none is an inlier. Exactly zero motion (identical
    normalised points) is degenerate for OpenCV; then matches that agree with it are inliers.
    """
    n = len(pts_a)
    if n != len(pts_b):
        raise ValueError(f"{n} points in image a but {len(pts_b)} in image b")
    if n < 5:
        return np.zeros(n, dtype=bool)
    na, nb = normalise_points(pts_a, K_a), normalise_points(pts_b, K_b)
    focal = np.mean([K_a[0][0], K_a[1][1], K_b[0][0], K_b[1][1]])
    try:
        E, mask = cv2.findEssentialMat(
            na, nb, np.eye(3), method=cv2.RANSAC, prob=confidence, threshold=threshold_px / focal
        )
    except cv2.error:
        # The 5-point solver fails when every sample is exactly degenerate; the usual cause is zero
        # motion (the same view, e.g. two crops of one frame), so keep the matches consistent with it.
        return np.linalg.norm(na - nb, axis=1) * focal <= threshold_px
    if E is None or mask is None:
        return np.zeros(n, dtype=bool)
    return mask.reshape(-1).astype(bool)
