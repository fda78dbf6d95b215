"""Benchmark the synchronised reader: INS smoothing against ground truth, and peak memory vs drive length.

    python -m bench.sync [--frames 40] [--memory-frames 8]

1. Smoothing: on a synthetic drive with the NovAtel-like INS noise model, position/yaw RMSE of the raw
   ``/ins/pose`` track, the RTS-smoothed and the fixed-lag-smoothed tracks against the true vehicle poses,
   and the submap sharpness each gives: RMS error of every LMS-front point placed by the track versus
   placed by the true pose, in the world and in the camera frame of each image (+-20 m windows), which
   is what the depth lookup sees.
2. Memory: peak RSS (current RSS sampled at every frame, fresh subprocess, images decoded, submaps built) of the
   synchronised reader over a short drive and a 10x longer one, with the submap points held at most.
Prints markdown tables.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from vpr_mcap.geometry.interpolate import interpolate_poses
from vpr_mcap.geometry.se3 import invert
from vpr_mcap.geometry.smoothing import smooth_fixed_lag, smooth_rts
from vpr_mcap.io.codecs import array_from_pointcloud
from vpr_mcap.io.plugins import ConvertConfig, convert
from vpr_mcap.io.reader import iter_messages
from vpr_mcap.io.sources.source import open_source
from vpr_mcap.io.sync import read_pose_track
from vpr_mcap.timing import Timer
from vpr_mcap_converters.synthetic import SynthConfig, T_vehicle, read_poses, write_traversal

_RSS_CHILD = """
import json, sys
import psutil
from vpr_mcap.io.sources.source import open_source
from vpr_mcap.io.sync import FrameSynchroniser, SyncConfig
from vpr_mcap.timing import Timer
proc = psutil.Process()
base = peak = proc.memory_info().rss  # current RSS (not the high-water mark, which the imports set)
source = open_source(sys.argv[1])
sync = FrameSynchroniser(SyncConfig(smoothing=sys.argv[2]), source.roles, sys.argv[1])
timer, n = Timer(), 0
def use(frames):
    global n, peak
    for f in frames:
        f.image, f.submap_camera  # decode and build the submap, as a stage would (both are lazy)
        n += 1
        peak = max(peak, proc.memory_info().rss)
for topic, t, record in source.records(sync.topics):
    use(sync.push(topic, t, record))
use(sync.finish())
print(json.dumps({"frames": n, "s": timer.seconds, "base_kb": base / 1024, "peak_points": sync.peak_points,
                  "maxrss_kb": peak / 1024}))
"""


def make_drive(root: Path, cfg: SynthConfig) -> tuple[Path, Path]:
    folder = write_traversal(root, cfg)
    mcap = root / f"{folder.name}.mcap"
    convert(folder, mcap, ConvertConfig(workers=1))
    return folder, mcap


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def smoothing_table(folder: Path, mcap: Path, radius: float = 20.0) -> None:
    poses = read_pose_track(open_source(mcap))
    times, raw = poses.track.times_ns, poses.T_world_frame @ poses.track.poses
    t_ins_us, ins_true = read_poses(folder / "ground_truth" / "ins_poses.csv")
    assert np.array_equal(t_ins_us * 1000, times)
    truth = ins_true @ invert(T_vehicle("ins"))  # T_world_vehicle = T_world_ins inv(T_vehicle_ins)
    clock = Timer()
    rts = smooth_rts(times, raw)
    rts_s = clock.lap()
    lag = smooth_fixed_lag(times, raw)
    lag_s = clock.lap()
    tracks = {"raw INS": raw, "RTS (offline)": rts, "fixed lag, 50 samples": lag}
    scans = [(t, array_from_pointcloud(m)[0][:, :3].astype(float))
             for _, t, m in iter_messages(mcap, ["/lms_front/points"])]
    scan_t = np.array([t for t, _ in scans])
    inside = (scan_t >= times[0]) & (scan_t <= times[-1])
    scans = [s for s, ok in zip(scans, inside, strict=True) if ok]
    scan_t = scan_t[inside]
    T_vl = T_vehicle("lms_front")
    cam_t_us, _ = read_poses(folder / "ground_truth" / "camera_poses.csv")
    cam_t = cam_t_us * 1000
    true_scan = interpolate_poses(times, truth, scan_t) @ T_vl
    true_cam = interpolate_poses(times, truth, cam_t)
    print(f"drive: {len(times)} INS samples, {len(scans)} LMS scans, {len(cam_t)} frames; "
          f"RTS {1e3 * rts_s / len(times):.2f} ms/sample, fixed lag {1e3 * lag_s / len(times):.2f} ms/sample\n")
    print("| track | position RMSE (m) | yaw RMSE (deg) | LMS points, world RMS (m) | submap in camera frame RMS (m) |")
    print("|---|---|---|---|---|")
    for name, poses in tracks.items():
        pos = np.linalg.norm(poses[:, :3, 3] - truth[:, :3, 3], axis=1)
        dyaw = np.arctan2(poses[:, 1, 0], poses[:, 0, 0]) - np.arctan2(truth[:, 1, 0], truth[:, 0, 0])
        yaw = np.degrees(np.angle(np.exp(1j * dyaw)))
        est_scan = interpolate_poses(times, poses, scan_t) @ T_vl
        world = np.concatenate(
            [np.linalg.norm((p @ (Te[:3, :3] - Tt[:3, :3]).T) + (Te[:3, 3] - Tt[:3, 3]), axis=1)
             for (_, p), Te, Tt in zip(scans, est_scan, true_scan, strict=True)]
        )
        est_cam = interpolate_poses(times, poses, cam_t)
        cam_err = []
        for Tc_est, Tc_true in zip(est_cam, true_cam, strict=True):
            near = np.abs(true_scan[:, 0, 3] - Tc_true[0, 3]) <= radius
            A = invert(Tc_est)[None] @ est_scan[near]  # scan -> estimated camera
            B = invert(Tc_true)[None] @ true_scan[near]
            for (_, p), a, b in zip((s for s, k in zip(scans, near, strict=True) if k), A, B, strict=True):
                cam_err.append(np.linalg.norm(p @ (a[:3, :3] - b[:3, :3]).T + (a[:3, 3] - b[:3, 3]), axis=1))
        print(f"| {name} | {rms(pos):.4f} | {rms(yaw):.4f} | {rms(world):.4f} | {rms(np.concatenate(cam_err)):.4f} |")
    raw_err = rms(np.linalg.norm(raw[:, :3, 3] - truth[:, :3, 3], axis=1))
    assert rms(np.linalg.norm(rts[:, :3, 3] - truth[:, :3, 3], axis=1)) < raw_err, \
        "RTS moved the track away from the truth"


def memory_table(root: Path, frames: int) -> None:
    print("\n| drive | length (m) | frames | s | peak submap points held | peak RSS while reading (MB) "
          "| RSS after imports (MB) |")
    print("|---|---|---|---|---|---|---|")
    for scale in (1, 10):
        # camera at 1 Hz keeps the long drive cheap to render; length is what the reader's memory sees
        n = frames if scale == 1 else (frames - 1) * 10 + 1 + 50 // 8 * 9  # 10x the path, margins included
        cfg = SynthConfig(frames=n, seed=5, camera_hz=1.0)
        folder, mcap = make_drive(root / f"x{scale}", cfg)
        length = cfg.speed * (n - 1) / cfg.camera_hz + 2 * cfg.margin_m
        out = subprocess.run([sys.executable, "-c", _RSS_CHILD, str(mcap), "none"], capture_output=True, text=True,
                             check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"| {scale}x | {length:.0f} | {r['frames']} | {r['s']:.1f} | {r['peak_points']} | "
              f"{r['maxrss_kb'] / 1024:.0f} | {r['base_kb'] / 1024:.0f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=40, help="frames of the smoothing drive (4 Hz)")
    ap.add_argument("--memory-frames", type=int, default=8, help="frames of the short memory drive (1 Hz)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder, mcap = make_drive(Path(tmp) / "smooth", SynthConfig(frames=args.frames, seed=4))
        smoothing_table(folder, mcap)
        memory_table(Path(tmp), args.memory_frames)


if __name__ == "__main__":
    main()
