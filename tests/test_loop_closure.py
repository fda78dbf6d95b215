"""Loop closures within one drive: a synthetic drive that returns to where it started (``synth --loop-m``), with
exact ground truth; automatic pairs within one drive (``--min-gap``, facing the query's way); and a refusal that
names its real cause and the option that changes it."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.tiny_drives import tiny_drives
from vpr_mcap.annotate.candidates import PairSelectionConfig, Track, automatic_pairs, why_no_pairs
from vpr_mcap.cli import main
from vpr_mcap.geometry.se3 import rotation_from_rpy, transform_points
from vpr_mcap_converters.synthetic import (
    STREET_ORIGIN,
    SynthConfig,
    SyntheticWorld,
    T_vehicle,
    bonnet_rows,
    camera_matrix,
    demosaic_gbrg,
    mosaic_gbrg,
    read_poses,
    write_traversal,
)
from vpr_mcap_converters.synthetic.ins import LOOP_TURN_RADIUS_M
from vpr_mcap_converters.synthetic.writer import trajectory

LOOP = SynthConfig(frames=16, loop_m=20.0, seed=4, image_size=(160, 120), margin_m=10.0)
LAP_M = 2 * LOOP.loop_m + 2 * np.pi * LOOP_TURN_RADIUS_M  # 51.0 m: 6.4 s at 8 m/s, 16 frames are 1.5 laps


@pytest.fixture(scope="module")
def loop(tmp_path_factory) -> Path:
    return write_traversal(tmp_path_factory.mktemp("loop"), LOOP)


def _heading_deg(poses: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))


def test_a_loop_drive_returns_to_where_it_started_facing_the_same_way():
    traj = trajectory(LOOP)
    t0 = traj.t_ref_us
    times = t0 + np.arange(0, 20_000_000, 10_000)  # 20 s, every 10 ms: three laps
    local = traj.local_position(times)
    driven = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(local[:, :2], axis=0), axis=1))])
    lap_end = np.flatnonzero(driven >= LAP_M)[0]  # one lap driven (to the 8 cm the 10 ms step moves)
    poses = traj.vehicle_poses(times)
    assert np.linalg.norm(local[lap_end, :2] - local[0, :2]) < 0.2  # back where it started (the weave: < 8 cm)
    assert abs(_heading_deg(poses[[0, lap_end]]) @ [1, -1]) < 2  # facing north again
    # the circuit: north along the lane, back south in the other one (3.5 m to the east), never off the road
    y0 = LOOP.lane_y + LOOP.lateral_offset
    south = np.abs(np.abs(_heading_deg(poses)) - 180) < 1
    assert south.any() and np.allclose(local[south, 1], y0 + 2 * LOOP_TURN_RADIUS_M, atol=0.1)
    assert np.allclose(local[np.abs(_heading_deg(poses)) < 1, 1], y0, atol=0.1)
    assert local[:, 0].min() > LOOP.start_m - LOOP_TURN_RADIUS_M - 0.1
    assert local[:, 0].max() < LOOP.start_m + LOOP.loop_m + LOOP_TURN_RADIUS_M + 0.1
    # the velocity is the derivative of the position (the ground truth INS rows are written from both)
    step = np.gradient(local[:, :2], 1e-2, axis=0)
    away = np.min(np.abs(np.mod(driven, LAP_M)[:, None] - [0, LOOP.loop_m, LAP_M / 2, LAP_M - np.pi * 1.75, LAP_M]),
                  axis=1) > 0.2  # not at a joint of the circuit, where the curvature jumps
    assert np.abs(step - traj.local_velocity(times)[:, :2])[away].max() < 0.05  # 10 ms central difference on a turn


def test_a_loop_drive_is_rendered_and_scanned_at_its_ground_truth_poses(loop):
    """In a U-turn and on the way back, the written image is the world at the true camera pose and the LMS points
    lie on the world's surfaces (the truth is exact on the circuit as on the straight street)."""
    world = SyntheticWorld.for_traversal(loop)
    stamps, poses = read_poses(loop / "ground_truth" / "camera_poses.csv")
    heading = _heading_deg(poses)
    turning = int(np.argmin(np.abs(np.abs(heading) - 90)))  # the frame most across the street
    back = int(np.flatnonzero(np.abs(np.abs(heading) - 180) < 5)[0])
    size = LOOP.image_size
    rows = size[1] - bonnet_rows(size[1])
    for i in (turning, back):
        image = demosaic_gbrg(cv2.imread(str(loop / "stereo" / "centre" / f"{stamps[i]}.png"), cv2.IMREAD_UNCHANGED))
        here = demosaic_gbrg(mosaic_gbrg(world.render(poses[i], camera_matrix(size), size))).astype(float)
        turned = poses[i].copy()
        turned[:3, :3] = turned[:3, :3] @ rotation_from_rpy(0, 0, np.radians(10))
        other = demosaic_gbrg(mosaic_gbrg(world.render(turned, camera_matrix(size), size))).astype(float)
        corr = [np.corrcoef(image[:rows].ravel(), x[:rows].ravel())[0, 1] for x in (here, other)]
        assert corr[0] > 0.97 and corr[0] > corr[1] + 0.05, (i, corr)
    lms_t, lms_poses = read_poses(loop / "ground_truth" / "lms_front_poses.csv")
    lms_heading = _heading_deg(lms_poses)
    k = int(np.argmin(np.abs(np.abs(lms_heading) - 90)))
    scan = np.fromfile(loop / "lms_front" / f"{lms_t[k]}.bin", dtype="<f8").reshape(-1, 3)
    T_ws = lms_poses[k] @ T_vehicle("lms_front")
    points = transform_points(T_ws, np.column_stack([scan[:, :2], np.zeros(len(scan))]))
    rays = points - T_ws[:3, 3]
    depth, _, _ = world.raycast(np.broadcast_to(T_ws[:3, 3], rays.shape), rays)
    assert len(scan) > 100 and np.abs(depth - np.linalg.norm(rays, axis=1)).max() < 0.05  # 1 cm range noise
    assert np.abs((points - STREET_ORIGIN)[:, 1]).max() < 30  # the scan in the turn still sees this street


def _track(x: np.ndarray, y: np.ndarray, heading_deg: np.ndarray, seconds: np.ndarray) -> Track:
    rotations = np.stack([rotation_from_rpy(0, 0, np.radians(h)) for h in heading_deg])
    return Track(Path("drive.mcap"), (seconds * 1e9).astype(np.int64), np.c_[x, y, 0 * x], rotations=rotations)


def test_within_one_drive_a_revisit_is_a_positive_only_facing_the_same_way():
    """A drive north along a street (frames 2 m apart), back south 3.5 m to the side, and north again: the second
    pass pairs with the first (a loop closure); the southbound frames beside it face the other way, no positive."""
    x = np.r_[np.arange(0, 40, 2.0), np.arange(40, 0, -2.0), np.arange(0, 40, 2.0)]
    y = np.r_[np.zeros(20), np.full(20, 3.5), np.zeros(20)]
    heading = np.r_[np.zeros(20), np.full(20, 180.0), np.zeros(20)]
    drive = _track(x, y, heading, np.arange(60) * 0.25)
    cfg = PairSelectionConfig(positive_radius_m=4.0, negative_radius_m=8.0, min_gap_s=5.0, random_negatives=0)
    pairs = automatic_pairs(drive, drive, cfg, same_drive=True)
    positives = [p for p in pairs if p.label == 1]
    index = {int(t): i for i, t in enumerate(drive.times_ns)}
    assert positives and all(heading[index[p.query_timestamp]] == heading[index[p.reference_timestamp]]
                             for p in positives)
    assert {(index[p.query_timestamp] // 20, index[p.reference_timestamp] // 20) for p in positives} == {(0, 2), (2, 0)}
    assert all(abs(p.query_timestamp - p.reference_timestamp) >= 5e9 for p in pairs)
    # any heading (180 deg): the southbound frames 3.5 m beside a query become its positives
    anyway = automatic_pairs(drive, drive, PairSelectionConfig(positive_radius_m=4.0, negative_radius_m=8.0,
                                                               min_gap_s=5.0, max_heading_change_deg=180), True)
    assert any(heading[index[p.query_timestamp]] != heading[index[p.reference_timestamp]]
               for p in anyway if p.label == 1)


def test_why_no_pairs_names_the_real_cause_and_the_option():
    x = np.arange(0, 24, 2.0)  # 12 frames, 2 m and 1 s apart: a 11 s straight drive
    drive = _track(x, 0 * x, 0 * x, np.arange(12.0))
    short = why_no_pairs(drive, drive, PairSelectionConfig(positive_radius_m=5, negative_radius_m=5), True)
    assert "span only 11.0 s" in short and "30 s" in short and "--min-gap" in short
    assert automatic_pairs(drive, drive, PairSelectionConfig(positive_radius_m=5, negative_radius_m=5,
                                                             min_gap_s=2), True)  # what the message says works
    # no revisit: the frames at least 5 s apart are 10-22 m apart, between radii of 3 and 30 m
    between = why_no_pairs(drive, drive, PairSelectionConfig(positive_radius_m=3, negative_radius_m=30,
                                                             min_gap_s=5), True)
    assert between.startswith("the frames at least 5 s apart (--min-gap) are 10.0 m to 22.0 m apart: none within "
                              "3 m (--positive-radius) or beyond 30 m (--negative-radius)"), between
    assert "a smaller --min-gap pairs them" in between  # the frames 1 s apart are 2 m apart: within 3 m
    other = _track(x, 0 * x + 0.5, 0 * x, 1000 + np.arange(12.0))
    across = why_no_pairs(drive, other, PairSelectionConfig(positive_radius_m=0.1, negative_radius_m=40), False)
    assert across.startswith("the query and reference frames are 0.5 m to 22.0 m apart: none within 0.1 m"), across
    facing = _track(x, 0 * x + 0.5, 0 * x + 180, 1000 + np.arange(12.0))
    turned = why_no_pairs(drive, facing, PairSelectionConfig(positive_radius_m=3, negative_radius_m=40), False)
    assert "face more than 90 deg apart (pairs.max_heading_change_deg)" in turned, turned


def test_annotate_within_a_short_drive_says_the_min_gap_and_min_gap_changes_it(tmp_path_factory, tmp_path, capsys):
    drives = tiny_drives(tmp_path_factory)  # 6 frames at 4 Hz: 1.2 s of images
    out = tmp_path / "x.vpr.mcap"
    args = ["annotate", str(drives.a), "-o", str(out), "--matcher", "sift", "--positive-radius", "5",
            "--negative-radius", "5", "--cache-dir", str(drives.cache)]
    capsys.readouterr()
    assert main(args) == 2 and not out.exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {drives.a}: no automatic pairs: the drive's images span "
                                               "only 1.2 s"), err
    assert "30 s or more apart (--min-gap" in err[0] and "no frames within" not in err[0]
    assert main([*args, "--min-gap", "0.5", "-q"]) == 0 and out.exists()
