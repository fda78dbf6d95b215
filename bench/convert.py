"""Benchmark `vpr-mcap convert` against the floor of only reading and decoding the source PNGs.

    python -m bench.convert [--frames 32] [--repeat 3] [--image-size 1280x960] [--workers 2]

Renders a few frames of the synthetic street at RobotCar's rates (camera 16 Hz, LMS and INS 50 Hz),
repeats them in time (hard links under new timestamps) into a short drive of N frames and a long
one of 10 N, then in one run: frames/s and MB/s of the decode-only floor and of convert (jpeg, png),
and the peak RSS of convert in a fresh subprocess for each drive. Prints markdown tables.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from vpr_mcap.io.plugins import ConvertConfig, convert
from vpr_mcap.timing import Timer
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

# VmHWM is the peak RSS of this process's own address space; ru_maxrss would also count the
# parent's RSS at fork time (Linux carries it over exec), which is this benchmark's, not convert's.
_RSS_CHILD = """
import json, sys
from vpr_mcap.io.plugins import ConvertConfig, convert
convert(sys.argv[1], sys.argv[2], ConvertConfig(lossless=sys.argv[3] == "1", workers=int(sys.argv[4])))
hwm = next(line for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print(json.dumps({"maxrss_kb": int(hwm.split()[1])}))
"""


SENSORS = (("stereo.timestamps", "stereo/centre", ".png"), ("lms_front.timestamps", "lms_front", ".bin"),
           ("ldmrs.timestamps", "ldmrs", ".bin"))


TILE_CAMERA_HZ = 16.0  # camera rate of the tileable base (and so of every tiled drive)


def tileable_base(out: Path, frames: int, image_size: tuple[int, int]) -> Path:
    """A short synthetic traversal that :func:`tile_traversal` repeats without a seam: no INS margin, so the
    INS rows span exactly the frames' period."""
    return write_traversal(out, SynthConfig(frames=frames, image_size=image_size, camera_hz=TILE_CAMERA_HZ,
                                            margin_m=0.0))


def tile_traversal(base: Path, out: Path, frames: int) -> Path:
    """A ``frames``-frame drive made of ``base`` repeated in time (files hard-linked, INS rows re-timed)."""
    cam = [int(line.split()[0]) for line in (base / "stereo.timestamps").read_text().splitlines() if line.strip()]
    period = cam[-1] - cam[0] + (cam[1] - cam[0])
    repeats = -(-frames // len(cam))
    out.mkdir(parents=True)
    for name in ("models", "extrinsics"):
        shutil.copytree(base / name, out / name)
    for stamps_name, folder, ext in SENSORS:
        (out / folder).mkdir(parents=True)
        stamps = [int(line.split()[0]) for line in (base / stamps_name).read_text().splitlines() if line.strip()]
        lines = []
        for r in range(repeats):
            for ts in stamps:
                if folder.startswith("stereo") and len(lines) == frames:
                    break
                new = ts + r * period
                os.link(base / folder / f"{ts}{ext}", out / folder / f"{new}{ext}")
                lines.append(f"{new} 0\n")
        (out / stamps_name).write_text("".join(lines))
    header, *rows = (base / "gps" / "ins.csv").read_text().splitlines()
    (out / "gps").mkdir()
    with open(out / "gps" / "ins.csv", "w") as f:
        f.write(header + "\n")
        for r in range(repeats):
            for row in rows:
                ts, rest = row.split(",", 1)
                f.write(f"{int(ts) + r * period},{rest}\n")
    return out


def tiled_drive_options(parser: argparse.ArgumentParser, frames: int, frames_help: str, rendered: int,
                        image_size: str) -> None:
    """The options of a benchmark on a tiled drive: its frames, the distinct frames rendered for it (then repeated by
    :func:`tile_traversal`), their size (``args.image_size``: a (W, H) tuple) and the timings taken of each variant."""
    parser.add_argument("--frames", type=int, default=frames, help=frames_help)
    parser.add_argument("--rendered", type=int, default=rendered, help="distinct frames rendered (then repeated)")
    parser.add_argument("--image-size", type=wxh, default=image_size,
                        help="WxH of the synthetic camera (RobotCar: 1280x960)")
    parser.add_argument("--repeat", type=int, default=3, help="best of this many timings")


@contextlib.contextmanager
def tiling_base(args: argparse.Namespace) -> Iterator[tuple[Path, Path]]:
    """A temporary folder and in it the :func:`tileable_base` of the options of :func:`tiled_drive_options`."""
    with tempfile.TemporaryDirectory(prefix="vpr-bench-") as tmp:
        root = Path(tmp)
        yield root, tileable_base(root / "base", args.rendered, args.image_size)


def wxh(text: str) -> tuple[int, int]:
    """``640x480`` -> (640, 480); argparse reports the ValueError of another text as an invalid ``wxh`` value."""
    w, h = (int(v) for v in text.lower().split("x"))
    return w, h


def folder_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def decode_only(src: Path) -> float:
    """Seconds to read and decode every centre-camera PNG (no demosaic): the floor convert is held to."""
    with Timer() as timer:
        for line in (src / "stereo.timestamps").read_text().split("\n"):
            if line.strip():
                data = (src / "stereo" / "centre" / f"{line.split()[0]}.png").read_bytes()
                cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    return timer.seconds


def convert_time(src: Path, out: Path, lossless: bool, workers: int) -> float:
    with Timer() as timer:
        convert(src, out, ConvertConfig(lossless=lossless, workers=workers))
    return timer.seconds


def peak_rss_mb(src: Path, out: Path, lossless: bool, workers: int) -> float:
    """Peak resident memory of one conversion, in a fresh interpreter (so drives do not share a peak)."""
    args = [sys.executable, "-c", _RSS_CHILD, str(src), str(out), "1" if lossless else "0", str(workers)]
    res = subprocess.run(args, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])["maxrss_kb"] / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    tiled_drive_options(parser, 32, "frames of the short drive (long = 10x)", rendered=4, image_size="1280x960")
    parser.add_argument("--workers", type=int, default=2, help="convert worker threads (also timed with 1)")
    args = parser.parse_args()
    size = args.image_size

    with tiling_base(args) as (root, base):
        short = tile_traversal(base, root / "short", args.frames)
        long = tile_traversal(base, root / "long", 10 * args.frames)
        frames = args.frames
        png_mb = folder_bytes(short / "stereo" / "centre") / 1e6
        all_mb = folder_bytes(short) / 1e6
        rows = []
        jpeg, png, jpeg1 = (f"convert jpeg, {args.workers} workers",
                            f"convert png (--lossless), {args.workers} workers",
                            "convert jpeg, 1 worker (inline)")
        best: dict[str, list[float]] = {"decode-only": [], jpeg: [], png: [], jpeg1: []}
        for _ in range(args.repeat):  # interleaved, so machine load hits every variant alike
            best["decode-only"].append(decode_only(short))
            best[jpeg].append(convert_time(short, root / "a.mcap", False, args.workers))
            best[png].append(convert_time(short, root / "b.mcap", True, args.workers))
            best[jpeg1].append(convert_time(short, root / "c.mcap", False, 1))
        floor = min(best["decode-only"])
        for name, times in best.items():
            t = min(times)
            rows.append((name, frames / t, png_mb / t, all_mb / t if name != "decode-only" else float("nan"),
                         floor / t))
        rss_short = peak_rss_mb(short, root / "s.mcap", False, args.workers)
        rss_long = peak_rss_mb(long, root / "l.mcap", False, args.workers)
        drive_s = frames / TILE_CAMERA_HZ

    print(f"synthetic drive: {frames} frames {size[0]}x{size[1]} (~{drive_s:.0f} s with LMS, LD-MRS, INS), "
          f"{all_mb:.1f} MB of source files of which {png_mb:.1f} MB PNG; best of {args.repeat}")
    print()
    print("| variant | frames/s | PNG MB/s | source MB/s | vs decode-only |")
    print("|---|---:|---:|---:|---:|")
    for name, fps, mbs, allmbs, ratio in rows:
        src = "" if allmbs != allmbs else f"{allmbs:.1f}"
        print(f"| {name} | {fps:.0f} | {mbs:.1f} | {src} | {ratio:.0%} |")
    print()
    print("| drive | frames | peak RSS (MB) |")
    print("|---|---:|---:|")
    print(f"| short | {frames} | {rss_short:.0f} |")
    print(f"| long (10x) | {10 * frames} | {rss_long:.0f} |")
    print(f"\nlong/short peak RSS: {rss_long / rss_short:.2f}x (goal <= 1.3x); "
          f"convert jpeg / decode-only: {rows[1][4]:.0%} ({args.workers} workers), {rows[3][4]:.0%} (1 worker) "
          "(goal >= 60%)")


if __name__ == "__main__":
    main()
