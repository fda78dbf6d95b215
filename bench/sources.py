"""Benchmark what a robot's log costs: ``vpr-mcap annotate`` of a drive as vpr-mcap writes it beside the same drive
as ROS 2 bags, whole processes from cold caches; then the peak memory of a streaming pass against the bag's size.

    python -m bench.sources [--frames 20] [--size 640x480] [--matcher sift] [--repeat 3]
                            [--memory-tiles 1,4,16] [--skip-memory]

1. Two synthetic drives (``--frames`` each at ``--size``, the second 1 m to the side), converted by vpr-mcap (the
   bonnet rows cut there, as a robot's log has none cut by annotate), and
   each written as ROS 2 bags by rosbags (``tests/ros_bags.py``: map ENU, base_link FLU, the optical frame, every
   message its native log time): ``raw`` (``sensor_msgs/Image`` rgb8 + ``nav_msgs/Odometry``) and ``compressed``
   (the native JPEG bytes as ``CompressedImage`` + the pose on ``/tf`` through a moving odom frame). Each variant
   is annotated (automatic pairs, ``--matcher``) with a new, empty frame cache per run, in turns (ABCABC, so the
   machine's load falls on all alike): the wall time of the whole process and its ratio to the native run.
2. Memory: one bag made ``--memory-tiles`` times longer (the drive repeated along its street, each copy later
   and further on), and ``vpr-mcap submap`` streamed over it (every message read, decoded where a role needs it,
   copied into the output, a submap every 10 frames): the peak RSS of the process against the bag's size.

Prints markdown. The machine may be shared: read the ratios, and the load column beside them.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil
from scipy.spatial.transform import Rotation

from bench.annotate import CLI, markdown
from tests.ros_bags import Msg, header2, odometry2, read_ros2_bag, ros2_bag_from_native, write_ros2_bag
from vpr_mcap.io.plugins import ConvertConfig, convert
from vpr_mcap.matching.preprocess import default_bonnet_rows
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

LIDAR = ["--topic", "lidar=/lms/points"]  # the bags have two LiDAR topics
VARIANTS = {"native": {}, "raw": {"image": "raw", "pose": "odom"},
            "compressed": {"image": "compressed", "pose": "tf", "odom": "moving"}}


def _drives(root: Path, frames: int, size: tuple[int, int]) -> dict[str, tuple[Path, Path]]:
    """``variant -> (query, reference)``: the native drives and their ROS 2 bags."""
    native = []
    for name, seed, offset in (("a", 1, 0.0), ("b", 2, 1.0)):
        folder = write_traversal(root / name, SynthConfig(frames=frames, seed=seed, lateral_offset=offset,
                                                          image_size=size))
        # the bonnet cut at conversion: annotate cuts none from a robot's log, so both forms match the same pixels
        convert(folder, root / f"{name}.mcap", ConvertConfig(workers=1, crop_bottom=default_bonnet_rows(size[1])))
        native.append(root / f"{name}.mcap")
    out = {"native": (native[0], native[1])}
    for variant, kw in VARIANTS.items():
        if kw:
            out[variant] = (ros2_bag_from_native(native[0], root / f"a_{variant}", **kw),
                            ros2_bag_from_native(native[1], root / f"b_{variant}", **kw))
    return out


def _size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else path.stat().st_size


def _run(args: list[str]) -> tuple[float, int]:
    """Wall seconds and peak RSS (bytes, the process and its children, sampled every 20 ms) of one ``vpr-mcap``."""
    start = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", CLI, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    watched, peak = psutil.Process(proc.pid), 0
    while proc.poll() is None:
        try:
            peak = max(peak, sum(p.memory_info().rss for p in [watched, *watched.children(recursive=True)]))
        except psutil.Error:  # it ended between poll() and the sample
            pass
        time.sleep(0.02)
    seconds = time.perf_counter() - start
    if proc.returncode:
        raise SystemExit(f"vpr-mcap {' '.join(args)} failed:\n{proc.stderr.read() if proc.stderr else ''}")
    return seconds, peak


def annotate_table(root: Path, drives: dict[str, tuple[Path, Path]], matcher: str, repeat: int) -> str:
    times: dict[str, list[float]] = {v: [] for v in drives}
    loads: list[float] = []
    for r in range(repeat):
        for variant, (query, reference) in drives.items():
            cache = root / f"cache-{variant}-{r}"
            loads.append(os.getloadavg()[0])
            seconds, _ = _run(["annotate", str(query), "--reference", str(reference), "-o",
                               str(root / f"{variant}.vpr.mcap"), "--matcher", matcher, "--cache-dir", str(cache),
                               "--overwrite", "-q", *([] if variant == "native" else LIDAR)])
            times[variant].append(seconds)
            shutil.rmtree(cache, ignore_errors=True)
    base = statistics.median(times["native"])
    rows = [[variant, f"{_size(drives[variant][0]) / 1e6:.1f}", f"{statistics.median(t):.2f}",
             f"{min(t):.2f}-{max(t):.2f}", f"{statistics.median(t) / base:.2f}x"] for variant, t in times.items()]
    return (markdown(["drive", "query MB", "annotate s (median)", "range", "vs native"], rows)
            + f"\n\n{repeat} runs each in turns; 1-min load average {min(loads):.1f}-{max(loads):.1f}")


def tiled_bag(bag: Path, out: Path, tiles: int) -> Path:
    """``bag`` repeated ``tiles`` times along its street: each copy's messages later by the bag's span and its
    poses further on by the distance the drive covers (stamps in the CDR rewritten with rosbags)."""
    messages = read_ros2_bag(bag)
    types = _types(bag)
    t0, t1 = messages[0][1], messages[-1][1]
    span = t1 - t0 + 100_000_000
    odom = [m for topic, _, m in messages if topic == "/odom"]
    start, end = (np.array([p.pose.pose.position.x, p.pose.pose.position.y, p.pose.pose.position.z])
                  for p in (odom[0], odom[-1]))
    step = end - start
    out_messages = []
    for k in range(tiles):
        shift = k * span
        for topic, t, msg in messages:
            if topic == "/tf_static":
                if k == 0:
                    out_messages.append(Msg(topic, types[topic], t, msg))
                continue
            stamp = t + shift
            if topic == "/odom":
                p = msg.pose.pose.position
                T = np.eye(4)
                T[:3, 3] = np.array([p.x, p.y, p.z]) + k * step
                q = msg.pose.pose.orientation
                T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
                msg = odometry2(stamp, msg.header.frame_id, msg.child_frame_id, T)
            elif hasattr(msg, "header"):
                msg.header = header2(stamp, msg.header.frame_id)
            out_messages.append(Msg(topic, types[topic], stamp, msg))
    write_ros2_bag(out, out_messages)
    return out


def _types(bag: Path) -> dict[str, str]:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        return {c.topic: c.msgtype for c in reader.connections}


def memory_table(root: Path, bag: Path, tiles: list[int]) -> str:
    rows = []
    for n in tiles:
        long = tiled_bag(bag, root / f"tiled{n}", n)
        seconds, rss = _run(["submap", str(long), "-o", str(root / f"tiled{n}.mcap"), "--every", "10",
                             "--overwrite", "-q", *LIDAR])
        size = _size(long)
        rows.append([str(n), f"{size / 1e6:.0f}", f"{rss / 2**20:.0f}", f"{seconds:.1f}"])
        shutil.rmtree(long, ignore_errors=True)
        (root / f"tiled{n}.mcap").unlink(missing_ok=True)
    return markdown(["tiles", "bag MB", "peak RSS MB (submap)", "s"], rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--matcher", default="sift")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--memory-tiles", default="1,4,16")
    ap.add_argument("--skip-memory", action="store_true")
    args = ap.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory(prefix="bench-sources-") as tmp:
        root = Path(tmp)
        drives = _drives(root, args.frames, (width, height))
        print(f"## annotate: a drive and its ROS 2 bags ({args.frames} frames at {args.size}, {args.matcher})\n")
        print(annotate_table(root, drives, args.matcher, args.repeat))
        if not args.skip_memory:
            print("\n## memory of a streaming pass against the bag's size (raw rgb8 images)\n")
            print(memory_table(root, drives["raw"][0], [int(v) for v in args.memory_tiles.split(",")]))


if __name__ == "__main__":
    main()
