"""Geometry stage against ground truth: interpolation, ICP, projection, box-search depth, INS smoothing."""

from __future__ import annotations

import numpy as np
import pytest

from vpr_mcap.geometry.depth import BOX_TOO_WIDE, DEPTH_SPREAD, FOUND, NO_DEPTH, DepthConfig, lookup_points
from vpr_mcap.geometry.icp import STATUS_DEGENERATE, STATUS_TOO_FEW, align_matched, pose_features, sum_euler_deg
from vpr_mcap.geometry.interpolate import interpolate_poses
from vpr_mcap.geometry.projection import zbuffer_project
from vpr_mcap.geometry.se3 import (
    invert,
    pose_from_xyzrpy,
    quaternion_from_rotation,
    rotation_from_quaternion,
    rotation_from_rpy,
    rpy_from_rotation,
    so3_exp,
    so3_log,
    transform_points,
    xyzrpy_from_pose,
)
from vpr_mcap.geometry.smoothing import SmootherConfig, smooth_fixed_lag, smooth_rts
from vpr_mcap.geometry.submap import PlacedScan, RollingSubmap, path_length, place_scan, window_in_frame
from vpr_mcap_converters.synthetic import SynthConfig, Trajectory
from vpr_mcap_converters.synthetic.ins import ins_solution

G = np.array([[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
K = np.array([[200.0, 0.0, 159.5], [0.0, 200.0, 119.5], [0.0, 0.0, 1.0]])
SIZE = (320, 240)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    w = rng.normal(size=3)
    return so3_exp(w / np.linalg.norm(w) * rng.uniform(0.1, 3.0))


# ---------------------------------------------------------------------------- rotations


def _elementary(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rz(yaw) @ Ry(pitch) @ Rx(roll) from the three elementary rotations, written out."""
    c, s = np.cos, np.sin
    rx = np.array([[1, 0, 0], [0, c(roll), -s(roll)], [0, s(roll), c(roll)]])
    ry = np.array([[c(pitch), 0, s(pitch)], [0, 1, 0], [-s(pitch), 0, c(pitch)]])
    rz = np.array([[c(yaw), -s(yaw), 0], [s(yaw), c(yaw), 0], [0, 0, 1]])
    return rz @ ry @ rx


def test_closed_form_euler_angles_follow_the_robotcar_convention_and_equal_scipys():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(4)
    for roll, pitch, yaw in rng.uniform(-1, 1, (50, 3)) * [3.1, 1.5, 3.1]:
        R = rotation_from_rpy(roll, pitch, yaw)
        np.testing.assert_allclose(R, _elementary(roll, pitch, yaw), atol=1e-14)
        np.testing.assert_allclose(R, Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix(), atol=1e-14)
        np.testing.assert_allclose(rpy_from_rotation(R), [roll, pitch, yaw], atol=1e-12)
        T = pose_from_xyzrpy(1.0, -2.0, 3.0, roll, pitch, yaw)
        np.testing.assert_allclose(xyzrpy_from_pose(T), [1.0, -2.0, 3.0, roll, pitch, yaw], atol=1e-12)
    # gimbal lock (pitch +-90 deg): yaw and roll are one angle, all of it in yaw
    locked = rpy_from_rotation(_elementary(0.4, np.pi / 2, 0.1))
    assert locked[0] == 0.0 and locked[2] == pytest.approx(0.1 - 0.4, abs=1e-9)
    np.testing.assert_allclose(rotation_from_rpy(*locked), _elementary(0.4, np.pi / 2, 0.1), atol=1e-12)


def test_closed_form_quaternions_equal_scipys():
    """Each branch of the closed form (trace > 0, and each diagonal entry the largest) against Rotation."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    rotations = [random_rotation(rng) for _ in range(200)]
    rotations += [_elementary(np.pi - 0.01, 0, 0), _elementary(0, np.pi - 0.01, 0), _elementary(0, 0, np.pi - 0.01)]
    for R in rotations:
        q = quaternion_from_rotation(R)
        np.testing.assert_allclose(q, Rotation.from_matrix(R).as_quat(canonical=True), atol=1e-12)
        assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(rotation_from_quaternion(q), R, atol=1e-12)
        np.testing.assert_allclose(rotation_from_quaternion(3.0 * q), R, atol=1e-12)  # normalised first


# ---------------------------------------------------------------------------- interpolation, frames


def test_interpolation_90_degree_turn_and_frame_convention():
    # vehicle drives north (x) then has turned east (y, yaw +90 deg) 10 m north-east, in NED
    poses = np.stack([pose_from_xyzrpy(0, 0, 0, 0, 0, 0), pose_from_xyzrpy(10, 10, 0, 0, 0, np.pi / 2)])
    times = np.array([1_000, 3_000], dtype=np.int64)
    mid = interpolate_poses(times, poses, 2_000)[0]
    np.testing.assert_allclose(mid[:3, 3], [5, 5, 0], atol=1e-12)
    np.testing.assert_allclose(mid[:3, :3], rotation_from_rpy(0, 0, np.pi / 4), atol=1e-12)
    quarter = interpolate_poses(times, poses, 1_500)[0]
    np.testing.assert_allclose(quarter[:3, :3], rotation_from_rpy(0, 0, np.pi / 8), atol=1e-12)
    # T_world_vehicle maps vehicle points to world: 1 m ahead of the turned vehicle is 1 m east of it
    np.testing.assert_allclose(transform_points(poses[1], [[1.0, 0.0, 0.0]])[0], [10, 11, 0], atol=1e-12)
    np.testing.assert_allclose(transform_points(invert(poses[1]), [[10.0, 11.0, 0.0]])[0], [1, 0, 0], atol=1e-12)


def test_interpolation_is_exact_on_samples_and_refuses_outside():
    rng = np.random.default_rng(3)
    poses = np.stack([pose_from_xyzrpy(*rng.normal(size=3) * 10, *rng.normal(size=3)) for _ in range(5)])
    times = np.array([0, 10, 25, 26, 40], dtype=np.int64)
    out = interpolate_poses(times, poses, times)
    assert np.array_equal(out, poses)  # bit-exact, not just close
    with pytest.raises(ValueError, match="outside the pose samples"):
        interpolate_poses(times, poses, [41])
    with pytest.raises(ValueError, match="outside the pose samples"):
        interpolate_poses(times, poses, [-1])
    # midway between samples: rotation on the geodesic, half the relative angle from each end
    mid = interpolate_poses(times, poses, [5])[0]
    a = np.linalg.norm(so3_log(poses[0][:3, :3].T @ mid[:3, :3]))
    b = np.linalg.norm(so3_log(mid[:3, :3].T @ poses[1][:3, :3]))
    assert a == pytest.approx(b, abs=1e-9)


def test_so3_log_exp_round_trip():
    w = np.random.default_rng(0).normal(size=(100, 3))
    w *= (np.random.default_rng(1).uniform(0, 3.1, 100) / np.linalg.norm(w, axis=1))[:, None]
    np.testing.assert_allclose(so3_log(so3_exp(w)), w, atol=1e-9)


def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation about a unit axis, written out here (independent of se3 and scipy)."""
    x, y, z = axis
    c, s, C = np.cos(angle), np.sin(angle), 1.0 - np.cos(angle)
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


@pytest.mark.parametrize("angle", [np.pi, np.pi - 1e-6, np.pi - 1e-9, np.pi - 1e-3, 1e-3, 1e-8, 0.0])
def test_so3_log_at_pi_near_pi_and_near_zero(angle):
    # the trace formula returned 0 at pi (a 180 deg error) and was 0.008 deg off at pi - 1e-6
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    w = so3_log(_rodrigues(axis, angle))
    assert np.linalg.norm(w) == pytest.approx(angle, abs=1e-12)
    if angle > 0:
        sign = 1.0 if angle < np.pi else np.sign(w @ axis)  # at exactly pi, -axis is the same rotation
        np.testing.assert_allclose(w / np.linalg.norm(w), sign * axis, atol=1e-9)
    np.testing.assert_allclose(so3_exp(w), _rodrigues(axis, angle), atol=1e-14)
    # batched: a stack keeps its leading shape
    assert so3_log(np.stack([_rodrigues(axis, angle)] * 4).reshape(2, 2, 3, 3)).shape == (2, 2, 3)


# ------------------------------------------------------------------------------------------- ICP


def test_icp_exact_correspondences_recover_random_transform():
    rng = np.random.default_rng(7)
    for _ in range(20):
        R, t = random_rotation(rng), rng.normal(size=3) * 20
        src = rng.normal(size=(rng.integers(3, 300), 3)) * 10
        result = align_matched(src, src @ R.T + t)
        assert result.ok and result.status == "ok"
        np.testing.assert_allclose(result.R, R, atol=1e-9)
        np.testing.assert_allclose(result.t, t, atol=1e-9)


def test_icp_coplanar_points_get_a_rotation_not_a_reflection():
    rng = np.random.default_rng(8)
    src = np.column_stack([rng.uniform(-10, 10, 50), rng.uniform(-10, 10, 50), np.zeros(50)])  # a road
    R, t = random_rotation(rng), np.array([1.0, -2.0, 0.5])
    result = align_matched(src, src @ R.T + t)
    assert np.linalg.det(result.R) == pytest.approx(1.0)
    np.testing.assert_allclose(result.R, R, atol=1e-9)
    mirrored = src * [1, 1, -1] + [0, 0, 1]  # a reflected copy of non-planar points has no rotation fit
    cloud = rng.normal(size=(30, 3))
    reflected = align_matched(cloud, cloud * [-1, 1, 1])
    assert np.linalg.det(reflected.R) == pytest.approx(1.0) and reflected.rmse_m > 0.1
    assert align_matched(src, mirrored).ok


def test_icp_noise_error_within_expected_bound():
    rng = np.random.default_rng(9)
    n, spread, sigma = 400, 5.0, 0.02
    rot_err, trans_err = [], []
    for _ in range(20):
        R, t = random_rotation(rng), rng.normal(size=3) * 5
        src = rng.normal(size=(n, 3)) * spread
        dst = src @ R.T + t + rng.normal(size=(n, 3)) * sigma
        res = align_matched(src, dst)
        rot_err.append(np.linalg.norm(so3_log(res.R.T @ R)))
        trans_err.append(np.linalg.norm(res.t - t))
        assert res.rmse_m == pytest.approx(sigma * np.sqrt(3), rel=0.15)
    # first-order theory: rotation error per axis ~ sigma / (spread * sqrt(2 n)); translation ~ sigma / sqrt(n)
    expect_rot = np.sqrt(3) * sigma / (spread * np.sqrt(2 * n))
    expect_t = np.sqrt(3) * sigma / np.sqrt(n)
    assert np.sqrt(np.mean(np.square(rot_err))) < 2 * expect_rot
    assert np.sqrt(np.mean(np.square(trans_err))) < 2 * expect_t
    assert max(rot_err) < 4 * expect_rot and max(trans_err) < 4 * expect_t


def test_icp_degenerate_inputs_flag_and_nan_features():
    few = align_matched(np.zeros((2, 3)), np.ones((2, 3)))
    assert not few.ok and few.status == STATUS_TOO_FEW and few.n_pairs == 2
    line = np.outer(np.arange(10.0), [1.0, 2.0, 3.0])
    collinear = align_matched(line, line + 1)
    assert not collinear.ok and collinear.status == STATUS_DEGENERATE
    coincident = align_matched(np.ones((5, 3)), np.ones((5, 3)))
    assert coincident.status == STATUS_DEGENERATE
    nan_rows = np.vstack([np.eye(3), np.full((3, 3), np.nan)])
    assert align_matched(nan_rows, nan_rows).n_pairs == 3
    assert np.isnan(pose_features(few)).all() and np.isnan(pose_features(collinear)).all()  # no magic numbers


def test_pose_features_values():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(20, 3))
    R = rotation_from_rpy(0.1, -0.2, 0.3)
    res = align_matched(src, src @ R.T + [3.0, 4.0, 0.0])
    sum_euler, norm_t = pose_features(res)
    assert sum_euler == pytest.approx(np.degrees(0.6), abs=1e-9)
    assert norm_t == pytest.approx(5.0, abs=1e-9)
    assert sum_euler_deg(np.eye(3)) == 0.0


# ------------------------------------------------------------------------------ projection, depth


def plane_points(depth: float, u_range: tuple[float, float], step_px: float = 0.5) -> np.ndarray:
    """Camera-frame points of a fronto-parallel plane at ``depth``, dense in pixel columns ``u_range``."""
    # samples a quarter pixel off the pixel centres, so no sample sits on a rounding boundary
    u, v = np.meshgrid(np.arange(*u_range, step_px) + 0.25, np.arange(0, SIZE[1], step_px) + 0.25)
    q = np.stack([(u.ravel() - K[0, 2]) / K[0, 0] * depth, (v.ravel() - K[1, 2]) / K[1, 1] * depth,
                  np.full(u.size, depth)], 1)
    return transform_points(G, q)


def test_zbuffer_keeps_nearest_point_per_pixel():
    far, near = plane_points(10.0, (0, 320), 1.0), plane_points(4.0, (100, 140), 1.0)
    both = np.vstack([far, near, far[:10] + [0.0, 0.0, 0.0]])  # duplicates too
    img = zbuffer_project(both, K, G, SIZE)
    depth = img.depth
    assert depth.shape == (240, 320)
    np.testing.assert_allclose(depth[:, 100:140], 4.0)
    np.testing.assert_allclose(depth[:, :100], 10.0)
    behind = zbuffer_project(-far, K, G, SIZE)  # points behind the camera project nowhere
    assert not behind.valid.any()


def test_depth_found_on_a_plane_returns_the_plane_point():
    cloud = plane_points(5.0, (0, 320))
    kp = np.array([[50.0, 60.0], [200.3, 100.7], [160.0, 120.0]])
    pts, reason = lookup_points(cloud, K, G, SIZE, kp)
    assert (reason == FOUND).all()
    # camera frame: x = depth; the mean of a symmetric 3x3 box is the ray through the centre pixel
    np.testing.assert_allclose(pts[:, 0], 5.0, atol=1e-9)
    centre = np.rint(kp)
    quarter_px = 5.0 / 200 * 0.25  # each pixel's winner lies within a quarter pixel of its centre
    np.testing.assert_allclose(pts[:, 1], (centre[:, 0] - K[0, 2]) / K[0, 0] * 5.0, atol=quarter_px + 1e-12)
    np.testing.assert_allclose(pts[:, 2], (centre[:, 1] - K[1, 2]) / K[1, 1] * 5.0, atol=quarter_px + 1e-12)


def test_depth_reason_codes_in_constructed_cases():
    near_left = plane_points(5.0, (0, 160))  # a wall at 5 m left of column 160
    far_right = plane_points(6.0, (160, 320))  # another at 6 m right of it: a depth edge
    sparse = transform_points(G, np.array([[(300 - K[0, 2]) / K[0, 0] * 40, (20 - K[1, 2]) / K[1, 1] * 40, 40.0]]))
    cloud = np.vstack([near_left[near_left[:, 2] > -0.5], far_right[far_right[:, 2] > -0.5], sparse])
    # wall points cover image rows v >= 119.5 - 0.5 * 200 / 5 = 99.5 only (z > -0.5 m in the camera frame)
    kp = np.array(
        [
            [80.0, 200.0],  # on the near wall
            [159.6, 200.0],  # on the edge between 5 m and 6 m: std 0.5 m > 0.15
            [80.0, 10.0],  # above the walls, nothing within 25 px
            [300.0, 30.0],  # one point at 40 m, 10 px away: box 21 px spans 40 * 21 / 200 = 4.2 m
        ]
    )
    pts, reason = lookup_points(cloud, K, G, SIZE, kp)
    assert reason.tolist() == [FOUND, DEPTH_SPREAD, NO_DEPTH, BOX_TOO_WIDE]
    assert np.isfinite(pts[0]).all() and np.isnan(pts[1:]).all()
    # keypoints off the image, and an empty submap, have no depth
    _, off = lookup_points(cloud, K, G, SIZE, np.array([[-30.0, 10.0], [400.0, 10.0]]))
    assert (off == NO_DEPTH).all()
    _, empty = lookup_points(np.zeros((0, 3)), K, G, SIZE, kp)
    assert (empty == NO_DEPTH).all()
    # thresholds are parameters: a looser spread accepts the edge, the 40 m point needs x_max 4.2 m
    _, loose = lookup_points(cloud, K, G, SIZE, kp, DepthConfig(max_depth_std_m=1.0, x_max_m=5, y_max_m=5))
    assert loose.tolist() == [FOUND, FOUND, NO_DEPTH, FOUND]


def test_depth_box_grows_to_the_first_box_with_a_point():
    # single points at 2 m, 7 px right of the keypoint: the 15 px box is the first to hold it
    q = np.array([[(107 - K[0, 2]) / K[0, 0] * 2.0, (50 - K[1, 2]) / K[1, 1] * 2.0, 2.0]])
    far_q = np.array([[(100 - K[0, 2]) / K[0, 0] * 2.5, (70 - K[1, 2]) / K[1, 1] * 2.5, 2.5]])  # 20 px away
    cloud = transform_points(G, np.vstack([q, far_q]))
    pts, reason = lookup_points(cloud, K, G, SIZE, np.array([[100.0, 50.0]]))
    assert reason[0] == FOUND  # 2 m * 15 / 200 = 0.15 m <= 0.2
    np.testing.assert_allclose(pts[0], transform_points(G, q)[0], atol=1e-12)  # only the nearer one counted
    _, wide = lookup_points(cloud, K, G, SIZE, np.array([[100.0, 50.0]]), DepthConfig(x_max_m=0.14))
    assert wide[0] == BOX_TOO_WIDE
    _, small = lookup_points(cloud, K, G, SIZE, np.array([[100.0, 50.0]]), DepthConfig(max_side_px=13))
    assert small[0] == NO_DEPTH
    with pytest.raises(ValueError, match="odd"):
        DepthConfig(max_side_px=50)


# ------------------------------------------------------------------------------- submap, smoothing


def test_rolling_submap_window_and_forgetting():
    sub = RollingSubmap(radius_m=20.0)
    for i in range(100):  # a scan every metre, one point each at x = i (its scanner's position)
        sub.add(float(i), PlacedScan(i, np.array([i, 0.0, 0.0]), np.zeros((1, 3), dtype=np.float32)))
    window = sub.window(50.0)
    assert sorted(window[:, 0].tolist()) == list(range(30, 71))
    assert sub.is_complete(50.0) and not sub.is_complete(79.0)
    sub.forget_before(50.0)
    assert len(sub) == 70 and sub.n_points == 70 and sub.window(50.0).shape == (41, 3)
    np.testing.assert_allclose(path_length(np.array([[0, 0, 0], [3, 4, 0], [3, 4, 12]])), [0, 5, 17])


def test_placed_scans_keep_utm_points_exact_in_the_camera_frame():
    """A scan at UTM northings (float32 steps 0.5 m there) lands in a camera frame 15 m away to 1e-5 m of
    the same chain in float64; float32 world points, as stored before, were off by up to 0.25 m."""
    rng = np.random.default_rng(5)
    T_world_vehicle = pose_from_xyzrpy(5735012.345678, 620003.21, -61.5, 0.01, -0.02, 0.3)
    T_vehicle_lms = pose_from_xyzrpy(1.7589, 0.2268, 1.0411, -0.0437, -1.4572, 0.0356)
    points = rng.uniform(-30, 30, (2000, 3))
    scan = place_scan(7, points, T_world_vehicle, T_vehicle_lms)
    assert scan.offsets.dtype == np.float32 and scan.time_ns == 7 and len(scan) == 2000
    T_world_camera = pose_from_xyzrpy(5735027.1, 620001.9, -61.49, 0.0, 0.01, 0.31)
    reference = points @ (invert(T_world_camera) @ T_world_vehicle @ T_vehicle_lms)[:3, :3].T
    reference += (invert(T_world_camera) @ T_world_vehicle @ T_vehicle_lms)[:3, 3]
    got = window_in_frame([scan, scan], T_world_camera)
    assert got.dtype == np.float32 and got.shape == (4000, 3)
    assert np.abs(got[:2000] - reference).max() < 1e-5 and np.array_equal(got[:2000], got[2000:])
    world = (T_world_vehicle @ T_vehicle_lms)[:3, :3] @ points.T
    np.testing.assert_allclose(scan.points(), world.T + (T_world_vehicle @ T_vehicle_lms)[:3, 3], rtol=0, atol=1e-5)
    old = transform_points(invert(T_world_camera),
                           transform_points(T_world_vehicle @ T_vehicle_lms, points).astype(np.float32))
    assert np.abs(old - reference).max() > 0.1  # what float32 world storage did
    assert window_in_frame([], T_world_camera).shape == (0, 3)


def noisy_ins_track(seconds: float = 20.0):
    cfg = SynthConfig(seed=4)
    traj = Trajectory(cfg, 0)
    t_us = np.arange(0, int(seconds * 1e6), 20_000, dtype=np.int64)
    xyzrpy, _, truth = ins_solution(traj, t_us, seed=4)
    noisy = np.array([pose_from_xyzrpy(*row) for row in xyzrpy])
    return t_us * 1000, noisy, truth


def rmse(poses: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((poses[:, :3, 3] - truth[:, :3, 3]) ** 2, axis=1))))


def test_smoothing_moves_noisy_ins_towards_the_truth():
    t_ns, noisy, truth = noisy_ins_track()
    rts = smooth_rts(t_ns, noisy)
    lag = smooth_fixed_lag(t_ns, noisy, SmootherConfig(lag=25))
    raw_err, rts_err, lag_err = rmse(noisy, truth), rmse(rts, truth), rmse(lag, truth)
    assert rts_err < raw_err and lag_err < raw_err
    assert lag_err == pytest.approx(rts_err, rel=0.05)  # half a second of look-ahead is nearly offline
    assert len(lag) == len(noisy)
    # attitude: smoothed yaw error no larger than the raw one
    yaw = lambda P: np.arctan2(P[:, 1, 0], P[:, 0, 0])
    raw_yaw = np.sqrt(np.mean(np.angle(np.exp(1j * (yaw(noisy) - yaw(truth)))) ** 2))
    rts_yaw = np.sqrt(np.mean(np.angle(np.exp(1j * (yaw(rts) - yaw(truth)))) ** 2))
    assert rts_yaw < raw_yaw


def test_a_pose_track_drops_repeated_stamps_and_splits_at_a_backward_step():
    """The recorded order: samples 0-9, sample 9 again, four samples stamped 30 ms early (30-60 ms: the clock
    stepped back), then samples 10-19. Kept: each time once; the step splits the track between 90 and 100 ms,
    where no pose is interpolated; elsewhere the poses are the truth's (a car at 8 m/s, turning at 0.5 rad/s)."""
    from vpr_mcap.geometry.se3 import pose_from_xyzrpy
    from vpr_mcap.geometry.track import REPEAT, STEP_BACK, PoseTrack

    def truth(t_ns):
        s = t_ns / 1e9
        return pose_from_xyzrpy(8.0 * s, 0.0, 0.0, 0.0, 0.0, 0.5 * s)

    times = [10_000_000 * k for k in range(20)]
    recorded = times[:10] + [times[9]] + [t - 30_000_000 for t in times[6:10]] + times[10:]
    track = PoseTrack.from_recorded(recorded, [truth(t) for t in recorded])
    assert track.times_ns.tolist() == times and track.segments.tolist() == [0] * 10 + [1] * 10
    assert [(e.kind, e.index, e.time_ns, e.previous_ns, e.dropped) for e in track.events] == [
        (REPEAT, 10, times[9], times[9], 1), (STEP_BACK, 11, 30_000_000, times[9], 4)]
    assert track.gaps() == [(times[9], times[10])]
    query = np.array([35_000_000, 90_000_000, 95_000_000, 100_000_000, 155_000_000])
    poses, ok = track.poses_at(query)
    assert ok.tolist() == [True, True, False, True, True] and np.isnan(poses[2]).all()
    for T, t in zip(poses[ok], query[ok], strict=True):
        assert np.allclose(T, truth(int(t)), atol=1e-9)


def _brown_conrady(p: np.ndarray, K: np.ndarray, D: tuple[float, ...]) -> np.ndarray:
    """Pixels of image-frame points through the plumb_bob model, written out (k1, k2, p1, p2, k3)."""
    k1, k2, p1, p2, k3 = D
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)


def _equidistant(p: np.ndarray, K: np.ndarray, D: tuple[float, ...]) -> np.ndarray:
    """Pixels through the equidistant fisheye model: theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8)."""
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    r = np.hypot(x, y)
    theta = np.arctan(r)
    theta_d = theta * (1 + sum(k * theta ** (2 * (i + 1)) for i, k in enumerate(D)))
    scale = np.where(r > 0, theta_d / np.maximum(r, 1e-12), 1.0)
    return np.stack([K[0, 0] * x * scale + K[0, 2], K[1, 1] * y * scale + K[1, 2]], axis=1)


@pytest.mark.parametrize("model, D, truth", [
    ("plumb_bob", (-0.28, 0.07, 0.001, -0.0005, 0.0), _brown_conrady),
    ("equidistant", (0.05, -0.01, 0.002, -0.0003), _equidistant),
])
def test_lidar_points_land_on_the_distorted_pixels_of_the_image_as_stored(model, D, truth):
    """A camera with lens distortion: each point lands where the model puts it in the stored (distorted) image,
    not where the pinhole would (up to tens of pixels at the edges); a model it cannot use is one line."""
    from vpr_mcap.geometry.projection import Lens

    K = np.array([[400.0, 0, 320], [0, 400.0, 240], [0, 0, 1]])
    rng = np.random.default_rng(3)
    p = np.column_stack([rng.uniform(-0.7, 0.7, 400), rng.uniform(-0.5, 0.5, 400), np.ones(400)]) \
        * rng.uniform(5, 30, (400, 1))
    G = np.eye(4)  # the points are already in the image frame
    img = zbuffer_project(p, K, G, (640, 480), lens=Lens.of(model, D))
    uv = truth(img.points, K, D)
    rows, cols = np.nonzero(img.valid)
    index = img.index[rows, cols]
    assert len(index) > 300
    np.testing.assert_allclose(np.rint(uv[index]), np.column_stack([cols, rows]), atol=1.0)
    pinhole = zbuffer_project(p, K, G, (640, 480))
    assert not np.array_equal(pinhole.valid, img.valid)  # distortion moved the points
    assert Lens.of(model, (0.0,) * len(D)) == Lens()  # all-zero coefficients: no distortion
    with pytest.raises(ValueError, match="distortion model 'double_sphere' cannot be used"):
        Lens.of("double_sphere", (0.1, 0.2))
    with pytest.raises(ValueError, match="takes 8 coefficients, the calibration has 5"):
        Lens.of("rational_polynomial", D + (0.1,) * (5 - len(D)))
