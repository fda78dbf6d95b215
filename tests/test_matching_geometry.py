"""Crop/resize keep intrinsics right; RANSAC on the essential matrix keeps true matches only."""

from __future__ import annotations

import numpy as np
import pytest

from vpr_mcap.matching.preprocess import (
    bonnet_rows_for,
    crop,
    crop_bottom,
    default_bonnet_rows,
    prepare,
    resize,
)
from vpr_mcap.matching.ransac import RANSAC_METHODS, essential_inliers

K = np.array([[983.044, 0, 643.646], [0, 983.044, 493.378], [0, 0, 1]])


def project(K: np.ndarray, X: np.ndarray) -> np.ndarray:
    x = X @ K.T
    return x[:, :2] / x[:, 2:]


def blob_image(h: int, w: int, centre: np.ndarray, half: int = 8) -> np.ndarray:
    """A white square of side 2*half whose centre is the (integer + 0.5) pixel position ``centre``."""
    img = np.zeros((h, w, 3), dtype=np.uint8)
    x0, y0 = (np.floor(centre) - half + 1).astype(int)
    img[y0 : y0 + 2 * half, x0 : x0 + 2 * half] = 255
    return img


def centroid(img: np.ndarray) -> np.ndarray:
    g = img[:, :, 0].astype(np.float64)
    ys, xs = np.mgrid[: g.shape[0], : g.shape[1]]
    return np.array([(g * xs).sum(), (g * ys).sum()]) / g.sum()


def test_bonnet_rows_default_and_already_cropped():
    assert default_bonnet_rows(960) == 160 and default_bonnet_rows(480) == 80
    assert bonnet_rows_for(960) == 160 and bonnet_rows_for(800, already_cropped_rows=160) == 0
    img = np.zeros((960, 1280, 3), dtype=np.uint8)
    out, K2 = crop_bottom(img, K, 160)
    assert out.shape == (800, 1280, 3) and np.array_equal(K2, K)
    with pytest.raises(ValueError):
        crop_bottom(img, K, 960)


@pytest.mark.parametrize("size, max_side", [((800, 1280), 640), ((600, 1000), 640), ((960, 1280), 500)])
def test_resize_moves_a_projected_point_where_the_new_K_says(size, max_side):
    h, w = size
    Kc = K.copy()
    Kc[0, 2], Kc[1, 2] = w / 2 + 3.3, h / 2 - 7.1
    X = np.array([[1.3, -0.4, 9.0]])
    p = np.floor(project(Kc, X)[0]) + 0.5  # blob centre on a half-pixel so it is exactly drawable
    img = blob_image(h, w, p)
    out, K2 = resize(img, Kc, max_side)
    assert max(out.shape[:2]) == max_side
    sx, sy = out.shape[1] / w, out.shape[0] / h
    # the pixel p of the input is at (p + 0.5) * s - 0.5 in the output; K2 must agree
    expected = (p + 0.5) * np.array([sx, sy]) - 0.5
    assert np.allclose(centroid(out), expected, atol=0.05)
    ray = np.linalg.inv(Kc) @ np.array([*p, 1.0])
    assert np.allclose(project(K2, ray[None])[0], expected, atol=1e-9)


def test_crop_window_shifts_principal_point():
    img = blob_image(400, 600, np.array([300.5, 200.5]))
    out, K2 = crop(img, K, 50, 30, 400, 300)
    assert np.allclose(centroid(out), [250.5, 170.5], atol=1e-9)
    assert np.allclose(K2[:2, 2], K[:2, 2] - [50, 30])


def test_prepare_crops_then_resizes():
    img = np.zeros((960, 1280, 3), dtype=np.uint8)
    out, K2, scale = prepare(img, K, 160, 640)
    assert out.shape == (400, 640, 3) and scale == (0.5, 0.5)
    assert np.isclose(K2[0, 0], K[0, 0] / 2) and np.isclose(K2[1, 2], (K[1, 2] + 0.5) / 2 - 0.5)


def two_view_scene(n_in: int, n_out: int, seed: int = 0):
    """Matches between two cameras with known motion and different intrinsics, plus random outliers."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-8, 8, n_in), rng.uniform(-3, 2, n_in), rng.uniform(5, 40, n_in)])
    yaw = np.deg2rad(8.0)
    R = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    t = np.array([0.8, 0.05, -1.5])
    K_b = K.copy()
    K_b[:2] *= 0.5
    K_b[0, 2] -= 40  # image b: half resolution and a shifted window
    pa = project(K, X)
    pb = project(K_b, X @ R.T + t)
    out_a = rng.uniform([0, 0], [1280, 800], (n_out, 2))
    out_b = rng.uniform([0, 0], [600, 400], (n_out, 2))
    truth = np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]
    return np.r_[pa, out_a], np.r_[pb, out_b], K_b, truth


@pytest.mark.parametrize("method", RANSAC_METHODS)
def test_essential_ransac_keeps_true_matches_and_rejects_outliers(method):
    pa, pb, K_b, truth = two_view_scene(200, 100)
    mask = essential_inliers(pa, pb, K, K_b, threshold_px=1.0, confidence=0.999, method=method)
    assert mask[truth].mean() > 0.97
    assert mask[~truth].mean() < 0.1


@pytest.mark.parametrize("method", RANSAC_METHODS)
def test_essential_ransac_with_wrong_intrinsics_loses_inliers(method):
    """Using image a's K for image b (ignoring its resize) breaks the geometry: far fewer inliers."""
    pa, pb, K_b, truth = two_view_scene(200, 0, seed=1)
    right = essential_inliers(pa, pb, K, K_b, method=method).sum()
    wrong = essential_inliers(pa, pb, K, K, method=method).sum()
    assert right == 200 and wrong < 0.9 * right


@pytest.mark.parametrize("method", RANSAC_METHODS)
def test_essential_ransac_needs_five_points(method):
    pa, pb, K_b, _ = two_view_scene(4, 0)
    assert essential_inliers(pa, pb, K, K_b, method=method).tolist() == [False] * 4
    assert essential_inliers(np.zeros((0, 2)), np.zeros((0, 2)), K, K, method=method).shape == (0,)
    with pytest.raises(ValueError):
        essential_inliers(pa, pb[:3], K, K_b, method=method)


@pytest.mark.parametrize("method", RANSAC_METHODS)
def test_zero_motion_is_handled(method):
    """Two crops of one frame have identical normalised points: the essential matrix is degenerate there
    (OpenCV's RANSAC cannot fit it, MAGSAC fits one with an arbitrary translation)."""
    pa, _, _, _ = two_view_scene(50, 0)
    K_b = K.copy()
    K_b[0, 2] -= 30
    pb = pa - [30, 0]
    pb[:5] += np.random.default_rng(3).uniform(-60, 60, (5, 2))  # five wrong matches
    mask = essential_inliers(pa, pb, K, K_b, method=method)
    assert mask[5:].all() and not mask[:5].any()


def test_paper_method_is_the_papers_opencv_call():
    """``paper`` = cv2.findEssentialMat on pixels with one K, cv2.RANSAC, prob 0.999, 1 px (the defaults)."""
    import cv2

    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-8, 8, 200), rng.uniform(-3, 2, 200), rng.uniform(5, 40, 200)])
    R = cv2.Rodrigues(np.array([0.0, 0.1, 0.0]))[0]
    noise = rng.normal(0, 0.5, (2, 200, 2))
    pa = np.r_[project(K, X) + noise[0], rng.uniform(0, 1000, (150, 2))]
    pb = np.r_[project(K, X @ R.T + [0.5, 0, -1.0]) + noise[1], rng.uniform(0, 1000, (150, 2))]
    cv2.setRNGSeed(5)
    ours = essential_inliers(pa, pb, K, K, method="paper")
    cv2.setRNGSeed(5)
    _, theirs = cv2.findEssentialMat(pa, pb, K, method=cv2.RANSAC, prob=0.999, threshold=1.0)
    assert 150 < ours.sum() <= 200 and np.array_equal(ours, theirs.ravel().astype(bool))


def test_unknown_ransac_method_is_refused():
    pa, pb, K_b, _ = two_view_scene(20, 0)
    with pytest.raises(ValueError, match="paper"):
        essential_inliers(pa, pb, K, K_b, method="lmeds")
