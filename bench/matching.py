"""Benchmark the matching stage: extraction per frame and matching per pair, and the per-frame cache.

    python -m bench.matching [--repeat 2] [--threads 2] [--matchers sift,orb,...] [--write docs/benchmarks.md]

Uses the two real RobotCar frames at 640 px and at full resolution (1280x800). SuperPoint+SuperGlue
runs with RANDOM weights (the official ones cannot be downloaded here): the networks' cost does
not depend on the weights except through the number of keypoints, which random weights push to
the 4096 cap, so its times are an upper bound. Then a pair list with repeated frames is run
naively (two extractions per pair) and through FrameMatchingStage (one per frame).
"""

from __future__ import annotations

import argparse
import itertools
import platform
import re
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from vpr_mcap.matching import FrameCache, FrameMatchingStage, MatchingConfig, NoDetector, get_method
from vpr_mcap.matching.preprocess import resize
from vpr_mcap.memory import tune_for_batch_job
from vpr_mcap.timing import Timer

ROOT = Path(__file__).resolve().parents[1]
FRAMES = ROOT.parent / "shared" / "data" / "robotcar_frames"
K = np.array([[983.044, 0, 643.646], [0, 983.044, 493.378], [0, 0, 1]])
SECTION = "## Matching"


def load(name: str) -> np.ndarray:
    # cv2.imread returns None only for a file that is not there: FRAMES are the shared copies
    return np.ascontiguousarray(cv2.imread(str(FRAMES / name))[:, :, ::-1])  # pyright: ignore[reportOptionalSubscript]


def build(name: str):
    return get_method(name, {"random_weights": True} if name == "superpoint-superglue" else None)


def time_matcher(name: str, images: list[np.ndarray], repeat: int) -> tuple[float, float, int, int]:
    """Best-of-``repeat`` ms per extraction and per match, keypoints per frame, matches."""
    m = build(name)
    m.extract(images[0])  # warm-up (lazy init, allocator)
    ext, mat = [], []
    for _ in range(repeat):
        clock = Timer()
        fa = m.extract(images[0])
        fb = m.extract(images[1])
        ext.append(clock.lap() / 2)
        matches = m.match(fa, fb)
        mat.append(clock.lap())
    return 1000 * min(ext), 1000 * min(mat), (len(fa) + len(fb)) // 2, len(matches)


def cache_saving(name: str, frames: int, pairs_per_frame: int) -> dict[str, float]:
    """Seconds for a pair list over ``frames`` frames: naive (2 extractions a pair) vs per-frame cache."""
    base = resize(load("day0.jpg"), K, 640)[0]
    views = [np.ascontiguousarray(np.roll(base, 16 * i, axis=1)) for i in range(frames)]
    pairs = [p for p in itertools.combinations(range(frames), 2)][: frames * pairs_per_frame]
    m = build(name)
    with Timer() as naive:
        for i, j in pairs:
            m.match(m.extract(views[i]), m.extract(views[j]))
    stage = FrameMatchingStage(MatchingConfig(bonnet_rows=0), FrameCache(None), method=m, detector=NoDetector())
    with Timer() as cached:
        for i, j in pairs:
            a = stage.process_frame("bench", i, views[i], K)
            b = stage.process_frame("bench", j, views[j], K)
            stage.match_frames(a, b)
    return {"pairs": len(pairs), "frames": frames, "extractions": stage.extractions, "naive_s": naive.seconds,
            "cached_s": cached.seconds}


def markdown(rows: list[list[str]], header: list[str]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--matchers", default="sift,orb,aliked-lightglue,disk-lightglue,superpoint-superglue")
    ap.add_argument("--cache-matcher", default="aliked-lightglue")
    ap.add_argument("--write", type=Path, help="replace the '## Matching' section of this markdown file")
    args = ap.parse_args(argv)
    tune_for_batch_job()  # the memory settings the commands run with: a full-resolution map is not faulted in anew
    torch.set_num_threads(args.threads)
    full = [load("day0.jpg"), load("day1.jpg")]
    small = [resize(im, K, 640)[0] for im in full]
    rows = []
    for name in args.matchers.split(","):
        for label, ims in (("640x400", small), ("1280x800", full)):
            e, m, k, n = time_matcher(name, ims, args.repeat)
            note = " (random weights)" if name == "superpoint-superglue" else ""
            rows.append([name + note, label, f"{k}", f"{e:.0f}", f"{m:.0f}", f"{n}"])
    table = markdown(rows, ["matcher", "image", "keypoints/frame", "ms/frame extract", "ms/pair match", "matches"])
    c = cache_saving(args.cache_matcher, frames=6, pairs_per_frame=2)
    cache_line = (
        f"Per-frame cache ({args.cache_matcher}, 640 px, {c['pairs']} pairs over {c['frames']} frames): "
        f"{c['extractions']} extractions instead of {2 * c['pairs']}; {c['naive_s']:.1f} s naive vs "
        f"{c['cached_s']:.1f} s cached = {c['naive_s'] / c['cached_s']:.2f}x faster."
    )
    env = f"CPU, {args.threads} torch threads, {platform.processor() or platform.machine()}, best of {args.repeat}"
    text = "\n\n".join(
        [
            SECTION,
            f"`python -m bench.matching` on the two real RobotCar frames ({env}; shared, noisy machine: "
            "compare rows of one run, not across runs). SuperPoint+SuperGlue uses random weights "
            "(official weights not downloadable here); random weights saturate the 4096-keypoint cap, "
            "so its numbers are an upper bound.",
            table,
            cache_line,
        ]
    )
    print(text)
    if args.write:
        write_section(args.write, text)
    return 0


def write_section(path: Path, text: str) -> None:
    """Replace (or append) this benchmark's section, leaving the others untouched."""
    old = path.read_text() if path.exists() else "# Benchmarks\n"
    pattern = re.compile(rf"^{re.escape(SECTION)}\n.*?(?=^## |\Z)", re.S | re.M)
    new = pattern.sub(text + "\n\n", old) if pattern.search(old) else old.rstrip() + "\n\n" + text + "\n"
    path.write_text(new)


if __name__ == "__main__":
    sys.exit(main())
