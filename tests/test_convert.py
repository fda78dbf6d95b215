"""`vpr-mcap convert` / `info`: round trip against the source files, options, bad input, atomicity."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import NonSeekingReader
from mcap_protobuf.decoder import DecoderFactory

from robotcar_folder import EXTRINSICS, make_traversal
from vpr_mcap.cli import main
from vpr_mcap.errors import InputError
from vpr_mcap.geometry.se3 import invert, pose_from_xyzrpy
from vpr_mcap.io import codecs
from vpr_mcap.io.plugins import ConvertConfig, available_converters, convert, find_converter
from vpr_mcap.io.reader import iter_messages, read_metadata
from vpr_mcap.messages import LocationFix

GBRG = cv2.COLOR_BayerGR2RGB  # OpenCV's name for GBRG data (see test_robotcar_files)


def read_all_checked(path: Path) -> list[tuple[str, int, object]]:
    """Every message, read front to back with chunk and data-section CRCs validated, decoded."""
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        return [(ch.topic, m.log_time, d) for _s, ch, m, d in reader.iter_decoded_messages(log_time_order=False)]


def source_stamps(src: Path, name: str) -> list[int]:
    return [int(line.split()[0]) for line in (src / f"{name}.timestamps").read_text().split("\n") if line.strip()]


def check_round_trip(src: Path, mcap: Path, lossless: bool = True) -> dict[str, int]:
    """Assert that ``mcap`` holds exactly the sensor data of the RobotCar folder ``src``; topic counts."""
    msgs = read_all_checked(mcap)
    times = [t for _, t, _ in msgs]
    assert times == sorted(times), "log times must be non-decreasing"
    by_topic: dict[str, list] = {}
    for topic, t, msg in msgs:
        by_topic.setdefault(topic, []).append((t, msg))
    counts = {k: len(v) for k, v in by_topic.items()}

    cam = source_stamps(src, "stereo")
    assert [t for t, _ in by_topic["/stereo/centre/image"]] == [ts * 1000 for ts in cam]
    assert counts["/stereo/centre/camera_info"] == len(cam)
    for (t, img), ts in zip(by_topic["/stereo/centre/image"], cam, strict=True):
        assert img.frame_id == "stereo_centre_image" and img.timestamp.ToNanoseconds() == t
        raw = cv2.imread(str(src / "stereo" / "centre" / f"{ts}.png"), cv2.IMREAD_UNCHANGED)
        assert raw is not None
        expected = cv2.cvtColor(raw, GBRG)
        got = codecs.decode_image(img)
        if lossless:
            assert img.format == "png" and np.array_equal(got, expected)
        else:
            # the fixture's noise images are JPEG's worst case; a wrong frame or colour order errs ~85
            assert img.format == "jpeg" and np.abs(got.astype(int) - expected).mean() < 30

    for name, topic in (("lms_front", "/lms_front/points"), ("ldmrs", "/ldmrs/points")):
        stamps = source_stamps(src, name)
        assert [t for t, _ in by_topic[topic]] == [ts * 1000 for ts in stamps]
        for (_, cloud), ts in zip(by_topic[topic], stamps, strict=True):
            src_pts = np.fromfile(src / name / f"{ts}.bin", dtype="<f8").reshape(-1, 3)
            pts, fields = codecs.array_from_pointcloud(cloud)
            assert cloud.frame_id == name
            if name == "lms_front":
                assert fields == ["x", "y", "z", "reflectance"]
                src_pts = np.column_stack([src_pts[:, :2], np.zeros(len(src_pts)), src_pts[:, 2]])
            else:
                assert fields == ["x", "y", "z"]
            assert np.array_equal(pts, src_pts.astype(np.float32))

    static = {m.child_frame_id: (m.parent_frame_id, codecs.transform_from_msg(m), t) for t, m in by_topic["/tf_static"]}
    lines = (src / "gps" / "ins.csv").read_text().splitlines()[1:]
    T_vehicle_ins = pose_from_xyzrpy(*map(float, (src / "extrinsics" / "ins.txt").read_text().split()))
    assert counts["/ins/fix"] == counts["/ins/pose"] == counts["/tf"] == len(lines)
    # the local map frame: world axes, origin at the first fix rounded to the metre, placed by /tf_static
    parent, T_world_map, t_map = static.pop("map")
    first = None
    for line, (t, fix), (_, pose), (_, tf) in zip(lines, by_topic["/ins/fix"], by_topic["/ins/pose"], by_topic["/tf"],
                                                  strict=True):
        c = line.split(",")
        assert t == int(c[0]) * 1000
        assert (fix.latitude, fix.longitude, fix.altitude) == (float(c[2]), float(c[3]), float(c[4]))
        good = c[1] == "INS_SOLUTION_GOOD"
        assert (fix.position_covariance_type == LocationFix.UNKNOWN) == (not good)
        assert fix.HasField("color") and fix.color.a == 1.0
        line_pose = pose_from_xyzrpy(*map(float, c[5:8] + c[12:15])) @ invert(T_vehicle_ins)  # T_world_vehicle
        first = line_pose if first is None else first
        assert pose.frame_id == "map"
        assert np.allclose(T_world_map @ codecs.pose_from_msg(pose.pose), line_pose, rtol=0, atol=1e-6)
        assert (tf.parent_frame_id, tf.child_frame_id) == ("map", "vehicle")
        assert np.allclose(T_world_map @ codecs.transform_from_msg(tf), line_pose, rtol=0, atol=1e-6)
    assert parent == "world" and t_map == by_topic["/ins/pose"][0][0]
    np.testing.assert_array_equal(T_world_map[:3, :3], np.eye(3))
    np.testing.assert_array_equal(T_world_map[:3, 3], np.round(first[:3, 3]))
    assert np.abs(codecs.pose_from_msg(by_topic["/ins/pose"][0][1].pose)[:3, 3]).max() <= 0.5

    assert static["lms_front"][0] == "vehicle"
    assert np.allclose(static["lms_front"][1],
                       pose_from_xyzrpy(*map(float, (src / "extrinsics" / "lms_front.txt").read_text().split())))
    assert static["stereo_centre_image"][0] == "stereo_centre"
    assert all(t == times[0] for _, _, t in static.values())
    for topic in ("/lms_front/points", "/ldmrs/points"):  # identity pose, both parts present (Rerun reads null)
        assert all(c.pose.HasField("position") and c.pose.orientation.w == 1.0 for _, c in by_topic[topic])
    return counts


@pytest.fixture
def drive(tmp_path) -> Path:
    return make_traversal(tmp_path / "2014-12-09-13-21-02")


def test_round_trip_lossless(drive, tmp_path):
    out = tmp_path / "out" / "drive.mcap"
    assert main(["convert", str(drive), "-o", str(out), "--lossless"]) == 0
    counts = check_round_trip(drive, out)
    assert counts["/tf_static"] == len(EXTRINSICS) + 2  # + the camera's optical frame and world -> map
    meta = read_metadata(out, "vpr_mcap.source")
    assert meta["traversal"] == "2014-12-09-13-21-02" and meta["converter"] == "robotcar"
    assert ((meta["image_width"], meta["image_height"], meta["lossless"], meta["bonnet_rows_cropped"])
            == ("32", "24", "true", "0"))


def test_round_trip_on_synthetic_traversal(tmp_path):
    from vpr_mcap_converters.synthetic import OPENCV_DEMOSAIC, SynthConfig, write_traversal

    assert getattr(cv2, OPENCV_DEMOSAIC) == GBRG  # the world's renderer and the converter agree on GBRG
    src = write_traversal(tmp_path / "synth", SynthConfig(frames=4, image_size=(160, 120), margin_m=2.0))
    out = tmp_path / "synth.mcap"
    assert main(["convert", str(src), "-o", str(out), "--lossless"]) == 0
    counts = check_round_trip(src, out)
    assert counts["/stereo/centre/image"] == 4 and counts["/lms_front/points"] > 4
    meta = read_metadata(out, "vpr_mcap.source")
    assert (meta["image_width"], meta["image_height"]) == ("160", "120")


def test_round_trip_jpeg_single_worker(drive, tmp_path):
    out = tmp_path / "drive.mcap"
    convert(drive, out, ConvertConfig(workers=1))
    check_round_trip(drive, out, lossless=False)


def test_crop_bottom_keeps_intrinsics_and_records_height(drive, tmp_path):
    out = tmp_path / "drive.mcap"
    assert main(["convert", str(drive), "-o", str(out), "--lossless", "--crop-bottom", "6",
                 "--sensors", "stereo_centre"]) == 0
    msgs = list(iter_messages(out))
    assert {t for t, _, _ in msgs} == {"/stereo/centre/image", "/stereo/centre/camera_info", "/tf_static"}
    ts = source_stamps(drive, "stereo")[0]
    raw = cv2.imread(str(drive / "stereo" / "centre" / f"{ts}.png"), cv2.IMREAD_UNCHANGED)
    assert raw is not None
    full = cv2.cvtColor(raw, GBRG)
    first_image = next(m for t, _, m in msgs if t == "/stereo/centre/image")
    assert np.array_equal(codecs.decode_image(first_image), full[:18])
    K, w, h = codecs.intrinsics_from_calibration(next(m for t, _, m in msgs if t == "/stereo/centre/camera_info"))
    assert (w, h) == (32, 18) and np.array_equal(K, [[40, 0, 16], [0, 41, 12], [0, 0, 1]])
    assert read_metadata(out, "vpr_mcap.source")["bonnet_rows_cropped"] == "6"


def test_undistort_samples_the_lut_positions(drive, tmp_path):
    w, h = 32, 24
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    np.stack([xs.ravel() + 1.0, ys.ravel()]).astype("<f8").tofile(
        drive / "models" / "stereo_narrow_left_distortion_lut.bin")
    out = tmp_path / "drive.mcap"
    convert(drive, out, ConvertConfig(sensors=("stereo_centre",), undistort=True, lossless=True))
    ts = source_stamps(drive, "stereo")[0]
    raw = cv2.imread(str(drive / "stereo" / "centre" / f"{ts}.png"), cv2.IMREAD_UNCHANGED)
    assert raw is not None
    full = cv2.cvtColor(raw, GBRG)
    got = codecs.decode_image(next(m for t, _, m in iter_messages(out, ["/stereo/centre/image"])))
    assert np.array_equal(got[:, :-1], full[:, 1:])  # sample x+1: the image moves one column left
    assert not got[:, -1].any()  # sampled outside: black
    assert read_metadata(out, "vpr_mcap.source")["undistorted"] == "true"


def test_time_window_and_sensor_choice(drive, tmp_path):
    out = tmp_path / "drive.mcap"
    convert(drive, out, ConvertConfig(sensors=("lms_front", "ins"), start_s=0.1, end_s=0.3))
    first_us = min(source_stamps(drive, "lms_front")[0],
                   int((drive / "gps/ins.csv").read_text().splitlines()[1].split(",")[0]))
    msgs = list(iter_messages(out))
    data = [(t, lt) for t, lt, _ in msgs if t != "/tf_static"]
    assert {t for t, _ in data} == {"/lms_front/points", "/ins/fix", "/ins/pose", "/tf"}
    assert all(first_us * 1000 + 100_000_000 <= lt < first_us * 1000 + 300_000_000 for _, lt in data)
    expect = [ts for ts in source_stamps(drive, "lms_front") if first_us + 100_000 <= ts < first_us + 300_000]
    assert [lt for t, lt in data if t == "/lms_front/points"] == [ts * 1000 for ts in expect]


def test_info_reports_topics_counts_rates(drive, tmp_path, capsys):
    out = tmp_path / "drive.mcap"
    convert(drive, out)
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    channels = {c["topic"]: c for c in info["channels"]}
    assert channels["/stereo/centre/image"]["schema"] == "foxglove.CompressedImage"
    assert channels["/stereo/centre/image"]["messages"] == len(source_stamps(drive, "stereo"))
    assert channels["/lms_front/points"]["rate_hz"] == pytest.approx(50.0, rel=1e-3)
    assert channels["/stereo/centre/image"]["rate_hz"] == pytest.approx(16.0, rel=1e-2)
    assert info["metadata"]["vpr_mcap.source"]["converter"] == "robotcar"
    assert main(["info", str(out)]) == 0
    assert "/ins/pose" in capsys.readouterr().out


def test_plugin_discovery(tmp_path):
    assert "robotcar" in available_converters()
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no installed converter recognises this source"):
        find_converter(tmp_path / "empty")


# ------------------------------------------------------------------------------ bad input


def _break_missing_timestamps(src: Path) -> tuple[Path, str]:
    (src / "lms_front.timestamps").unlink()
    return src / "lms_front.timestamps", "missing timestamps file for lms_front"


def _break_missing_folder(src: Path) -> tuple[Path, str]:
    for f in (src / "ldmrs").iterdir():
        f.unlink()
    (src / "ldmrs").rmdir()
    return src / "ldmrs", "missing sensor folder for ldmrs"


def _break_png(src: Path) -> tuple[Path, str]:
    path = src / "stereo" / "centre" / f"{source_stamps(src, 'stereo')[3]}.png"
    path.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    return path, "damaged PNG image: it ends after 16 bytes without its IEND chunk"


def _break_missing_png(src: Path) -> tuple[Path, str]:
    path = src / "stereo" / "centre" / f"{source_stamps(src, 'stereo')[2]}.png"
    path.unlink()
    return path, "missing image file (download chunk 1)"  # the chunk column of stereo.timestamps


def _break_bin(src: Path) -> tuple[Path, str]:
    path = src / "lms_front" / f"{source_stamps(src, 'lms_front')[5]}.bin"
    path.write_bytes(path.read_bytes()[:-5])
    return path, f"size {181 * 24 - 5} bytes is not a multiple of the 24-byte record"


def _break_ins_row(src: Path) -> tuple[str, str]:
    path = src / "gps" / "ins.csv"
    lines = path.read_text().splitlines()
    lines[4] = lines[4].replace(",", ";", 3)
    path.write_text("\n".join(lines) + "\n")
    return f"{path}:5", "expected 15 columns, got 12"


def _break_order(src: Path) -> tuple[str, str]:
    path = src / "stereo.timestamps"
    lines = path.read_text().splitlines()
    lines[1], lines[2] = lines[2], lines[1]
    path.write_text("\n".join(lines) + "\n")
    return f"{path}:3", f"timestamp {lines[2].split()[0]} out of order (not after {lines[1].split()[0]})"


@pytest.mark.parametrize(
    "breaker",
    [_break_missing_timestamps, _break_missing_folder, _break_png, _break_missing_png, _break_bin, _break_ins_row,
     _break_order],
    ids=["missing-timestamps", "missing-folder", "bad-png", "missing-png", "bad-bin-size", "bad-ins-row",
         "out-of-order"],
)
def test_bad_input_stops_with_one_line_and_no_output(breaker, drive, tmp_path, capsys):
    where, what = breaker(drive)
    target = tmp_path / "out" / "drive.mcap"
    assert main(["convert", str(drive), "-o", str(target)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {where}: {what}"
    assert not target.exists() and not any(target.parent.glob("*")), "nothing may be left beside the target"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--sensors", "lms_front,sonar"], "unknown sensor 'sonar' (known: stereo_centre, "),
        (["--start", "100", "--end", "200"], "no records to convert (is the --start/--end window empty?)"),
        (["--undistort"], "stereo_narrow_left_distortion_lut.bin: missing: --undistort needs it"),
        (["--crop-bottom", "24"], ".png: --crop-bottom 24 removes the whole 24-row image"),
    ],
    ids=["unknown-sensor", "empty-window", "undistort-without-lut", "crop-everything"],
)
def test_bad_options_stop_with_one_line(args, message, drive, tmp_path, capsys):
    target = tmp_path / "drive.mcap"
    assert main(["convert", str(drive), "-o", str(target), *args]) == 2
    assert message in capsys.readouterr().err
    assert not target.exists() and list(tmp_path.iterdir()) == [drive]


def test_skip_bad_skips_counts_and_lists(drive, tmp_path, capsys):
    png, _ = _break_png(drive)
    binf, _ = _break_bin(drive)
    ins_line, _ = _break_ins_row(drive)
    order_line, _ = _break_order(drive)
    target = tmp_path / "drive.mcap"
    assert main(["convert", str(drive), "-o", str(target), "--skip-bad"]) == 0
    err = capsys.readouterr().err
    assert "skipped 4 bad records:" in err
    for where in (png, binf, ins_line, order_line):
        assert f"{where}:" in err
    counts: dict[str, int] = {}
    for topic, _, _ in iter_messages(target):
        counts[topic] = counts.get(topic, 0) + 1
    n_cam, n_lms = len(source_stamps(drive, "stereo")), len(source_stamps(drive, "lms_front"))
    n_ins = len((drive / "gps" / "ins.csv").read_text().splitlines()) - 1
    assert counts["/stereo/centre/image"] == n_cam - 2  # the bad PNG and the out-of-order line
    assert counts["/lms_front/points"] == n_lms - 1
    assert counts["/ins/pose"] == n_ins - 1
    assert read_metadata(target, "vpr_mcap.source")["skipped"] == "4"


def test_interrupted_conversion_leaves_nothing(drive, tmp_path):
    target = tmp_path / "out" / "drive.mcap"

    def interrupt(done: int, total: int) -> None:
        if done == 10:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        convert(drive, target, progress=interrupt)
    assert not target.exists() and not any(target.parent.glob("*"))


def test_raw_velodyne_scans_convert_onto_the_true_geometry(tmp_path):
    """Synthetic raw HDL-32E PNGs (ray cast from the published extrinsics, no range noise) -> convert ->
    every point, placed by the true pose, lies on the world's surface along its beam (2 mm range steps)."""
    from vpr_mcap_converters.robotcar.files import hdl32e_origin
    from vpr_mcap_converters.synthetic import SynthConfig, SyntheticWorld, T_vehicle, read_poses, write_traversal

    cfg = SynthConfig(frames=2, image_size=(64, 48), margin_m=1.0, velodyne_hz=10.0, velodyne_azimuths=360,
                      lidar_range_noise_m=0.0)
    src = write_traversal(tmp_path / "synth", cfg)
    assert (sorted(p.suffix for p in (src / "velodyne_left").iterdir())
            == [".png"] * len(list((src / "velodyne_left").iterdir())))
    out = tmp_path / "velodyne.mcap"
    assert main(["convert", str(src), "-o", str(out), "--sensors", "velodyne_left,velodyne_right,ins"]) == 0
    world = SyntheticWorld.for_traversal(src)
    for name in ("velodyne_left", "velodyne_right"):
        t_us, poses = read_poses(src / "ground_truth" / f"{name}_poses.csv")
        clouds = [(t, m) for _, t, m in iter_messages(out, [f"/{name}/points"])]
        assert [t for t, _ in clouds] == (t_us * 1000).tolist()
        for (_, cloud), T in zip(clouds, poses, strict=True):
            pts, fields = codecs.array_from_pointcloud(cloud)
            assert fields == ["x", "y", "z", "intensity"] and cloud.frame_id == name
            assert len(pts) > 0.5 * 32 * 360 and pts[:, 3].min() >= 1  # most beams hit; 0 = no return
            T_world_sensor = T @ T_vehicle(name)
            origin = T_world_sensor[:3, :3] @ hdl32e_origin() + T_world_sensor[:3, 3]
            p_world = pts[:, :3].astype(float) @ T_world_sensor[:3, :3].T + T_world_sensor[:3, 3]
            ray = p_world - origin
            distance = np.linalg.norm(ray, axis=1)
            assert distance.min() > 1.0  # ranges up to 1 m are invalid
            depth, _, _ = world.raycast(np.broadcast_to(origin, ray.shape), ray, max_range=110.0)
            assert np.abs(depth - distance).max() < 1.5e-3  # the 2 mm range step, rounded
    static = {m.child_frame_id for _, _, m in iter_messages(out, ["/tf_static"])}
    assert {"velodyne_left", "velodyne_right"} <= static


def test_a_crop_of_more_than_a_third_of_the_rows_warns_naming_robotcar_s_size(tmp_path, capsys):
    """--crop-bottom 160 is RobotCar's 1280x960 bonnet: on a 320x240 drive it kept 80 rows without a word."""
    from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

    folder = write_traversal(tmp_path / "src", SynthConfig(frames=2, image_size=(320, 240), margin_m=4.0))
    capsys.readouterr()
    assert main(["convert", str(folder), "-o", str(tmp_path / "a.mcap"), "--crop-bottom", "160"]) == 0
    warned = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning: ")]
    assert warned == [f"warning: {folder}: --crop-bottom 160 removes 160 of the 240 rows of stereo_centre's 320x240 "
                      "images (67 %, more than a third): 160 is RobotCar's bonnet at 1280x960; at this size the same "
                      "crop is 40 rows"], warned
    assert main(["convert", str(folder), "-o", str(tmp_path / "b.mcap"), "--crop-bottom", "40"]) == 0
    assert "warning" not in capsys.readouterr().err  # a sixth of the rows: the bonnet, no word
