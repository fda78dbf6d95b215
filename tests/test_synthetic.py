"""The synthetic RobotCar world: exact on-disk layout, geometric consistency of camera / LiDAR / INS
with the ground truth, Bayer colours, INS noise statistics, determinism, and place recognisability."""

from __future__ import annotations

import filecmp
from pathlib import Path

import cv2
import numpy as np
import pytest

from vpr_mcap.cli import main
from vpr_mcap.geometry.se3 import invert, pose_from_xyzrpy, rpy_from_rotation, transform_points
from vpr_mcap_converters.synthetic import (
    EXTRINSICS,
    MARKING,
    ROAD,
    STREET_ORIGIN,
    VEHICLE,
    InsNoise,
    SynthConfig,
    SyntheticWorld,
    T_vehicle,
    bonnet_rows,
    camera_matrix,
    demosaic_gbrg,
    intrinsics,
    mosaic_gbrg,
    pixel_rays,
    project,
    read_poses,
    write_traversal,
)
from vpr_mcap_converters.synthetic.ins import ins_solution, utm_to_latlon
from vpr_mcap_converters.synthetic.writer import INS_HEADER, trajectory

SIZE = (320, 240)
DAY = SynthConfig(frames=10, camera_hz=2.0, seed=0, margin_m=12.0)
NIGHT = SynthConfig(frames=10, camera_hz=2.0, seed=1, condition="night", lateral_offset=1.0, margin_m=12.0)
DAY2 = SynthConfig(frames=10, camera_hz=2.0, seed=2, lateral_offset=-0.8, margin_m=12.0)


@pytest.fixture(scope="module")
def traversals(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("synth")
    return {name: write_traversal(root, cfg) for name, cfg in (("day", DAY), ("night", NIGHT), ("day2", DAY2))}


def _stamps(path: Path) -> np.ndarray:
    rows = [line.split() for line in path.read_text().splitlines()]
    assert all(len(r) == 2 and r[1] == "1" for r in rows)
    return np.array([int(r[0]) for r in rows], dtype=np.int64)


def _bin(path: Path) -> np.ndarray:
    return np.fromfile(path, dtype="<f8").reshape(-1, 3)


def _ins_rows(folder: Path) -> tuple[str, list[list[str]]]:
    lines = (folder / "gps" / "ins.csv").read_text().splitlines()
    rows = [line.split(",") for line in lines[1:]]
    return lines[0], rows


# ---------------------------------------------------------------- layout and formats
@pytest.mark.slow
def test_layout_and_formats(traversals):
    folder = traversals["day"]
    assert folder.name == "2014-12-09-13-21-02"
    stereo = _stamps(folder / "stereo.timestamps")
    assert len(stereo) == DAY.frames and np.all(np.diff(stereo) > 0)
    assert sorted(p.name for p in (folder / "stereo" / "centre").iterdir()) == sorted(f"{t}.png" for t in stereo)
    mosaic = cv2.imread(str(folder / "stereo" / "centre" / f"{stereo[0]}.png"), cv2.IMREAD_UNCHANGED)
    assert mosaic.dtype == np.uint8 and mosaic.shape == (SIZE[1], SIZE[0])
    assert np.allclose(np.diff(stereo), 1e6 / DAY.camera_hz, atol=1000)
    for sensor, hz in (("lms_front", 50.0), ("ldmrs", 12.5)):
        stamps = _stamps(folder / f"{sensor}.timestamps")
        assert np.all(np.diff(stamps) > 0)
        assert abs(np.median(np.diff(stamps)) - 1e6 / hz) < 1000
        files = sorted((folder / sensor).iterdir())
        assert sorted(p.name for p in files) == sorted(f"{t}.bin" for t in stamps)
        sizes = np.array([p.stat().st_size for p in files])
        assert np.all(sizes % 24 == 0) and np.all(sizes > 24 * 100)
    header, rows = _ins_rows(folder)
    assert header == INS_HEADER
    assert all(len(r) == 15 and r[1] == "INS_SOLUTION_GOOD" and r[8] == "30U" for r in rows)
    ins_t = np.array([int(r[0]) for r in rows])
    assert np.all(np.diff(ins_t) > 0) and abs(np.median(np.diff(ins_t)) - 20000) < 200
    # INS and LiDAR cover the camera span plus the margin on both sides
    north = np.array([float(r[5]) for r in rows])
    _, cam = read_poses(folder / "ground_truth" / "camera_poses.csv")
    assert north.min() < cam[0, 0, 3] - DAY.margin_m and north.max() > cam[-1, 0, 3] + DAY.margin_m
    lms_t = _stamps(folder / "lms_front.timestamps")
    assert lms_t[0] < stereo[0] and lms_t[-1] > stereo[-1]
    # models and extrinsics hold the published values (intrinsics scaled to the image size)
    model = (folder / "models" / "stereo_narrow_left.txt").read_text().split("\n")
    fx, fy, cx, cy = map(float, model[0].split())
    assert np.allclose([fx, fy, cx, cy], [964.828979 / 4, 964.828979 / 4, (643.788025 + 0.5) / 4 - 0.5,
                                          (484.407990 + 0.5) / 4 - 0.5], atol=1e-5)
    G = np.array([[float(v) for v in line.split()] for line in model[1:5]])
    assert np.array_equal(G, [[0, 0, 1, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
    for sensor in ("stereo", "ins", "lms_front", "ldmrs"):
        values = [float(v) for v in (folder / "extrinsics" / f"{sensor}.txt").read_text().split()]
        assert values == list(EXTRINSICS[sensor])
    assert EXTRINSICS["lms_front"] == (1.7589, 0.2268, 1.0411, -0.0437, -1.4572, 0.0356)


def test_intrinsics_scale_with_image_size():
    assert intrinsics((1280, 960)) == pytest.approx((964.828979, 964.828979, 643.788025, 484.407990))
    fx, fy, cx, cy = intrinsics((640, 480))
    assert (fx, fy) == pytest.approx((964.828979 / 2, 964.828979 / 2))
    assert (cx, cy) == pytest.approx(((643.788025 + 0.5) / 2 - 0.5, (484.407990 + 0.5) / 2 - 0.5))


def test_ins_geodetic_and_velocity(traversals):
    _, rows = _ins_rows(traversals["day"])
    lat, lon = float(rows[0][2]), float(rows[0][3])
    assert 51.7 < lat < 51.8 and -1.3 < lon < -1.2  # Oxford
    # converting the written northing/easting back gives the written latitude/longitude
    la, lo = utm_to_latlon(np.array([float(rows[0][5])]), np.array([float(rows[0][6])]))
    assert la[0] == pytest.approx(lat, abs=1e-8) and lo[0] == pytest.approx(lon, abs=1e-8)
    # one metre north is 1/111 km of latitude
    la2, _ = utm_to_latlon(np.array([float(rows[0][5]) + 1000.0]), np.array([float(rows[0][6])]))
    assert (la2[0] - lat) * 111.2 == pytest.approx(1.0, rel=0.01)
    vn = np.array([float(r[9]) for r in rows])
    assert np.mean(vn) == pytest.approx(DAY.speed, rel=0.06)


# ---------------------------------------------------------------- geometry
def test_lms_points_lie_on_world_surfaces(traversals):
    folder = traversals["day"]
    world = SyntheticWorld.for_traversal(folder)
    stamps, poses = read_poses(folder / "ground_truth" / "lms_front_poses.csv")
    assert np.array_equal(stamps, _stamps(folder / "lms_front.timestamps"))
    T_vl = T_vehicle("lms_front")
    surfaces = []
    for t, T in list(zip(stamps, poses, strict=True))[::40]:
        scan = _bin(folder / "lms_front" / f"{t}.bin")
        assert len(scan) > 300  # a vertical sweep sees road, facades, cars
        local = np.column_stack([scan[:, :2], np.zeros(len(scan))])
        T_ws = T @ T_vl
        pts = transform_points(T_ws, local)
        rays = pts - T_ws[:3, 3]
        dist = np.linalg.norm(rays, axis=1)
        depth, hit, surface = world.raycast(np.broadcast_to(T_ws[:3, 3], rays.shape), rays)
        assert np.all(np.abs(depth - dist) < 0.05)  # 1 cm range noise
        assert np.all(np.linalg.norm(hit - pts, axis=1) < 0.05)
        surfaces.append(surface)
        # reflectance: paint is bright, asphalt dark
        assert np.all(scan[surface == MARKING, 2] > 0.9) and np.all(scan[surface == ROAD, 2] < 0.4)
        # pushbroom: the sweep crosses the street from facade to facade in a near-vertical plane
        local_street = pts - STREET_ORIGIN
        assert local_street[:, 1].min() < -8.4 and local_street[:, 1].max() > 8.4
        assert np.ptp(local_street[:, 0]) < 6.0
    assert np.isin(ROAD, np.concatenate(surfaces))


def test_lidar_with_noisy_ins_and_extrinsics_gives_a_flat_road(traversals):
    """What a user does: T_world_vehicle = T_world_ins @ inv(T_vehicle_ins), then the LMS extrinsic."""
    folder = traversals["day"]
    _, rows = _ins_rows(folder)
    ins_t = np.array([int(r[0]) for r in rows])
    world = SyntheticWorld.for_traversal(folder)
    stamps = _stamps(folder / "lms_front.timestamps")
    errors = []
    for t in stamps[::25]:
        r = rows[int(np.argmin(np.abs(ins_t - t)))]
        T_wi = pose_from_xyzrpy(*(float(v) for v in (r[5], r[6], r[7], r[12], r[13], r[14])))
        T_ws = T_wi @ invert(T_vehicle("ins")) @ T_vehicle("lms_front")
        scan = _bin(folder / "lms_front" / f"{t}.bin")
        pts = transform_points(T_ws, np.column_stack([scan[:, :2], np.zeros(len(scan))]))
        _, _, surface = world.raycast(np.broadcast_to(T_ws[:3, 3], pts.shape), pts - T_ws[:3, 3])
        road = np.isin(surface, (ROAD, MARKING))
        errors.append(pts[road, 2] - STREET_ORIGIN[2])
    errors = np.concatenate(errors)
    assert len(errors) > 100 and np.median(np.abs(errors)) < 0.12  # INS noise of a few cm, 10 ms nearest row


def test_ldmrs_points_lie_on_world_surfaces(traversals):
    folder = traversals["day"]
    world = SyntheticWorld.for_traversal(folder)
    stamps, poses = read_poses(folder / "ground_truth" / "ldmrs_poses.csv")
    for t, T in list(zip(stamps, poses, strict=True))[::10]:
        scan = _bin(folder / "ldmrs" / f"{t}.bin")
        T_ws = T @ T_vehicle("ldmrs")
        pts = transform_points(T_ws, scan)
        depth, _, _ = world.raycast(np.broadcast_to(T_ws[:3, 3], pts.shape), pts - T_ws[:3, 3])
        assert np.all(np.abs(depth - np.linalg.norm(scan, axis=1)) < 0.05)


def test_camera_projection_matches_ray_casting(traversals):
    folder = traversals["day"]
    world = SyntheticWorld.for_traversal(folder)
    stamps, poses = read_poses(folder / "ground_truth" / "camera_poses.csv")
    K = camera_matrix(SIZE)
    T = poses[3]
    origins, dirs = pixel_rays(T, K, SIZE)
    depth, points, _ = world.raycast(origins, dirs)
    pix = np.flatnonzero(np.isfinite(depth))
    uv, z = project(T, K, points[pix])
    expected = np.column_stack([pix % SIZE[0], pix // SIZE[0]]).astype(float)
    assert np.abs(uv - expected).max() < 1e-6 and np.all(z > 0)
    # LiDAR points seen by the camera land on pixels whose rays hit the same point
    lms_t, lms_poses = read_poses(folder / "ground_truth" / "lms_front_poses.csv")
    i = int(np.searchsorted(lms_t, stamps[3])) + 60  # a scan ~1.2 s later, a few metres ahead
    scan = _bin(folder / "lms_front" / f"{lms_t[i]}.bin")
    pts = transform_points(lms_poses[i] @ T_vehicle("lms_front"), np.column_stack([scan[:, :2], np.zeros(len(scan))]))
    uv, z = project(T, K, pts)
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= SIZE[0] - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= SIZE[1] - 1)
    assert inside.sum() > 50
    u, v = np.round(uv[inside]).astype(int).T
    gap = np.linalg.norm(points.reshape(SIZE[1], SIZE[0], 3)[v, u] - pts[inside], axis=1)
    seen = gap < 0.25  # the rest is hidden behind parked cars / poles from the camera
    assert seen.mean() > 0.8 and np.median(gap[seen]) < 0.06


def test_parked_cars_are_dynamic_and_sensed(traversals):
    a, b = SyntheticWorld(0, seed=0).vehicles(0, 200), SyntheticWorld(0, seed=1).vehicles(0, 200)
    assert len(a.lo) > 5 and len(b.lo) > 5 and not np.array_equal(a.lo, b.lo)
    assert np.array_equal(SyntheticWorld(0, seed=0).buildings(0, 200).lo,
                          SyntheticWorld(0, seed=1).buildings(0, 200).lo)
    folder = traversals["day"]
    world = SyntheticWorld.for_traversal(folder)
    stamps, poses = read_poses(folder / "ground_truth" / "lms_front_poses.csv")
    hits = []
    for t, T in zip(stamps[::5], poses[::5], strict=True):
        scan = _bin(folder / "lms_front" / f"{t}.bin")
        T_ws = T @ T_vehicle("lms_front")
        pts = transform_points(T_ws, np.column_stack([scan[:, :2], np.zeros(len(scan))]))
        hits.append(world.raycast(np.broadcast_to(T_ws[:3, 3], pts.shape), pts - T_ws[:3, 3])[2])
    assert np.count_nonzero(np.concatenate(hits) == VEHICLE) > 50
    _, cam = read_poses(folder / "ground_truth" / "camera_poses.csv")
    _, _, surface = world.raycast(*pixel_rays(cam[0], camera_matrix(SIZE), SIZE))
    assert np.count_nonzero(surface == VEHICLE) > 100


# ---------------------------------------------------------------- images
def test_bayer_gbrg_round_trip_colours():
    rgb = np.zeros((8, 8, 3), np.uint8)
    rgb[...] = (200, 100, 30)
    mosaic = mosaic_gbrg(rgb)
    assert mosaic[0, 0] == 100 and mosaic[0, 1] == 30 and mosaic[1, 0] == 200  # G B / R G
    assert tuple(cv2.cvtColor(mosaic, cv2.COLOR_BayerGR2RGB)[4, 4]) == (200, 100, 30)
    assert tuple(cv2.cvtColor(mosaic, cv2.COLOR_BayerGB2RGB)[4, 4]) == (30, 100, 200)  # the tempting name swaps R/B
    world = SyntheticWorld(0, seed=0)
    T = trajectory(DAY).vehicle_poses(np.array([trajectory(DAY).t_ref_us]))[0]
    image = world.render(T, camera_matrix(SIZE), SIZE)
    back = demosaic_gbrg(mosaic_gbrg(image))
    assert np.abs(back[2:-2, 2:-2].astype(int) - image[2:-2, 2:-2]).mean() < 4.0
    assert np.allclose(back.reshape(-1, 3).mean(axis=0), image.reshape(-1, 3).mean(axis=0), atol=1.5)


def test_written_image_is_the_world_at_the_ground_truth_pose(traversals):
    folder = traversals["day"]
    world = SyntheticWorld.for_traversal(folder)
    stamps, poses = read_poses(folder / "ground_truth" / "camera_poses.csv")
    K = camera_matrix(SIZE)
    image = demosaic_gbrg(cv2.imread(str(folder / "stereo" / "centre" / f"{stamps[5]}.png"), cv2.IMREAD_UNCHANGED))
    here = demosaic_gbrg(mosaic_gbrg(world.render(poses[5], K, SIZE))).astype(float)
    moved = poses[5] @ pose_from_xyzrpy(0.0, 0.4, 0, 0, 0, 0.02)
    elsewhere = demosaic_gbrg(mosaic_gbrg(world.render(moved, K, SIZE))).astype(float)
    rows = SIZE[1] - bonnet_rows(SIZE[1])
    corr = [np.corrcoef(image[:rows].ravel(), x[:rows].ravel())[0, 1] for x in (here, elsewhere)]
    assert corr[0] > 0.97 and corr[0] > corr[1] + 0.05
    # the bonnet covers exactly the bottom 160/960 of the rows and is the same in every frame
    other = demosaic_gbrg(cv2.imread(str(folder / "stereo" / "centre" / f"{stamps[0]}.png"), cv2.IMREAD_UNCHANGED))
    assert bonnet_rows(SIZE[1]) == 40
    assert np.abs(image[rows + 2 :].astype(int) - other[rows + 2 :]).mean() < 3


def test_day_and_night_surfaces_render_as_expected(traversals):
    world = SyntheticWorld(0, seed=0)
    T = trajectory(DAY).vehicle_poses(np.array([trajectory(DAY).t_ref_us]))[0]
    K = camera_matrix(SIZE)
    day = world.render(T, K, SIZE, "day").astype(float).mean(axis=2).ravel()
    night = world.render(T, K, SIZE, "night", noise_seed=3).astype(float).mean(axis=2).ravel()
    _, _, surface = world.raycast(*pixel_rays(T, K, SIZE))
    keep = np.arange(len(surface)) < (SIZE[1] - bonnet_rows(SIZE[1])) * SIZE[0]
    assert day[keep & (surface == MARKING)].mean() > day[keep & (surface == ROAD)].mean() + 60
    assert night[keep].mean() < 0.5 * day[keep].mean()  # dark
    assert night[keep].max() > 240 and np.count_nonzero(night[keep] > 150) > 20  # but with bright light blobs


@pytest.mark.slow
def test_full_resolution_frame():
    world = SyntheticWorld(0)
    x, y, z = STREET_ORIGIN + [10.0, -1.75, -1.5]
    T = pose_from_xyzrpy(x, y, z, 0, 0, 0)
    image = world.render(T, camera_matrix((1280, 960)), (1280, 960))
    assert image.shape == (960, 1280, 3) and bonnet_rows(960) == 160
    assert image[:800].std() > 20 and image[801:].std() < image[:800].std()


# ---------------------------------------------------------------- INS noise
def test_ins_noise_statistics_match_the_documented_model():
    cfg = SynthConfig(seed=5)
    traj = trajectory(cfg)
    t = traj.t_ref_us + np.arange(30000, dtype=np.int64) * 20000  # 10 minutes at 50 Hz
    xyzrpy, vel, truth = ins_solution(traj, t, cfg.seed)
    noise = InsNoise()
    err = xyzrpy[:, :3] - truth[:, :3, 3]
    white = np.diff(err, axis=0).std(axis=0) / np.sqrt(2)  # the bias hardly moves in 20 ms
    assert white == pytest.approx(noise.pos_white, rel=0.05)
    total = err.std(axis=0)
    expected = np.sqrt(np.square(noise.pos_white) + noise.pos_bias**2)
    assert np.all(total > 0.6 * expected) and np.all(total < 1.4 * expected)
    rpy_true = np.array([rpy_from_rotation(T[:3, :3]) for T in truth[::10]])
    att = np.diff(xyzrpy[::10, 3:] - rpy_true, axis=0)
    assert np.all(att.std(axis=0) < 3 * np.sqrt(np.square(noise.att_white) + np.square(noise.att_bias)))
    v_err = vel - traj.local_velocity(t)
    assert v_err.std() == pytest.approx(noise.vel_white, rel=0.05)


def test_ins_file_is_the_ins_sensor_pose_plus_noise(traversals):
    folder = traversals["day"]
    _, rows = _ins_rows(folder)
    stamps, truth = read_poses(folder / "ground_truth" / "ins_poses.csv")
    assert np.array_equal(stamps, [int(r[0]) for r in rows])
    written = np.array([[float(r[k]) for k in (5, 6, 7)] for r in rows])
    err = written - truth[:, :3, 3]
    assert np.abs(err).max() < 0.25 and np.abs(err).mean() > 0.005
    # the INS sensor, not the vehicle origin: the vehicle is 1.7 m ahead of the INS
    vehicle = truth @ invert(T_vehicle("ins"))
    assert np.mean(vehicle[:, 0, 3] - truth[:, 0, 3]) == pytest.approx(1.7132, abs=0.05)
    assert np.all(truth[:, 2, 3] - STREET_ORIGIN[2] < 0)  # above the road in NED


# ---------------------------------------------------------------- determinism and places
def test_same_seeds_give_identical_bytes(tmp_path):
    cfg = SynthConfig(frames=2, image_size=(64, 48), margin_m=2.0, seed=4, condition="night")
    a, b = write_traversal(tmp_path / "a", cfg), write_traversal(tmp_path / "b", cfg)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    match, mismatch, errors = filecmp.cmpfiles(a, b, [str(f) for f in files], shallow=False)
    assert not mismatch and not errors and len(match) == len(files)
    other = write_traversal(tmp_path / "c", SynthConfig(frames=2, image_size=(64, 48), margin_m=2.0, seed=5))
    assert other.name != a.name


def _inliers(sift, g1, g2) -> int:
    k1, d1 = sift.detectAndCompute(g1, None)
    k2, d2 = sift.detectAndCompute(g2, None)
    pairs = cv2.BFMatcher().knnMatch(d1, d2, k=2)
    good = [m for m, n in pairs if m.distance < 0.8 * n.distance]
    if len(good) < 8:
        return len(good)
    p1 = np.array([k1[m.queryIdx].pt for m in good], dtype=np.float32)
    p2 = np.array([k2[m.trainIdx].pt for m in good], dtype=np.float32)
    _, mask = cv2.findFundamentalMat(p1, p2, cv2.FM_RANSAC, 2.0, 0.999)
    return 0 if mask is None else int(mask.sum())


def _gray(folder: Path, t: int) -> np.ndarray:
    rgb = demosaic_gbrg(cv2.imread(str(folder / "stereo" / "centre" / f"{t}.png"), cv2.IMREAD_UNCHANGED))
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)[: SIZE[1] - bonnet_rows(SIZE[1])]


@pytest.mark.parametrize("query", ["day2", "night"])
def test_same_places_match_and_distant_places_do_not(traversals, query):
    ref = traversals["day"]
    qry = traversals[query]
    t_ref, p_ref = read_poses(ref / "ground_truth" / "camera_poses.csv")
    t_q, p_q = read_poses(qry / "ground_truth" / "camera_poses.csv")
    sift = cv2.SIFT_create()
    same, far = [], []
    for i in (1, 4, 8):
        x = p_q[i, 0, 3]
        j_same = int(np.argmin(np.abs(p_ref[:, 0, 3] - x)))
        j_far = int(np.argmax(np.abs(p_ref[:, 0, 3] - x)))
        assert abs(p_ref[j_same, 0, 3] - x) < 2.5 and abs(p_ref[j_far, 0, 3] - x) > 16
        g = _gray(qry, t_q[i])
        same.append(_inliers(sift, g, _gray(ref, t_ref[j_same])))
        far.append(_inliers(sift, g, _gray(ref, t_ref[j_far])))
    if query == "day2":
        assert min(same) >= 50 and max(far) <= 30
    else:  # night is harder, as in the real dataset
        assert min(same) >= 15 and np.mean(same) > 2 * np.mean(far)


# ---------------------------------------------------------------- CLI
def test_cli_synth(tmp_path):
    args = ["synth", "-o", str(tmp_path), "--frames", "2", "--image-size", "64x48", "--seed", "3",
            "--condition", "night"]
    assert main(args) == 0
    (folder,) = tmp_path.iterdir()
    assert len(list((folder / "stereo" / "centre").glob("*.png"))) == 2
    assert main(args) == 2  # the folder exists: one line, non-zero
    assert main(["synth", "-o", str(tmp_path), "--image-size", "64by48"]) != 0
    assert main(["synth", "-o", str(tmp_path), "--condition", "dusk"]) != 0
    assert main(["synth", "-o", str(tmp_path), "--velodyne-hz", "-1"]) == 2
    assert not (folder / "velodyne_left").exists()  # no Velodyne unless asked for


def test_cli_synth_writes_raw_velodyne_scans_when_asked(tmp_path):
    args = ["synth", "-o", str(tmp_path), "--frames", "1", "--image-size", "64x48", "--velodyne-hz", "2"]
    assert main(args) == 0
    (folder,) = tmp_path.iterdir()
    for side in ("left", "right"):
        stamps = (folder / f"velodyne_{side}.timestamps").read_text().split()[::2]
        scans = sorted(p.stem for p in (folder / f"velodyne_{side}").glob("*.png"))
        assert len(scans) > 5 and scans == sorted(stamps)
        assert cv2.imread(str(folder / f"velodyne_{side}" / f"{scans[0]}.png"),
                          cv2.IMREAD_UNCHANGED).shape == (106, 720)
