"""Camera images of every encoding -> RGB pixels (vpr_mcap/io/sources/images.py), from bytes rosbags wrote.

Each encoding is packed here from known RGB pixels by ROS's definition of it (tests/ros_bags.py), serialized by
rosbags as a ``sensor_msgs/msg/Image``, decoded by the ``ros2`` dialect and turned into pixels: the pixels must be
the known ones (exactly where the encoding is lossless).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.ros_bags import (
    ROS2,
    bag_bytes,
    compressed_image2,
    image2,
    mosaic,
    pack_yuv422,
    padded_rows,
)
from vpr_mcap.errors import UnusableMessage
from vpr_mcap.io.codecs import decode_image, encode_image
from vpr_mcap.io.sources.base import ChannelType
from vpr_mcap.io.sources.images import is_depth_encoding, rgb_pixels
from vpr_mcap.io.sources.records import Image
from vpr_mcap.io.sources.ros2 import Ros2

RNG = np.random.default_rng(7)
RGB = RNG.integers(0, 256, (6, 8, 3), dtype=np.uint8)  # H 6, W 8
H, W = RGB.shape[:2]


def _decode(msg, msgtype: str = "sensor_msgs/msg/Image") -> Image:
    channel = ChannelType("cdr", msgtype, "ros2msg", ROS2.generate_msgdef(msgtype, ros_version=2)[0].encode())
    record = Ros2().decoder(channel)(bag_bytes(msg, msgtype))
    assert isinstance(record, Image)
    return record


def _raw(encoding: str, rows: np.ndarray, width: int = W, pad: int = 5, big_endian: bool = False) -> Image:
    rows = np.ascontiguousarray(rows).view(np.uint8).reshape(rows.shape[0], -1)
    step = rows.shape[1] + pad
    return _decode(image2(1_000, "camera_optical", encoding, width, rows.shape[0], padded_rows(rows, step), step,
                          big_endian))


@pytest.mark.parametrize(("encoding", "pixels"), [
    ("rgb8", RGB),
    ("bgr8", RGB[:, :, ::-1]),
    ("8UC3", RGB[:, :, ::-1]),  # Foxglove's 8UC3 is OpenCV's order
    ("rgba8", np.dstack([RGB, np.full((H, W), 9, np.uint8)])),
    ("bgra8", np.dstack([RGB[:, :, ::-1], np.full((H, W), 9, np.uint8)])),
])
def test_colour_encodings_with_padded_rows_give_the_pixels(encoding, pixels):
    record = _raw(encoding, pixels.reshape(H, -1))
    assert record.step == pixels.shape[1] * pixels.shape[2] + 5
    out = rgb_pixels(record)
    assert out.dtype == np.uint8 and out.shape == (H, W, 3) and out.flags.writeable
    np.testing.assert_array_equal(out, RGB)


@pytest.mark.parametrize("encoding", ["mono8", "8UC1"])
def test_mono8_is_grey_in_all_three_channels(encoding):
    grey = RGB[:, :, 0]
    out = rgb_pixels(_raw(encoding, grey))
    np.testing.assert_array_equal(out, np.repeat(grey[:, :, None], 3, axis=2))


@pytest.mark.parametrize("big_endian", [False, True])
@pytest.mark.parametrize(("bits", "shift"), [(16, 8), (12, 4), (8, 0)])
def test_mono16_keeps_the_top_8_bits_of_the_images_bit_depth(bits, shift, big_endian):
    values = RNG.integers(0, 2**bits, (H, W)).astype(np.uint16)
    values[0, 0] = 2**bits - 1  # the image's largest value sets its depth
    out = rgb_pixels(_raw("mono16", values.astype(">u2" if big_endian else "<u2"), big_endian=big_endian))
    np.testing.assert_array_equal(out[:, :, 0], (values >> shift).astype(np.uint8))
    np.testing.assert_array_equal(out[:, :, 1], out[:, :, 2])


def test_rgb16_big_endian_is_shifted_like_mono16():
    values = RGB.astype(np.uint16) << 8 | 0x3F  # full 16-bit range: shift 8 gives RGB back
    out = rgb_pixels(_raw("rgb16", values.astype(">u2").reshape(H, -1), big_endian=True))
    np.testing.assert_array_equal(out, RGB)


COLOUR = np.array([200, 100, 50], dtype=np.uint8)


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
@pytest.mark.parametrize("bits", [8, 16])
def test_bayer_patterns_demosaic_to_the_mosaicked_colours(pattern, bits):
    """A uniform colour mosaicked by ROS's naming comes back as that colour (OpenCV names the tiles differently: a
    wrong mapping swaps red and blue or puts green where red was)."""
    rgb = np.broadcast_to(COLOUR, (8, 10, 3)).copy()
    raw = mosaic(rgb, pattern)
    if bits == 16:
        raw = raw.astype("<u2") << 8
    out = rgb_pixels(_raw(f"bayer_{pattern}{bits}", raw, width=10))
    np.testing.assert_array_equal(out[2:-2, 2:-2], rgb[2:-2, 2:-2])
    # and a picture with structure: each mosaic pixel keeps its own channel's value where it was sampled
    picture = RNG.integers(0, 256, (8, 10, 3), dtype=np.uint8)
    out = rgb_pixels(_raw(f"bayer_{pattern}8", mosaic(picture, pattern), width=10))
    channel = {"r": 0, "g": 1, "b": 2}
    for dy in (0, 1):
        for dx in (0, 1):
            c = channel[pattern[2 * dy + dx]]
            np.testing.assert_array_equal(out[2 + dy:-2:2, 2 + dx:-2:2, c], picture[2 + dy:-2:2, 2 + dx:-2:2, c])


def _bt601(y: float, u: float, v: float) -> np.ndarray:
    """RGB of one YUV sample by BT.601 in studio range (Y 16-235: what V4L2 cameras send, and OpenCV's 4:2:2
    conversion assumes)."""
    y, u, v = 1.164 * (float(y) - 16), float(u) - 128, float(v) - 128
    return np.clip(np.round([y + 1.596 * v, y - 0.813 * v - 0.391 * u, y + 2.018 * u]), 0, 255)


@pytest.mark.parametrize(("encoding", "order"), [("uyvy", "uyvy"), ("yuv422", "uyvy"), ("yuyv", "yuyv"),
                                                  ("yuv422_yuy2", "yuyv")])
def test_yuv422_byte_orders_as_ros_defines_them(encoding, order):
    y = RNG.integers(16, 236, (H, W)).astype(np.uint8)
    u = RNG.integers(60, 200, (H, W // 2)).astype(np.uint8)
    v = RNG.integers(60, 200, (H, W // 2)).astype(np.uint8)
    out = rgb_pixels(_raw(encoding, pack_yuv422(y, u, v, order))).astype(int)
    for row in range(H):
        for col in range(W):
            expected = _bt601(y[row, col], u[row, col // 2], v[row, col // 2])
            assert np.abs(out[row, col] - expected).max() <= 2, (encoding, row, col, out[row, col], expected)
    # grey (U = V = 128): R = G = B, from Y alone (a swapped byte order would read U or V as brightness)
    grey = rgb_pixels(_raw(encoding, pack_yuv422(y, np.full_like(u, 128), np.full_like(v, 128), order)))
    np.testing.assert_array_equal(grey[:, :, 0], grey[:, :, 2])
    assert np.abs(grey[:, :, 0].astype(float) - np.clip(1.164 * (y.astype(float) - 16), 0, 255)).max() <= 1


@pytest.mark.parametrize("fmt", ["png", "bgr8; png compressed bgr8", "rgb8; png compressed bgr8"])
def test_png_formats_decode_to_the_pixels(fmt):
    ok, png = cv2.imencode(".png", RGB[:, :, ::-1])
    assert ok
    record = _decode(compressed_image2(5, "cam", fmt, png.tobytes()), "sensor_msgs/msg/CompressedImage")
    assert record.compressed and record.encoding == fmt
    np.testing.assert_array_equal(rgb_pixels(record), RGB)


@pytest.mark.parametrize("fmt", ["jpeg", "rgb8; jpeg compressed bgr8"])
def test_jpeg_formats_decode_as_the_projects_own_images_do(fmt):
    smooth = np.dstack([*np.meshgrid(np.linspace(0, 250, 32), np.linspace(20, 200, 24)), np.full((24, 32), 90.0)])
    picture = smooth.astype(np.uint8)
    native = encode_image(picture, 5, "cam", lossless=False)
    record = _decode(compressed_image2(5, "cam", fmt, native.data), "sensor_msgs/msg/CompressedImage")
    np.testing.assert_array_equal(rgb_pixels(record), decode_image(native))  # the same decoder, bit for bit
    assert np.abs(rgb_pixels(record).astype(int) - picture).mean() < 3  # and it is the picture


@pytest.mark.parametrize(("encoding", "compressed"), [("16UC1", False), ("32FC1", False), ("16uc1", False),
                                                      ("16UC1; compressedDepth png", True),
                                                      ("32FC1; compressedDepth", True), ("16UC1; png", True)])
def test_depth_images_are_refused_as_a_camera(encoding, compressed):
    assert is_depth_encoding(encoding)
    record = Image(1, "depth", compressed, encoding, b"\0" * 32, 4, 4, 8)
    with pytest.raises(UnusableMessage, match="depth image, not a camera") as info:
        rgb_pixels(record)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("encoding", ["rgb8", "mono16", "bayer_rggb8", "yuv422", "jpeg", "8UC3",
                                      "rgb8; jpeg compressed bgr8"])
def test_camera_encodings_are_not_depth(encoding):
    assert not is_depth_encoding(encoding)


@pytest.mark.parametrize(("record", "why"), [
    (Image(1, "c", False, "rgb8", bytes(6 * 8 * 3), 8, 6, 20), "row step 20 is shorter than a row"),
    (Image(1, "c", False, "rgb8", bytes(6 * 24 - 1), 8, 6, 24), "needs 144 bytes, has 143"),
    (Image(1, "c", False, "rgb8", bytes(6 * 24 + 3), 8, 6, 24), "needs 144 bytes, has 147"),
    (Image(1, "c", False, "rgb8", bytes(12), 100_000, 100_000, 300_000), "needs 30000000000 bytes, has 12"),
    (Image(1, "c", False, "uyvy", bytes(7 * 2 * 2), 7, 2, 14), "odd width 7"),
    (Image(1, "c", False, "nv12", bytes(24), 4, 4, 4), "raw image encoding 'nv12' is not one this reads"),
    (Image(1, "c", False, "rgb8", b"", 0, 0, 0), "size 0x0"),
    (Image(1, "c", True, "jpeg", b"\xff\xd8 not a jpeg", 0, 0, 0), "cannot decode 'jpeg' image of 13 bytes"),
    (Image(1, "c", True, "png", b"", 0, 0, 0), "empty 'png' image"),
])
def test_images_that_cannot_be_decoded_say_why_in_one_line(record, why):
    with pytest.raises(UnusableMessage, match=why) as info:
        rgb_pixels(record)
    assert "\n" not in str(info.value)


def test_a_zero_step_means_packed_rows():
    record = Image(1, "c", False, "rgb8", RGB.tobytes(), W, H, 0)
    np.testing.assert_array_equal(rgb_pixels(record), RGB)
