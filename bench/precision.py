"""Measure the precision of the camera-frame LiDAR submap at UTM magnitudes against a float64 chain.

    python -m bench.precision [--frames 8]

A synthetic drive (UTM northing 5.7e6 m) is converted; every frame's camera-frame submap is compared
with the same scans placed in UTM and moved into the camera frame in float64 (scipy slerp of the raw
``/ins/pose``, composed into ``world``). Rows: float32 UTM world points (how scans were stored before
issue 8), the reader as it is on the drive as converted (poses in ``map``), and on the same messages posed
in UTM ``world`` (drives converted before the map frame). Columns: nearest-neighbour distance of each
point to the float64 cloud (median, 95th percentile) and the largest pointwise error. Prints markdown.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  # the stub names KDTree only
from scipy.spatial.transform import Rotation, Slerp

from vpr_mcap.choices import Smoothing
from vpr_mcap.geometry.se3 import invert
from vpr_mcap.geometry.tree import TransformTree
from vpr_mcap.io.codecs import array_from_pointcloud
from vpr_mcap.io.plugins import ConvertConfig, convert
from vpr_mcap.io.poses import add_transforms, world_of
from vpr_mcap.io.reader import iter_messages
from vpr_mcap.io.sources.roles import Role
from vpr_mcap.io.sources.source import open_source
from vpr_mcap.io.sync import FrameSynchroniser, SyncConfig, read_pose_track
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal


class Reference:
    """Float64 placement of a drive's LMS scans in UTM ``world``."""

    def __init__(self, mcap: Path) -> None:
        source = open_source(mcap)
        poses = read_pose_track(source)
        self.times, self.poses = poses.track.times_ns, poses.T_world_frame @ poses.track.poses  # UTM world, float64
        self.slerp = Slerp(self.times.astype(float), Rotation.from_matrix(self.poses[:, :3, :3]))
        self.static = TransformTree()
        for _, _, record in source.records(["/tf_static"]):
            add_transforms(self.static, record, static=True)
        self.scans = {t: array_from_pointcloud(msg)[0][:, :3].astype(np.float64)
                      for _, t, msg in iter_messages(mcap, ["/lms_front/points"])}

    def vehicle(self, t: int) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.slerp([float(t)]).as_matrix()[0]
        T[:3, 3] = [np.interp(t, self.times, self.poses[:, k, 3]) for k in range(3)]
        return T

    def world_points(self, t: int) -> np.ndarray:
        T = self.vehicle(t) @ self.extrinsic("lms_front")
        return self.scans[t] @ T[:3, :3].T + T[:3, 3]

    def camera_from_world(self, t: int) -> np.ndarray:
        return invert(self.vehicle(t) @ self.extrinsic("stereo_centre"))

    def extrinsic(self, frame: str) -> np.ndarray:
        T = self.static.lookup("vehicle", frame)
        assert T is not None, frame
        return T


def frames(mcap: Path, in_world: bool):
    """The reader's frames (raw INS), the ``/ins/pose`` messages re-posed in UTM ``world`` if asked."""
    cfg = SyncConfig(smoothing=Smoothing.NONE)
    source = open_source(mcap)
    sync = FrameSynchroniser(cfg, source.roles, mcap)
    for topic, t, record in source.records(sync.topics):
        if in_world and topic == source.roles.topic(Role.POSE):
            record = dataclasses.replace(record, frame_id="world", T=world_of(sync.tree, record.frame_id)[1] @ record.T)
        yield from sync.push(topic, t, record)
    yield from sync.finish()


def errors(got: np.ndarray, want: np.ndarray) -> tuple[np.ndarray, float]:
    """Nearest-neighbour distances of ``got`` to the cloud ``want``, and the largest pointwise error."""
    nn, _ = cKDTree(want).query(got.astype(np.float64))
    return nn, float(np.abs(got - want).max())


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--frames", type=int, default=8)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_traversal(Path(tmp), SynthConfig(frames=args.frames, seed=3))
        mcap = Path(tmp) / "drive.mcap"
        convert(folder, mcap, ConvertConfig(workers=1))
        ref = Reference(mcap)
        rows: dict[str, list] = {}
        for name, in_world in (("reader, drive posed in map (as converted)", False),
                               ("reader, same drive posed in UTM world", True)):
            for frame in frames(mcap, in_world):
                T_cw = ref.camera_from_world(frame.timestamp_ns)
                world = np.concatenate([ref.world_points(s.time_ns) for s in frame.window])
                want = world @ T_cw[:3, :3].T + T_cw[:3, 3]
                rows.setdefault(name, []).append(errors(frame.submap_camera, want))
                if not in_world:  # the storage before issue 8: float32 UTM points, into the camera frame
                    old = (world.astype(np.float32).astype(np.float64) @ T_cw[:3, :3].T
                           + T_cw[:3, 3]).astype(np.float32)
                    rows.setdefault("float32 UTM world points (before)", []).append(errors(old, want))
    n_points = sum(len(nn) for nn, _ in rows["float32 UTM world points (before)"])
    print(f"{args.frames} frames, {n_points} submap points; error of the camera-frame submap vs the float64 chain\n")
    print("| storage | NN median (mm) | NN p95 (mm) | max pointwise (mm) |")
    print("|---|---|---|---|")
    for name in ("float32 UTM world points (before)", "reader, drive posed in map (as converted)",
                 "reader, same drive posed in UTM world"):
        nn = np.concatenate([d for d, _ in rows[name]])
        worst = max(m for _, m in rows[name])
        print(f"| {name} | {np.median(nn) * 1e3:.4f} | {np.percentile(nn, 95) * 1e3:.4f} | {worst * 1e3:.4f} |")


if __name__ == "__main__":
    main()
