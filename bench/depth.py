"""Benchmark the box-search depth lookup: 4096 keypoints on a 1280x960 image (target <= 20 ms).

    python -m bench.depth [--keypoints 4096] [--repeat 30]

Takes the +-20 m LMS-front submap of a synthetic drive's frame (about 125k points, the density of
RobotCar's 50 Hz scans at 8 m/s), projects it with the published 1280x960 centre-camera intrinsics and
times, in one run: the z-buffer projection, the box search on the projected image, and both together
(``lookup_points``). A per-keypoint Python loop over growing boxes (the method as written) runs on a
subset, checks that the vectorised result is identical, and gives the speed-up. Prints markdown.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from vpr_mcap.geometry.depth import (
    BOX_TOO_WIDE,
    DEPTH_SPREAD,
    FOUND,
    NO_DEPTH,
    DepthConfig,
    lookup_in_depth_image,
    lookup_points,
)
from vpr_mcap.geometry.projection import DepthImage, zbuffer_project
from vpr_mcap.io.plugins import ConvertConfig, convert
from vpr_mcap.io.sync import iter_camera_frames
from vpr_mcap.timing import Timer
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

K_FULL = np.array([[964.828979, 0.0, 643.788025], [0.0, 964.828979, 484.407990], [0.0, 0.0, 1.0]])
SIZE = (1280, 960)


def reference_lookup(img: DepthImage, K: np.ndarray, keypoints: np.ndarray,
                     cfg: DepthConfig) -> tuple[np.ndarray, np.ndarray]:
    """The method as written: per keypoint, grow the box 3, 5, ... px until it holds a point, then test it."""
    height, width = img.index.shape
    out = np.full((len(keypoints), 3), np.nan)
    reason = np.full(len(keypoints), NO_DEPTH, dtype=np.int8)
    for i, (u, v) in enumerate(np.rint(keypoints).astype(int)):
        if not (0 <= u < width and 0 <= v < height):
            continue
        for side in range(cfg.min_side_px, cfg.max_side_px + 1, 2):
            h = side // 2
            box = img.index[max(v - h, 0) : v + h + 1, max(u - h, 0) : u + h + 1]
            found = img.points[box[box >= 0]]
            if len(found) == 0:
                continue
            d = found[:, 2].mean()
            if d * side / K[0, 0] > cfg.x_max_m or d * side / K[1, 1] > cfg.y_max_m:
                reason[i] = BOX_TOO_WIDE
            elif found[:, 2].std() > cfg.max_depth_std_m:
                reason[i] = DEPTH_SPREAD
            else:
                reason[i], out[i] = FOUND, found.mean(axis=0)
            break
    return out, reason


def timed(fn, repeat: int) -> tuple[float, float]:
    """(min, median) milliseconds of ``repeat`` calls."""
    times = []
    for _ in range(repeat):
        with Timer() as timer:
            fn()
        times.append(timer.seconds * 1e3)
    return float(np.min(times)), float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--keypoints", type=int, default=4096)
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--reference-keypoints", type=int, default=512)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_traversal(Path(tmp), SynthConfig(frames=1, seed=3))
        convert(folder, Path(tmp) / "drive.mcap", ConvertConfig(workers=1))
        frame = next(iter(iter_camera_frames(Path(tmp) / "drive.mcap")))
    submap, G = frame.submap_camera, frame.G_camera_image
    rng = np.random.default_rng(0)
    keypoints = rng.uniform([0, 0], [SIZE[0] - 1, SIZE[1] - 1], (args.keypoints, 2))
    cfg = DepthConfig()
    img = zbuffer_project(submap, K_FULL, G, SIZE)
    rows = [
        ("z-buffer projection", timed(lambda: zbuffer_project(submap, K_FULL, G, SIZE), args.repeat)),
        ("box search (projected image given)",
         timed(lambda: lookup_in_depth_image(img, K_FULL, keypoints, cfg), args.repeat)),
        ("lookup_points (both)", timed(lambda: lookup_points(submap, K_FULL, G, SIZE, keypoints, cfg), args.repeat)),
    ]
    fast, why = lookup_in_depth_image(img, K_FULL, keypoints, cfg)
    sub = keypoints[: args.reference_keypoints]
    with Timer() as timer:
        ref, ref_why = reference_lookup(img, K_FULL, sub, cfg)
    ref_ms = timer.seconds * 1e3 * len(keypoints) / len(sub)
    n = len(sub)
    assert np.array_equal(ref_why, why[:n]), "vectorised reason codes differ from the reference loop"
    assert np.allclose(ref, fast[:n], equal_nan=True, atol=1e-9), "vectorised points differ from the reference loop"
    print(f"submap {len(submap)} points -> {int(img.valid.sum())} pixels with depth of {SIZE[0]}x{SIZE[1]}; "
          f"{len(keypoints)} keypoints; reasons found/no-depth/too-wide/spread = "
          f"{np.bincount(why, minlength=4).tolist()}\n")
    print("| step | min ms | median ms |\n|---|---|---|")
    for name, (lo, med) in rows:
        print(f"| {name} | {lo:.1f} | {med:.1f} |")
    box_min = rows[1][1][0]
    print(f"| per-keypoint Python loop (reference, extrapolated from {n}) | {ref_ms:.0f} | - |")
    print(f"\nvectorised box search is {ref_ms / box_min:.0f}x the reference loop; results identical on {n} keypoints")


if __name__ == "__main__":
    main()
