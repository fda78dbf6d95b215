"""MCAP I/O layer: codecs round-trip exactly, the writer is atomic, raw copies keep every byte."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader

from vpr_mcap.errors import InputError
from vpr_mcap.geometry.se3 import pose_from_xyzrpy
from vpr_mcap.io import codecs
from vpr_mcap.io.reader import copy_messages, iter_messages, iter_raw_messages, list_metadata, read_metadata
from vpr_mcap.io.writer import McapWriter
from vpr_mcap.messages import PairFeatures


@pytest.fixture
def rgb() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (24, 32, 3), dtype=np.uint8)


def test_lossless_image_is_pixel_exact_and_jpeg_is_close(rgb):
    png = codecs.encode_image(rgb, 123, "cam", lossless=True)
    assert png.format == "png" and png.frame_id == "cam" and png.timestamp.ToNanoseconds() == 123
    assert np.array_equal(codecs.decode_image(png), rgb)
    smooth = np.zeros((32, 32, 3), np.uint8)
    smooth[..., 0] = 200  # pure red: channel order mistakes would show as blue
    jpg = codecs.decode_image(codecs.encode_image(smooth, 0, "cam", lossless=False))
    assert jpg[..., 0].mean() > 190 and jpg[..., 2].mean() < 10


def test_pointcloud_round_trip_float32():
    pts = np.random.default_rng(1).normal(size=(50, 4)) * 30
    msg = codecs.pointcloud_from_array(pts, ["x", "y", "z", "reflectance"], 7, "lms_front")
    assert msg.point_stride == 16 and len(msg.data) == 50 * 16
    back, names = codecs.array_from_pointcloud(msg)
    assert names == ["x", "y", "z", "reflectance"]
    assert np.array_equal(back, pts.astype(np.float32))


def test_pose_transform_and_calibration_round_trip():
    T = pose_from_xyzrpy(10.0, -2.0, 0.5, 0.1, -0.3, 2.5)
    assert np.allclose(codecs.pose_from_msg(codecs.pose_to_msg(T)), T, atol=1e-12)
    tf = codecs.frame_transform(T, 5, "world", "vehicle")
    assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "vehicle")
    assert np.allclose(codecs.transform_from_msg(tf), T, atol=1e-12)
    K = np.array([[400.0, 0, 160], [0, 410, 120], [0, 0, 1]])
    K2, w, h = codecs.intrinsics_from_calibration(codecs.calibration_msg(K, 320, 200, 0, "cam"))
    assert np.array_equal(K2, K) and (w, h) == (320, 200)


def _write_sample(path, rgb):
    T = pose_from_xyzrpy(1, 2, 3, 0, 0, 0.5)
    with McapWriter(path) as w:
        w.write("/img", codecs.encode_image(rgb, 30, "cam", True), 30)
        w.write("/tf", codecs.frame_transform(T, 10, "world", "vehicle"), 10)
        w.write("/pf", PairFeatures(query_drive="q", n_matches=17), 20)
        w.add_metadata("vpr_mcap.source", {"traversal": "x", "lossless": "true"})
    return T


def test_written_file_has_summary_crcs_and_reads_in_log_time_order(tmp_path, rgb):
    path = tmp_path / "a.mcap"
    T = _write_sample(path, rgb)
    got = list(iter_messages(path))
    assert [(t, lt) for t, lt, _ in got] == [("/tf", 10), ("/pf", 20), ("/img", 30)]
    assert np.allclose(codecs.transform_from_msg(got[0][2]), T)
    assert got[1][2].n_matches == 17  # vpr.* decoded from the embedded descriptor
    assert np.array_equal(codecs.decode_image(got[2][2]), rgb)
    assert [t for t, *_ in iter_messages(path, topics=["/img"])] == ["/img"]
    assert [lt for _, lt, _ in iter_messages(path, start_ns=10, end_ns=30)] == [10, 20]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == 3 and summary.chunk_indexes
    assert read_metadata(path, "vpr_mcap.source") == {"traversal": "x", "lossless": "true"}
    with pytest.raises(InputError, match="no metadata record 'nope'"):
        read_metadata(path, "nope")


def test_copy_messages_keeps_bytes_and_adds_new_messages(tmp_path, rgb):
    src, dst = tmp_path / "a.mcap", tmp_path / "b.mcap"
    _write_sample(src, rgb)
    with McapWriter(dst) as w:
        assert copy_messages(src, w) == 3
        w.write("/img2", codecs.encode_image(rgb, 40, "cam", True), 40)
    a = {(m.topic, m.log_time_ns): m.data for m in iter_raw_messages(src)}
    b = {(m.topic, m.log_time_ns): m.data for m in iter_raw_messages(dst)}
    assert all(b[k] == v for k, v in a.items()) and len(b) == 4
    assert list_metadata(dst) == list_metadata(src)
    with open(dst, "rb") as f:
        schemas = make_reader(f).get_summary().schemas
    assert sorted(s.name for s in schemas.values()) == [  # copied and new CompressedImage share one schema
        "foxglove.CompressedImage", "foxglove.FrameTransform", "vpr.PairFeatures"]


def test_interrupted_write_leaves_nothing(tmp_path, rgb):
    target = tmp_path / "out.mcap"
    with pytest.raises(KeyboardInterrupt):
        with McapWriter(target) as w:
            w.write("/img", codecs.encode_image(rgb, 1, "cam", True), 1)
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_non_mcap_file_is_input_error(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(InputError, match="not an MCAP file"):
        list(iter_messages(bad))
    with pytest.raises(InputError, match="no such MCAP file"):
        list(iter_messages(tmp_path / "missing.mcap"))
