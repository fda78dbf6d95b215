"""RobotCar file readers: Bayer colours, scan records, INS rows, models, extrinsics."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vpr_mcap.errors import InputError
from vpr_mcap.geometry.se3 import pose_from_xyzrpy
from vpr_mcap_converters.robotcar import files
from vpr_mcap_converters.synthetic import mosaic_gbrg


def test_gbrg_png_demosaics_to_the_right_colours(tmp_path):
    rgb = np.zeros((16, 16, 3), np.uint8)
    rgb[:, :8] = (200, 100, 30)  # orange left half, teal right half: swapped R/B would show
    rgb[:, 8:] = (10, 150, 240)
    cv2.imwrite(str(tmp_path / "f.png"), mosaic_gbrg(rgb))
    out = files.read_bayer_png(tmp_path / "f.png", "gbrg")
    assert out.shape == (16, 16, 3)
    assert np.array_equal(out[4:12, 1:6], rgb[4:12, 1:6])  # away from the colour edge: exact
    assert np.array_equal(out[4:12, 10:15], rgb[4:12, 10:15])


def test_rggb_png_demosaics_to_the_right_colours(tmp_path):
    bayer = np.empty((8, 8), np.uint8)
    bayer[0::2, 0::2], bayer[0::2, 1::2], bayer[1::2, 0::2], bayer[1::2, 1::2] = 220, 90, 90, 40  # R G / G B
    cv2.imwrite(str(tmp_path / "m.png"), bayer)
    assert np.array_equal(files.read_bayer_png(tmp_path / "m.png", "rggb")[3, 3], [220, 90, 40])


def test_scan_records(tmp_path):
    xyz = np.arange(30, dtype="<f8").reshape(10, 3)
    xyz.tofile(tmp_path / "a.bin")
    assert np.array_equal(files.read_lms(tmp_path / "a.bin"), xyz)
    velo = np.arange(20, dtype="<f4").reshape(4, 5)  # rows x, y, z, intensity
    velo.tofile(tmp_path / "v.bin")
    assert np.array_equal(files.read_velodyne_bin(tmp_path / "v.bin"), velo.T)
    (tmp_path / "bad.bin").write_bytes(b"\0" * 50)
    with pytest.raises(InputError, match="size 50 bytes is not a multiple of the 24-byte record"):
        files.read_lms(tmp_path / "bad.bin")


def test_timestamps_yield_errors_for_bad_and_out_of_order_lines(tmp_path):
    path = tmp_path / "x.timestamps"
    path.write_text("100 1\n200 1\n150 1\nabc 1\n300\n")
    got = list(files.read_timestamps(path))
    assert [g.timestamp_us for g in got if isinstance(g, files.Stamp)] == [100, 200, 300]
    errors = [str(g) for g in got if isinstance(g, InputError)]
    assert errors == [f"{path}:3: timestamp 150 out of order (not after 200)",
                      f"{path}:4: expected '<timestamp> <chunk>', got 'abc 1'"]


def test_ins_rows_parse_pose_and_flag_bad_lines(tmp_path):
    path = tmp_path / "ins.csv"
    row = "1000,INS_SOLUTION_GOOD,51.7,-1.2,110.0,5735000.5,620000.25,-110.0,30U,1,2,3,0.01,-0.02,1.5"
    path.write_text(f"{files.INS_HEADER}\n{row}\n1001,INS_SOLUTION_GOOD,oops\n")
    good, bad = list(files.read_ins(path))
    assert good.timestamp_us == 1000 and good.good and good.latitude == 51.7 and good.line == 2
    assert np.allclose(good.T_world_ins, pose_from_xyzrpy(5735000.5, 620000.25, -110.0, 0.01, -0.02, 1.5))
    assert str(bad) == f"{path}:3: expected 15 columns, got 3"
    path.write_text("time,lat\n")
    with pytest.raises(InputError, match="unexpected header"):
        list(files.read_ins(path))


def test_ins_rows_out_of_order_are_errors_on_their_line(tmp_path):
    path = tmp_path / "ins.csv"
    rest = "INS_SOLUTION_GOOD,51.7,-1.2,110.0,5735000.5,620000.25,-110.0,30U,1,2,3,0.01,-0.02,1.5"
    path.write_text(f"{files.INS_HEADER}\n1000,{rest}\n\n1000,{rest}\n900,{rest}\n1001,{rest}\n")
    got = list(files.read_ins(path))
    assert [(g.timestamp_us, g.line) for g in got if isinstance(g, files.InsRow)] == [(1000, 2), (1001, 6)]
    assert [str(g) for g in got if isinstance(g, InputError)] == [
        f"{path}:4: timestamp 1000 out of order (not after 1000)",
        f"{path}:5: timestamp 900 out of order (not after 1000)",
    ]


def test_camera_model_and_lut(tmp_path):
    (tmp_path / "cam.txt").write_text("400 401 160 120\n0 0 1 0\n1 0 0 0\n0 1 0 0\n0 0 0 1\n")
    model = files.read_camera_model(tmp_path, "cam")
    assert np.array_equal(model.K, [[400, 0, 160], [0, 401, 120], [0, 0, 1]])
    assert model.G_camera_image[0, 2] == 1 and model.lut_path is None
    (tmp_path / "cam_distortion_lut.bin").write_bytes(b"\0" * 16)
    with pytest.raises(InputError, match="does not match a 4x4 LUT"):
        files.read_undistort_maps(files.read_camera_model(tmp_path, "cam").lut_path, 4, 4)


def _raw_velodyne_png(path, ranges_raw: np.ndarray, intensities: np.ndarray, azimuth_cdeg: np.ndarray,
                      times: np.ndarray):
    """A raw HDL-32E scan built byte by byte from the published layout (written out here, not the writer's):
    rows 0-31 intensity; laser k's range as uint16, low byte in row 32 + 2k, high byte in row 33 + 2k (2 mm
    steps); the azimuth's low / high byte in rows 96 / 97 (0.01 deg); the int64 time's bytes, least
    significant first, in rows 98-105."""
    n = ranges_raw.shape[1]
    img = np.zeros((106, n), np.uint8)
    img[:32] = intensities
    for k in range(32):
        img[32 + 2 * k] = ranges_raw[k] % 256
        img[33 + 2 * k] = ranges_raw[k] // 256
    img[96], img[97] = azimuth_cdeg % 256, azimuth_cdeg // 256
    for b in range(8):
        img[98 + b] = (times >> (8 * b)) & 0xFF
    cv2.imwrite(str(path), img)


def test_raw_velodyne_png_byte_layout_and_geometry(tmp_path):
    """Known bytes -> known points: laser 0 (elevation -0.1862 rad, looking up), laser 31 (0.5353 rad, down)."""
    ranges = np.zeros((32, 3), np.int64)
    ranges[0, 0] = 6172  # 12.344 m: both bytes matter (6172 = 24 * 256 + 28)
    ranges[31, 1] = 50000  # 100 m
    ranges[5, 2] = 500  # exactly 1 m: invalid (ranges up to 1 m are)
    ranges[6, 2] = 501  # 1.002 m: valid
    intensity = np.zeros((32, 3), np.uint8)
    intensity[0, 0], intensity[31, 1], intensity[6, 2] = 77, 200, 9
    azimuth = np.array([9000, 0, 35999])  # 90 deg, 0 deg, 359.99 deg
    times = np.array([1_418_132_462_000_001, 1_418_132_462_000_051, 1_418_132_462_050_000], dtype=np.int64)
    path = tmp_path / "1418132462000000.png"
    _raw_velodyne_png(path, ranges, intensity, azimuth, times)

    scan = files.read_velodyne_raw(path)
    assert scan.ranges_m[0, 0] == pytest.approx(12.344) and scan.ranges_m[31, 1] == pytest.approx(100.0)
    np.testing.assert_allclose(np.degrees(scan.azimuths_rad), [90.0, 0.0, 359.99], atol=1e-9)
    assert scan.times_us.tolist() == times.tolist() and scan.intensities[0, 0] == 77

    points = files.read_velodyne_png(path)  # x, y, z, intensity in the sensor frame, ranges > 1 m only
    assert points.shape == (3, 4)
    h = 0.090805  # base-to-fire height: z = sin(e) r - h (z down)
    expected = {
        77: [np.cos(-0.1862) * 12.344, 0.0, np.sin(-0.1862) * 12.344 - h],  # azimuth 90: x = sin(a) cos(e) r
        200: [0.0, -np.cos(0.5353) * 100.0, np.sin(0.5353) * 100.0 - h],  # azimuth 0: y = -cos(a) cos(e) r
        9: [np.sin(np.radians(359.99)) * np.cos(-0.0466) * 1.002, -np.cos(np.radians(359.99)) * np.cos(-0.0466) * 1.002,
            np.sin(-0.0466) * 1.002 - h],  # laser 6
    }
    for row in points:
        np.testing.assert_allclose(row[:3], expected[int(row[3])], atol=1e-9)


def test_raw_velodyne_png_that_is_not_one_is_refused(tmp_path):
    cv2.imwrite(str(tmp_path / "bad.png"), np.zeros((100, 10), np.uint8))
    with pytest.raises(InputError, match="106-row raw Velodyne"):
        files.read_velodyne_png(tmp_path / "bad.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="cannot decode"):
        files.read_velodyne_png(tmp_path / "junk.png")
