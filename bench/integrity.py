"""Benchmark what the CRCs cost: writing them in convert, checking them when reading, in info and annotate.

    python -m bench.integrity [--frames 64] [--rendered 8] [--image-size 640x480] [--repeat 3]

Renders a few frames of the synthetic street and repeats them in time into one drive (as bench/convert.py),
then in one run, each pair of variants interleaved so machine load hits both alike, best of --repeat:

* convert with CRCs written (chunk, data section, summary: what ships) and without;
* reading every message (``iter_raw_messages``) with the checks on (file CRC pass + chunk CRCs) and off;
* ``info`` with the checks on (one sequential read of the file) and off (summary and message indexes);
* ``annotate`` of the drive against itself with a pair list, warm frame cache (reading and copying
  dominate: the worst case for the checks) and cold (in-memory cache: extraction dominates).

Prints one markdown table; "cost" is the extra CPU time the checks add (CPU time moves less than wall
time when other jobs share the machine).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from vpr_mcap.annotate import AnnotateConfig, annotate
from vpr_mcap.annotate.candidates import read_track
from vpr_mcap.io import integrity
from vpr_mcap.io.info import describe
from vpr_mcap.io.plugins import ConvertConfig, find_converter
from vpr_mcap.io.reader import iter_raw_messages
from vpr_mcap.io.writer import McapWriter
from vpr_mcap.matching import FrameCache, FrameMatchingStage, MatchingConfig
from vpr_mcap.timing import Timer

from .convert import folder_bytes, tile_traversal, tiled_drive_options, tiling_base


def timed(fn) -> tuple[float, float]:
    """(wall, CPU) seconds of ``fn()``; the file checks start afresh, as in a new process."""
    integrity._checked.clear()
    with Timer() as timer:
        fn()
    return timer.seconds, timer.cpu_seconds


def convert_with(src: Path, out: Path, crcs: bool) -> None:
    """``vpr-mcap convert``'s work (the plugin into a writer) with CRCs written or not."""
    with McapWriter(out, crcs=crcs) as writer:
        find_converter(src).convert(src, writer, ConvertConfig(workers=2))


def read_all(path: Path) -> int:
    return sum(len(raw.data) for raw in iter_raw_messages(path))


def pair_list(drive: Path, out: Path, step: int = 4) -> Path:
    """Frame i against frame i + step of the same drive (images with INS poses), each image a query once."""
    times = read_track(drive).times_ns.tolist()
    out.write_text("query_timestamp,reference_timestamp\n"
                   + "".join(f"{a},{b}\n" for a, b in zip(times, times[step:], strict=False)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    tiled_drive_options(parser, 64, "camera frames of the drive", rendered=8, image_size="640x480")
    args = parser.parse_args()
    size = args.image_size

    with tiling_base(args) as (root, base):
        src = tile_traversal(base, root / "drive", args.frames)
        drive, plain = root / "drive.mcap", root / "plain.mcap"
        convert_with(src, drive, True)
        convert_with(src, plain, False)
        pairs = pair_list(drive, root / "pairs.csv")
        n_pairs = len(pairs.read_text().splitlines()) - 1
        mb = drive.stat().st_size / 1e6
        sift = MatchingConfig(matcher="sift", detector="none")
        warm = AnnotateConfig(matching=sift, cache_dir=root / "cache")
        annotate(drive, root / "warmup.vpr.mcap", pairs_file=pairs, config=warm)

        def annotate_cold():
            stage = FrameMatchingStage(sift, FrameCache(None))
            annotate(drive, root / "cold.vpr.mcap", pairs_file=pairs, config=warm, stage=stage)

        work = {
            f"convert ({args.frames} frames, {folder_bytes(src) / 1e6:.0f} MB of source files)":
                (lambda: convert_with(src, root / "c1.mcap", True), lambda: convert_with(src, root / "c0.mcap", False)),
            f"read every message ({mb:.0f} MB drive)": (lambda: read_all(drive), lambda: read_all(drive)),
            "info": (lambda: describe(drive), lambda: describe(drive)),
            f"annotate {n_pairs} pairs, warm cache": (
                lambda: annotate(drive, root / "w1.vpr.mcap", pairs_file=pairs, config=warm),
                lambda: annotate(drive, root / "w0.vpr.mcap", pairs_file=pairs, config=warm)),
            f"annotate {n_pairs} pairs, cold (SIFT extraction)": (annotate_cold, annotate_cold),
        }
        best: dict[str, list[list[tuple[float, float]]]] = {name: [[], []] for name in work}
        for _ in range(args.repeat):
            for name, (checked, unchecked) in work.items():
                best[name][0].append(timed(checked))  # convert's "checked" = CRCs written
                with integrity.verification(False):
                    best[name][1].append(timed(unchecked))

    print(f"drive: {args.frames} frames {size[0]}x{size[1]} with LMS, LD-MRS, INS; {mb:.1f} MB MCAP; "
          f"best of {args.repeat}, interleaved; seconds (CPU: this process, all its threads)")
    print()
    print("| work | CRCs on, wall | CRCs off, wall | CRCs on, CPU | CRCs off, CPU | cost of the CRCs (CPU) |")
    print("|---|---|---|---|---|---|")
    for name, (on, off) in best.items():
        (w_on, c_on), (w_off, c_off) = min(on), min(off)
        c_on, c_off = min(c for _, c in on), min(c for _, c in off)
        print(f"| {name} | {w_on:.3f} | {w_off:.3f} | {c_on:.3f} | {c_off:.3f} | {100 * (c_on / c_off - 1):+.1f} % |")


if __name__ == "__main__":
    main()
