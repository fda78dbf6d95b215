"""RobotCar file readers: Bayer colours, scan records, INS rows, models, extrinsics."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from converters.robotcar import files
from converters.synthetic import mosaic_gbrg
from vpr_mcap.errors import InputError
from vpr_mcap.geometry.se3 import pose_from_xyzrpy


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
