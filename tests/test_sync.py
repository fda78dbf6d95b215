"""Streaming reader, submap processor and the full geometry chain on synthetic drives with ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from vpr_mcap.cli import main
from vpr_mcap.contract import TOPIC_SUBMAP
from vpr_mcap.errors import InputError
from vpr_mcap.geometry.depth import FOUND, lookup_points
from vpr_mcap.geometry.icp import align_matched
from vpr_mcap.geometry.se3 import invert, so3_log, transform_points
from vpr_mcap.io.codecs import array_from_pointcloud, pose_from_msg, transform_from_msg
from vpr_mcap.io.plugins import ConvertConfig, convert
from vpr_mcap.io.reader import iter_messages, list_metadata
from vpr_mcap.io.sources.source import open_source
from vpr_mcap.io.sync import FrameSynchroniser, SyncConfig, iter_camera_frames
from vpr_mcap.processors.runner import run_processors
from vpr_mcap.processors.submap import SubmapProcessor
from vpr_mcap_converters.synthetic import SynthConfig, SyntheticWorld, read_poses, write_traversal
from vpr_mcap_converters.synthetic.camera import pixel_rays, project

LATERAL_M = 1.5  # the second traversal drives this far right of the first


@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    """Two traversals of one synthetic street (3 frames each): ``name -> (folder, drive.mcap)``."""
    root = tmp_path_factory.mktemp("drives")
    out = {}
    for name, seed, offset in (("ref", 1, 0.0), ("query", 2, LATERAL_M)):
        folder = write_traversal(root / name, SynthConfig(frames=3, seed=seed, lateral_offset=offset))
        mcap = root / f"{name}.mcap"
        convert(folder, mcap, ConvertConfig(lossless=True, workers=1))
        out[name] = (folder, mcap)
    return out


def truth(folder: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    t_us, poses = read_poses(folder / "ground_truth" / f"{name}_poses.csv")
    return t_us * 1000, poses


@pytest.mark.slow
def test_frames_carry_pose_calibration_and_submap(drives):
    folder, mcap = drives["ref"]
    frames = list(iter_camera_frames(mcap))
    t_ns, cams = truth(folder, "camera")
    assert [f.timestamp_ns for f in frames] == t_ns.tolist()
    for f, T_true in zip(frames, cams, strict=True):
        assert f.image.shape == (240, 320, 3) and f.image_size == (320, 240)
        assert f.K[0, 0] == pytest.approx(964.828979 / 4) and f.camera_frame_id == "stereo_centre"
        np.testing.assert_allclose(f.G_camera_image[:3, :3], [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-12)
        # INS noise is a few cm and a few hundredths of a degree
        assert np.linalg.norm(f.T_world_camera[:3, 3] - T_true[:3, 3]) < 0.25
        assert np.degrees(np.linalg.norm(so3_log(f.T_world_camera[:3, :3].T @ T_true[:3, :3]))) < 0.5
        assert f.submap_camera.dtype == np.float32 and len(f.submap_camera) > 10_000
        # poses are held in the drive's local map (metres from the first fix), the UTM offset beside them
        assert np.abs(f.T_map_vehicle[:3, 3]).max() < 100 and f.T_world_map[0, 3] > 5e6


def test_pose_tracks_are_in_world_so_drives_compare(drives):
    """Two drives have different ``map`` origins; ``read_pose_track`` finds ``world -> map`` so their positions
    compare (automatic pairs, distances), beside the stored map poses."""
    from vpr_mcap.io.sync import read_pose_track

    origins = []
    for name in ("ref", "query"):
        folder, mcap = drives[name]
        poses = read_pose_track(open_source(mcap))
        assert (poses.frame, poses.vehicle, poses.world) == ("map", "vehicle", "world")
        t_ns, local = poses.track.times_ns, poses.track.poses
        world = poses.T_world_frame @ local
        true_t, true_ins = truth(folder, "ins")
        assert np.array_equal(t_ns, true_t)
        T_vehicle_ins = transform_from_msg(next(m for _, _, m in iter_messages(mcap, ["/tf_static"])
                                                if m.child_frame_id == "ins"))
        true_vehicle = true_ins @ invert(T_vehicle_ins)
        assert np.abs(world[:, :3, 3] - true_vehicle[:, :3, 3]).max() < 0.3  # INS noise only
        origins.append(world[0, :3, 3] - local[0, :3, 3])
        assert np.abs(local[:, :3, 3]).max() < 100
    assert not np.array_equal(origins[0], origins[1])  # the two drives' maps differ; world is common


def test_submap_window_is_radius_along_the_path(drives):
    folder, mcap = drives["ref"]
    radius = 5.0
    frames = list(iter_camera_frames(mcap, SyncConfig(submap_radius_m=radius)))
    _, cams = truth(folder, "camera")
    _, lms = truth(folder, "lms_front")
    for f, T_true in zip(frames, cams, strict=True):
        world = f.submap_camera @ f.T_world_camera[:3, :3].T + f.T_world_camera[:3, 3]
        # the street runs north (world x); the LMS plane is 1.76 m ahead of the vehicle, tilted 6 deg from
        # vertical, so facade points up to 15 m high spread +-1.6 m along the street
        ahead = world[:, 0] - T_true[0, 3]
        assert ahead.min() > -radius + 1.76 - 2.0 and ahead.max() < radius + 1.76 + 2.0
        assert ahead.max() - ahead.min() > 2 * radius - 1.0
        # every scan taken while the vehicle was within the window is in it (541 beams, a few misses)
        near = np.abs(lms[:, 0, 3] - T_true[0, 3]) < radius - 0.3
        assert len(world) >= 400 * near.sum()


def test_reader_memory_is_bounded_by_the_window(drives):
    _, mcap = drives["ref"]
    total = sum(len(array_from_pointcloud(m)[0]) for _, _, m in iter_messages(mcap, ["/lms_front/points"]))
    peaks = {}
    for radius in (3.0, 10.0):
        # raw INS: the fixed-lag smoother (the default) also holds the scans of its 1-2 s look-ahead
        source = open_source(mcap)
        sync = FrameSynchroniser(SyncConfig(submap_radius_m=radius, smoothing="none"), source.roles, mcap)
        frames = [f for topic, t, m in source.records(sync.topics) for f in sync.push(topic, t, m)]
        frames += sync.finish()
        assert len(frames) == 3
        peaks[radius] = sync.peak_points
    assert peaks[3.0] < 0.5 * peaks[10.0] < 0.5 * total  # held scans scale with the window, not the drive


def test_submap_is_the_window_at_release_even_when_read_later(drives):
    """``submap_camera`` is built on first use from the scans of the frame's window when it was released,
    not from what the synchroniser holds by then (it forgets scans as soon as no held frame needs them)."""
    _, mcap = drives["ref"]
    at_release = []

    class Recording(FrameSynchroniser):
        def _build(self, frame):
            built = super()._build(frame)
            at_release.append(transform_points(invert(built.T_map_camera), self.submap.window(frame.arc_m)))
            return built

    source = open_source(mcap)
    sync = Recording(SyncConfig(submap_radius_m=3.0), source.roles, mcap)
    frames = [f for topic, t, m in source.records(sync.topics) for f in sync.push(topic, t, m)]
    frames += sync.finish()
    assert len(frames) == 3 and "submap_camera" not in vars(frames[0])  # not built until asked for
    assert len(sync.submap.window(frames[0].arc_m)) < len(at_release[0])  # its early scans are gone now
    for f, expected in zip(frames, at_release, strict=True):
        assert f.submap_camera.dtype == np.float32 and len(f.submap_camera) > 1000
        np.testing.assert_allclose(f.submap_camera, expected, rtol=0, atol=1e-5)  # float64 path vs float32 offsets


@pytest.mark.slow
def test_smoothing_modes_agree_with_the_truth(drives):
    folder, mcap = drives["ref"]
    _, cams = truth(folder, "camera")
    errors = {}
    for mode in ("none", "rts", "fixed_lag"):
        frames = list(iter_camera_frames(mcap, SyncConfig(smoothing=mode)))
        assert len(frames) == 3
        errors[mode] = np.mean([np.linalg.norm(f.T_world_camera[:3, 3] - T[:3, 3])
                                for f, T in zip(frames, cams, strict=True)])
    assert errors["rts"] < 0.25 and errors["fixed_lag"] < 0.25
    with pytest.raises(ValueError, match="smoothing"):
        SyncConfig(smoothing="kalman")
    # the streaming fixed-lag smoother is the default (issue 8: annotate and submap used raw INS)
    assert SyncConfig().smoothing == "fixed_lag"
    default = list(iter_camera_frames(mcap))
    lagged = list(iter_camera_frames(mcap, SyncConfig(smoothing="fixed_lag")))
    assert all(np.array_equal(a.T_map_vehicle, b.T_map_vehicle) for a, b in zip(default, lagged, strict=True))
    # a submap processor without a synchroniser reads the drive's poses when the runner binds it: rts too
    rts = SubmapProcessor(SyncConfig(smoothing="rts"), every=0)
    run_processors(mcap, None, [rts], copy_input=False)
    smoothed = list(iter_camera_frames(mcap, SyncConfig(smoothing="rts")))
    assert rts.topics and len(smoothed) == 3


def true_correspondences(q, Tq: np.ndarray, r, Tr: np.ndarray, query_world: SyntheticWorld,
                         ref_world: SyntheticWorld) -> tuple[np.ndarray, np.ndarray]:
    """True pixels (M, 2) in the query and the reference image of world points the reference camera sees
    (ray cast) and the query camera sees too (same first hit), above the bonnet in both."""
    w, h = r.image_size
    origins, dirs = pixel_rays(Tr, r.K, (w, h))
    depth, X, _ = ref_world.raycast(origins[::17], dirs[::17])
    X = X[np.isfinite(depth)]
    uv_r, _ = project(Tr, r.K, X)
    uv_q, z_q = project(Tq, q.K, X)
    seen, _, _ = query_world.raycast(np.broadcast_to(Tq[:3, 3], X.shape), X - Tq[:3, 3])
    bonnet = h * (1 - 160 / 960)
    visible = (
        (z_q > 0.5) & (uv_q[:, 0] >= 0) & (uv_q[:, 0] < w - 0.5) & (uv_q[:, 1] >= 0) & (uv_q[:, 1] < bonnet)
        & (uv_r[:, 1] < bonnet) & (np.abs(seen - np.linalg.norm(X - Tq[:3, 3], axis=1)) < 0.05)
    )
    return uv_q[visible], uv_r[visible]


def frame_pairs(drives, config: SyncConfig | None = None):
    """``(query frame, its true pose, nearest reference frame, its true pose)`` for every query frame."""
    ref_folder, ref_mcap = drives["ref"]
    query_folder, query_mcap = drives["query"]
    refs, queries = list(iter_camera_frames(ref_mcap, config)), list(iter_camera_frames(query_mcap, config))
    _, ref_true = truth(ref_folder, "camera")
    _, query_true = truth(query_folder, "camera")
    for q, Tq in zip(queries, query_true, strict=True):
        j = int(np.argmin(np.linalg.norm(ref_true[:, :3, 3] - Tq[:3, 3], axis=1)))
        yield q, Tq, refs[j], ref_true[j]


@pytest.mark.slow
def test_full_chain_relative_pose_between_traversals(drives):
    """Projected submap + box search at the true pixels of world points + matched ICP vs the true pose."""
    ref_world, query_world = SyntheticWorld(world_seed=0, seed=1), SyntheticWorld(world_seed=0, seed=2)
    rot_errors, t_errors = [], []
    for q, Tq, r, Tr in frame_pairs(drives):
        uv_q, uv_r = true_correspondences(q, Tq, r, Tr, query_world, ref_world)
        p_q, why_q = lookup_points(q.submap_camera, q.K, q.G_camera_image, q.image_size, uv_q)
        p_r, why_r = lookup_points(r.submap_camera, r.K, r.G_camera_image, r.image_size, uv_r)
        both = (why_q == FOUND) & (why_r == FOUND)
        assert both.sum() > 100
        result = align_matched(p_q[both], p_r[both])
        assert result.ok
        T_true = invert(Tr @ r.T_vehicle_camera) @ Tq @ q.T_vehicle_camera  # p_ref = T p_query
        rot_errors.append(np.degrees(np.linalg.norm(so3_log(result.R.T @ T_true[:3, :3]))))
        t_errors.append(np.linalg.norm(result.t - T_true[:3, 3]))
        assert np.linalg.norm(T_true[:3, 3]) > LATERAL_M - 0.1  # the two cameras really are apart
    # measured on this data (320x240, INS noise of the synthetic NovAtel model): rotation 0.3-1.4 deg,
    # translation 0.08-0.35 m; docs/geometry.md states the tolerance
    assert max(rot_errors) < 2.5 and max(t_errors) < 0.5
    assert np.mean(rot_errors) < 1.5 and np.mean(t_errors) < 0.3


class Float64Chain:
    """An independent float64 implementation of the submap chain of one drive, at UTM magnitudes: raw
    ``/ins/pose`` composed into ``world`` (UTM, via ``/tf_static``), scipy's slerp and linear positions,
    every LMS point placed in UTM and moved into the camera frame without leaving float64."""

    def __init__(self, mcap: Path) -> None:
        self.static, times, poses, self.scans = {}, [], [], {}
        for topic, t, m in iter_messages(mcap, ["/tf_static", "/ins/pose", "/lms_front/points"]):
            if topic == "/tf_static":
                self.static[m.child_frame_id] = (m.parent_frame_id, transform_from_msg(m))
            elif topic == "/ins/pose":
                times.append(t)
                poses.append(self.to("world", m.frame_id) @ pose_from_msg(m.pose))
            else:
                self.scans[t] = array_from_pointcloud(m)[0][:, :3].astype(np.float64)
        self.times, self.poses = np.array(times), np.array(poses)
        assert np.abs(self.poses[:, 0, 3]).min() > 5e6  # UTM northings: where float32 steps are 0.5 m
        self.slerp = Slerp(self.times.astype(float), Rotation.from_matrix(self.poses[:, :3, :3]))

    def to(self, root: str, frame: str) -> np.ndarray:
        T = np.eye(4)
        while frame != root:
            parent, T_parent = self.static[frame]
            frame, T = parent, T_parent @ T
        return T

    def vehicle(self, t: int) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.slerp([float(t)]).as_matrix()[0]
        T[:3, 3] = [np.interp(t, self.times, self.poses[:, k, 3]) for k in range(3)]
        return T

    def submap_camera(self, frame) -> np.ndarray:
        """The frame's window (the same scans, by time) in its camera frame, all in float64."""
        T_camera_world = invert(self.vehicle(frame.timestamp_ns) @ self.to("vehicle", "stereo_centre"))
        parts = []
        for scan in frame.window:
            T = T_camera_world @ self.vehicle(scan.time_ns) @ self.to("vehicle", "lms_front")
            parts.append(self.scans[scan.time_ns] @ T[:3, :3].T + T[:3, 3])
        return np.concatenate(parts)


def reference_icp(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``dst = R src + t`` by scipy's Wahba solver on the centred sets (not our SVD)."""
    rotation = Rotation.align_vectors(dst - dst.mean(axis=0), src - src.mean(axis=0))[0]
    R = rotation.as_matrix()
    return R, dst.mean(axis=0) - R @ src.mean(axis=0)


def posed_in_world(mcap: Path, out: Path) -> Path:
    """A copy of a drive with ``/ins/pose`` in UTM ``world`` and no ``map`` frame: drives converted before
    the map frame, or by a converter that poses in UTM."""
    from vpr_mcap.io.codecs import pose_in_frame
    from vpr_mcap.io.writer import McapWriter

    T_world_map = None
    with McapWriter(out) as writer:
        for topic, t, msg in iter_messages(mcap):
            if topic == "/tf_static" and msg.child_frame_id == "map":
                T_world_map = transform_from_msg(msg)
            elif topic == "/ins/pose":
                writer.write(topic, pose_in_frame(T_world_map @ pose_from_msg(msg.pose), t, "world"), t)
            else:
                writer.write(topic, msg, t)
    return out


@pytest.fixture(scope="module", params=["map", "world"])
def posed_drives(request, drives, tmp_path_factory):
    """The drives as converted (poses in the local ``map``) and as copies posed in UTM ``world``."""
    if request.param == "map":
        return drives
    root = tmp_path_factory.mktemp("world-posed")
    return {name: (folder, posed_in_world(mcap, root / f"{name}.mcap")) for name, (folder, mcap) in drives.items()}


@pytest.mark.slow
def test_geometry_at_utm_magnitudes_equals_a_float64_chain(posed_drives):
    """Issue 8: float32 world points lost up to 0.25 m at UTM northings (nearest-neighbour error to the
    float64 cloud: median 5 cm, p95 9 cm). Submap points, depth per keypoint and ICP must agree with
    the float64 chain to 1 mm / 1e-6 rad (measured: a few micrometres), whether the drive's poses are
    in the local ``map`` or in UTM ``world``."""
    drives = posed_drives
    chains = {name: Float64Chain(drives[name][1]) for name in drives}
    ref_world, query_world = SyntheticWorld(world_seed=0, seed=1), SyntheticWorld(world_seed=0, seed=2)
    for q, Tq, r, Tr in frame_pairs(drives, SyncConfig(smoothing="none")):
        reference = {"q": chains["query"].submap_camera(q), "r": chains["ref"].submap_camera(r)}
        for key, frame in (("q", q), ("r", r)):
            assert frame.submap_camera.shape == reference[key].shape
            assert np.abs(frame.submap_camera - reference[key]).max() < 1e-4
        uv_q, uv_r = true_correspondences(q, Tq, r, Tr, query_world, ref_world)
        ours, theirs = [], []
        for frame, uv, key in ((q, uv_q, "q"), (r, uv_r, "r")):
            got, why = lookup_points(frame.submap_camera, frame.K, frame.G_camera_image, frame.image_size, uv)
            want, why64 = lookup_points(reference[key], frame.K, frame.G_camera_image, frame.image_size, uv)
            assert np.mean(why != why64) < 0.002 and (why == FOUND).sum() > 100
            found = (why == FOUND) & (why64 == FOUND)
            error = np.abs(got[found] - want[found]).max(axis=1)  # depth (and the whole point) per keypoint
            # the z-buffer and the box edges are discontinuous: two points on one pixel whose depths differ
            # by less than the micrometres between the chains may swap, so allow 1 keypoint in 500 (none now)
            assert np.median(error) < 1e-5 and np.mean(error > 1e-3) < 0.002
            ours.append(got)
            theirs.append(want)
        both = np.isfinite(ours[0]).all(axis=1) & np.isfinite(ours[1]).all(axis=1)
        result = align_matched(ours[0][both], ours[1][both])
        R64, t64 = reference_icp(theirs[0][both], theirs[1][both])
        assert result.ok and np.linalg.norm(so3_log(result.R.T @ R64)) < 1e-6
        assert np.linalg.norm(result.t - t64) < 1e-3


def test_submap_processor_writes_pointclouds_next_to_the_input(drives, tmp_path):
    _, mcap = drives["ref"]
    out = tmp_path / "with_submap.mcap"
    report = run_processors(mcap, out, [SubmapProcessor(SyncConfig(submap_radius_m=10.0), every=2)])
    frames = list(iter_camera_frames(mcap, SyncConfig(submap_radius_m=10.0)))
    clouds = [(t, m) for _, t, m in iter_messages(out, [TOPIC_SUBMAP])]
    assert report.emitted == {TOPIC_SUBMAP: 2}
    assert [t for t, _ in clouds] == [frames[0].timestamp_ns, frames[2].timestamp_ns]
    points, names = array_from_pointcloud(clouds[1][1])
    assert names == ["x", "y", "z"] and clouds[1][1].frame_id == "stereo_centre"
    np.testing.assert_array_equal(points, frames[2].submap_camera)
    n_in = sum(1 for _ in iter_messages(mcap))
    assert sum(1 for _ in iter_messages(out)) == n_in + 2
    assert "vpr_mcap.source" in list_metadata(out) and list_metadata(out)["vpr_mcap.submap"]["every"] == "2"


def test_cli_submap_and_bad_input(drives, tmp_path):
    _, mcap = drives["ref"]
    out = tmp_path / "cli.mcap"
    assert main(["submap", str(mcap), "-o", str(out), "--every", "3"]) == 0
    assert sum(1 for _ in iter_messages(out, [TOPIC_SUBMAP])) == 1
    assert main(["submap", str(tmp_path / "missing.mcap"), "-o", str(tmp_path / "x.mcap")]) == 2
    assert not (tmp_path / "x.mcap").exists()
    # every smoothing mode on the command line, recorded in the output; fixed_lag by default
    assert list_metadata(out)["vpr_mcap.submap"]["smoothing"] == "fixed_lag"
    assert main(["submap", str(mcap), "-o", str(tmp_path / "rts.mcap"), "--every", "3", "--smoothing", "rts"]) == 0
    assert list_metadata(tmp_path / "rts.mcap")["vpr_mcap.submap"]["smoothing"] == "rts"
    rts_cloud = next(m for _, _, m in iter_messages(tmp_path / "rts.mcap", [TOPIC_SUBMAP]))
    lag_cloud = next(m for _, _, m in iter_messages(out, [TOPIC_SUBMAP]))
    assert rts_cloud.data != lag_cloud.data  # a different smoother, a (slightly) different submap
    assert main(["submap", str(mcap), "-o", str(tmp_path / "y.mcap"), "--smoothing", "kalman"]) == 2
    assert not (tmp_path / "y.mcap").exists()
    # a drive without static transforms cannot place its scans: InputError naming the file
    no_tf = tmp_path / "no_tf.mcap"
    from vpr_mcap.io.reader import copy_messages
    from vpr_mcap.io.writer import McapWriter

    with McapWriter(no_tf) as writer:
        copy_messages(mcap, writer, topics=["/ins/pose", "/lms_front/points", "/stereo/centre/image",
                                            "/stereo/centre/camera_info"])
    with pytest.raises(InputError, match="no_tf.mcap.*lms_front"):
        list(iter_camera_frames(no_tf))
    assert main(["submap", str(no_tf), "-o", str(tmp_path / "z.mcap")]) == 2
    assert not (tmp_path / "z.mcap").exists()
