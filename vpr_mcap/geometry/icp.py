"""Matched ICP: the closed-form rigid transform between corresponding 3-D points, and its pose features.

With correspondences known there is nothing to iterate: the least-squares rotation is the SVD solution
of the cross-covariance (Arun et al. 1987; Umeyama 1991 without scale), made reflection-safe by forcing
det(R) = +1. Convention (docs/channels.md): ``dst = R @ src + t``, i.e. ``p_ref = R p_query + t``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vpr_mcap.geometry.se3 import rpy_from_rotation

STATUS_OK = "ok"
STATUS_TOO_FEW = "too_few_pairs"  # fewer than 3 finite pairs
STATUS_DEGENERATE = "degenerate"  # points (nearly) collinear or coincident: rotation about their line is free


@dataclass
class IcpResult:
    """Rigid transform ``dst = R src + t``; ``ok`` false (R = I, t = 0) when the input cannot fix it."""

    R: np.ndarray
    t: np.ndarray
    ok: bool
    status: str
    n_pairs: int
    rmse_m: float  # residual RMS after alignment (NaN when not ok)


def align_matched(src: np.ndarray, dst: np.ndarray, collinear_tol: float = 1e-6) -> IcpResult:
    """Least-squares rigid transform taking ``src`` (N, 3) onto its matches ``dst`` (N, 3).

    Rows with a non-finite value are dropped. Input is degenerate when the second singular value of
    either centred cloud is below ``collinear_tol`` times its largest (collinear) or below 1e-9 m.
    """
    src = np.asarray(src, dtype=float).reshape(-1, 3)
    dst = np.asarray(dst, dtype=float).reshape(-1, 3)
    if src.shape != dst.shape:
        raise ValueError(f"src {src.shape} and dst {dst.shape} must have the same shape")
    finite = np.isfinite(src).all(axis=1) & np.isfinite(dst).all(axis=1)
    src, dst = src[finite], dst[finite]
    n = len(src)
    if n < 3:
        return _failed(STATUS_TOO_FEW, n)
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    for cloud in (a, b):
        sv = np.linalg.svd(cloud, compute_uv=False)
        if sv[1] < max(collinear_tol * sv[0], 1e-9):
            return _failed(STATUS_DEGENERATE, n)
    U, _, Vt = np.linalg.svd(b.T @ a)  # cross-covariance H = sum dst_i src_i^T (up to 1/n)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])  # flip the weakest axis if a reflection
    R = U @ S @ Vt
    t = mu_d - R @ mu_s
    rmse = float(np.sqrt(np.mean(np.sum((src @ R.T + t - dst) ** 2, axis=1))))
    return IcpResult(R=R, t=t, ok=True, status=STATUS_OK, n_pairs=n, rmse_m=rmse)


def _failed(status: str, n: int) -> IcpResult:
    return IcpResult(R=np.eye(3), t=np.zeros(3), ok=False, status=status, n_pairs=n, rmse_m=float("nan"))


def sum_euler_deg(R: np.ndarray) -> float:
    """|yaw| + |pitch| + |roll| of R in degrees (z-y-x angles, as in the RobotCar convention)."""
    return float(np.degrees(np.abs(rpy_from_rotation(R)).sum()))


def pose_features(result: IcpResult) -> tuple[float, float]:
    """``(Sum(Euler) deg, Norm(t) m)`` of an ICP result; NaN when not ok (``status`` says why), never a magic number."""
    if not result.ok:
        return math.nan, math.nan
    return sum_euler_deg(result.R), float(np.linalg.norm(result.t))
