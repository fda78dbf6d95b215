"""Benchmark the essential-matrix estimators on correspondences whose inliers are known.

    python -m bench.ransac [--pairs 50] [--matches 400] [--rates 0.1,0.3,0.5,0.7,0.9]
                           [--noise 0.5] [--threshold 1.0] [--methods paper,magsac] [--seed 0]

A synthetic forward-driving camera with RobotCar's centre-camera K at 1280x800: each pair draws a
motion (0.5-3 m forward, +-0.5 m sideways, +-10 deg yaw), 3-D points 4-60 m ahead that both
cameras see, Gaussian pixel noise on both images, and uniform random outliers. Every method gets
the same pairs (interleaved, so machine load hits them alike). Per outlier rate: inlier precision
and recall (pooled over pairs), recall of the TRUE essential matrix at the same threshold (the
ceiling noise allows), pairs where the estimate failed (recall < 0.5), and ms per pair. A last
row gives the inliers each method finds among pure outliers: for place recognition that count
is a false match score. Prints markdown.
"""

from __future__ import annotations

import argparse
import platform
import sys

import cv2
import numpy as np

from vpr_mcap.matching.ransac import RANSAC_METHODS, essential_inliers, normalise_points
from vpr_mcap.timing import Timer

K = np.array([[983.044, 0, 643.646], [0, 983.044, 493.378], [0, 0, 1]])
SIZE = np.array([1280.0, 800.0])


def project(X: np.ndarray) -> np.ndarray:
    x = X @ K.T
    return x[:, :2] / x[:, 2:]


def draw_pair(rng: np.random.Generator, n: int, outlier_rate: float, noise_px: float):
    """(pts_a, pts_b, is_inlier, E_true) for one synthetic pair, rows shuffled."""
    n_out = int(round(n * outlier_rate))
    n_in = n - n_out
    R = cv2.Rodrigues(np.array([rng.normal(0, 0.01), np.deg2rad(rng.uniform(-10, 10)), rng.normal(0, 0.01)]))[0]
    t = np.array([rng.uniform(-0.5, 0.5), rng.normal(0, 0.05), -rng.uniform(0.5, 3.0)])
    seen = np.zeros((0, 4))
    while len(seen) < n_in:
        X = np.column_stack([rng.uniform(-15, 15, 4 * n), rng.uniform(-4, 2, 4 * n), rng.uniform(4, 60, 4 * n)])
        Xb = X @ R.T + t
        a, b = project(X), project(Xb)
        ok = (Xb[:, 2] > 1) & ((a >= 0) & (a < SIZE) & (b >= 0) & (b < SIZE)).all(1)
        seen = np.r_[seen, np.c_[a[ok], b[ok]]]
    inliers = seen[:n_in] + rng.normal(0, noise_px, (n_in, 4))
    outliers = rng.uniform(0, np.r_[SIZE, SIZE], (n_out, 4))
    rows = np.r_[inliers, outliers]
    truth = np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]
    order = rng.permutation(n)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return rows[order, :2], rows[order, 2:], truth[order], tx @ R


def sampson_px(E: np.ndarray, pts_a: np.ndarray, pts_b: np.ndarray) -> np.ndarray:
    """Sampson distance of each match to E, in pixels (normalised units times the focal length)."""
    a = np.c_[normalise_points(pts_a, K), np.ones(len(pts_a))]
    b = np.c_[normalise_points(pts_b, K), np.ones(len(pts_b))]
    Ea, Etb = a @ E.T, b @ E
    num = np.sum(b * Ea, axis=1) ** 2
    return np.sqrt(num / (Ea[:, 0] ** 2 + Ea[:, 1] ** 2 + Etb[:, 0] ** 2 + Etb[:, 1] ** 2)) * K[0, 0]


def run(args: argparse.Namespace) -> str:
    methods = args.methods.split(",")
    rng = np.random.default_rng(args.seed)
    rows = []
    for rate in [float(r) for r in args.rates.split(",")]:
        pairs = [draw_pair(rng, args.matches, rate, args.noise) for _ in range(args.pairs)]
        ceiling = np.mean(np.concatenate([sampson_px(E, a, b)[t] <= args.threshold for a, b, t, E in pairs]))
        stats = {m: {"tp": 0, "fp": 0, "fn": 0, "failed": 0, "ms": []} for m in methods}
        for a, b, truth, _ in pairs:
            for m in methods:
                with Timer() as timer:
                    mask = essential_inliers(a, b, K, K, args.threshold, 0.999, method=m)
                stats[m]["ms"].append(1000 * timer.seconds)
                s = stats[m]
                s["tp"] += int((mask & truth).sum())
                s["fp"] += int((mask & ~truth).sum())
                s["fn"] += int((~mask & truth).sum())
                s["failed"] += int((mask & truth).sum() < 0.5 * truth.sum())
        for m in methods:
            s = stats[m]
            precision = s["tp"] / max(s["tp"] + s["fp"], 1)
            recall = s["tp"] / max(s["tp"] + s["fn"], 1)
            ms = np.array(s["ms"])
            rows.append([f"{rate:.0%}", m, f"{precision:.3f}", f"{recall:.3f}", f"{ceiling:.3f}",
                         f"{s['failed']}/{args.pairs}", f"{np.median(ms):.1f}", f"{ms.mean():.1f}", f"{ms.max():.0f}"])
    pure = [rng.uniform(0, np.r_[SIZE, SIZE], (args.matches, 4)) for _ in range(args.pairs)]
    found = {m: [] for m in methods}
    for p in pure:
        for m in methods:
            found[m].append(int(essential_inliers(p[:, :2], p[:, 2:], K, K, args.threshold, 0.999, method=m).sum()))
    for m in methods:
        rows.append(["100%", m, "", f"inliers found: mean {np.mean(found[m]):.1f}, max {max(found[m])}",
                     "", "", "", "", ""])
    header = ["outliers", "method", "precision", "recall", "recall of true E", "failed pairs",
              "ms median", "ms mean", "ms max"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    flags = ", ".join(f"{m} = {RANSAC_METHODS[m]}" for m in methods)
    return (
        f"{args.pairs} pairs x {args.matches} matches per outlier rate, noise {args.noise} px, threshold "
        f"{args.threshold} px, confidence 0.999, seed {args.seed}; {platform.processor() or platform.machine()}, "
        f"OpenCV {cv2.__version__} ({flags})\n\n" + "\n".join(lines)
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--pairs", type=int, default=50)
    ap.add_argument("--matches", type=int, default=400)
    ap.add_argument("--rates", default="0.1,0.3,0.5,0.7,0.9")
    ap.add_argument("--noise", type=float, default=0.5, help="pixel noise (std) on both images' inliers")
    ap.add_argument("--threshold", type=float, default=1.0, help="inlier threshold in pixels")
    ap.add_argument("--methods", default=",".join(RANSAC_METHODS))
    ap.add_argument("--seed", type=int, default=0)
    print(run(ap.parse_args(argv)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
