"""Camera images of any dialect -> (H, W, 3) uint8 RGB: compressed bytes or raw pixels in a ROS encoding.

Compressed images (``jpeg``, ``png``, image_transport's ``"rgb8; jpeg compressed bgr8"``, ...) go through the one
compressed-image decoder of the project (:func:`vpr_mcap.io.codecs.decode_compressed`), so a vpr-mcap file's
images decode exactly as they always did. Raw pixels are converted with OpenCV from the encodings of ROS's
``sensor_msgs/image_encodings.hpp``: rgb8, bgr8, rgba8, bgra8, mono8 (and their 16-bit forms), the four Bayer
patterns (8 and 16 bit), uyvy (``yuv422``) and yuyv (``yuv422_yuy2``), and Foxglove's ``8UC1`` (mono8) and ``8UC3``
(bgr8, OpenCV's order). 16-bit pixels become 8-bit by a right shift of the image's own bit depth: the bits above
the highest set bit of the image's largest value are dropped, its top 8 significant bits kept (a 12-bit sensor's
``mono16`` image is shifted by 4, a full 16-bit one by 8, an image whose values are all below 256 not at all).
Depth images (``16UC1``, ``32FC1``, image_transport's ``compressedDepth``) are not camera images: one line says so.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

from vpr_mcap.errors import UnusableMessage
from vpr_mcap.io.codecs import decode_compressed
from vpr_mcap.io.sources.records import Image

# an OpenCV matrix type of one channel wider than 8 bits (REP-118 depth images: 16UC1 millimetres, 32FC1 metres)
_DEPTH = re.compile(r"(16|32|64)[USF]C1?", re.IGNORECASE)


def is_depth_encoding(encoding: str) -> bool:
    """Whether a raw image ``encoding`` (or the original encoding of a compressed ``format``, before its ``;``) is a
    depth image (``16UC1``, ``32FC1``, ...; image_transport's ``compressedDepth``) rather than a camera's."""
    text = encoding.strip()
    if "compresseddepth" in text.lower():
        return True
    return bool(_DEPTH.fullmatch(text.split(";")[0].strip()))


@dataclass(frozen=True)
class _Layout:
    """How a raw encoding stores one pixel: channels, bytes per channel, and the OpenCV conversion to RGB (None:
    already RGB)."""

    channels: int
    depth: int  # bytes per channel: 1 or 2
    to_rgb: int | None


_BAYER = {  # ROS names the 2x2 tile from its top-left; OpenCV names it from the second row's second and third pixel
    "rggb": cv2.COLOR_BayerBG2RGB,
    "bggr": cv2.COLOR_BayerRG2RGB,
    "gbrg": cv2.COLOR_BayerGR2RGB,
    "grbg": cv2.COLOR_BayerGB2RGB,
}
_LAYOUTS: dict[str, _Layout] = {
    "rgb8": _Layout(3, 1, None),
    "bgr8": _Layout(3, 1, cv2.COLOR_BGR2RGB),
    "8uc3": _Layout(3, 1, cv2.COLOR_BGR2RGB),
    "rgba8": _Layout(4, 1, cv2.COLOR_RGBA2RGB),
    "bgra8": _Layout(4, 1, cv2.COLOR_BGRA2RGB),
    "mono8": _Layout(1, 1, cv2.COLOR_GRAY2RGB),
    "8uc1": _Layout(1, 1, cv2.COLOR_GRAY2RGB),
    "rgb16": _Layout(3, 2, None),
    "bgr16": _Layout(3, 2, cv2.COLOR_BGR2RGB),
    "rgba16": _Layout(4, 2, cv2.COLOR_RGBA2RGB),
    "bgra16": _Layout(4, 2, cv2.COLOR_BGRA2RGB),
    "mono16": _Layout(1, 2, cv2.COLOR_GRAY2RGB),
    # 4:2:2, two bytes a pixel in pairs sharing U and V (V4L2's packed YUV formats; ROS's deprecated names first)
    "yuv422": _Layout(2, 1, cv2.COLOR_YUV2RGB_UYVY),
    "uyvy": _Layout(2, 1, cv2.COLOR_YUV2RGB_UYVY),
    "yuv422_yuy2": _Layout(2, 1, cv2.COLOR_YUV2RGB_YUYV),
    "yuyv": _Layout(2, 1, cv2.COLOR_YUV2RGB_YUYV),
    **{f"bayer_{tile}{bits}": _Layout(1, bits // 8, code) for tile, code in _BAYER.items() for bits in (8, 16)},
}
RAW_ENCODINGS = tuple(sorted(_LAYOUTS))  # what rgb_pixels reads (lower case; the encoding is matched ignoring case)


def rgb_pixels(image: Image) -> np.ndarray:
    """(H, W, 3) uint8 RGB pixels of ``image``; an :class:`~vpr_mcap.errors.UnusableMessage` saying why not (a depth
    image, an encoding it does not know, a size, step or data length that disagree, data that does not decode)."""
    if image.compressed:
        if is_depth_encoding(image.encoding):
            raise UnusableMessage(f"format {image.encoding!r} is a depth image, not a camera image")
        return decode_compressed(image.data, image.encoding)
    return _raw_pixels(image)


def _raw_pixels(image: Image) -> np.ndarray:
    encoding = image.encoding.strip()
    if is_depth_encoding(encoding):
        raise UnusableMessage(f"encoding {encoding!r} is a depth image, not a camera image")
    layout = _LAYOUTS.get(encoding.lower())
    if layout is None:
        raise UnusableMessage(f"raw image encoding {encoding!r} is not one this reads ({', '.join(RAW_ENCODINGS)})")
    width, height = int(image.width), int(image.height)
    if width <= 0 or height <= 0:
        raise UnusableMessage(f"raw {encoding} image of size {width}x{height}")
    if layout.channels == 2 and width % 2:
        raise UnusableMessage(f"{encoding} image of odd width {width}: 4:2:2 pixels come in pairs")
    row = width * layout.channels * layout.depth
    step = int(image.step) or row
    if step < row:
        raise UnusableMessage(f"row step {step} is shorter than a row of {width} {encoding} pixels ({row} bytes)")
    if len(image.data) != step * height:
        raise UnusableMessage(f"{encoding} image of {width}x{height} with step {step} needs {step * height} bytes, "
                              f"has {len(image.data)}")
    dtype = np.dtype(np.uint8) if layout.depth == 1 else np.dtype(">u2" if image.big_endian else "<u2")
    values = np.ndarray((height, width * layout.channels), dtype=dtype, buffer=image.data,
                        strides=(step, layout.depth))
    if layout.depth == 2:
        values = _to_8_bit(values)
    if layout.to_rgb is None:  # already RGB: a copy of its own (the message's bytes are read-only)
        return np.array(values).reshape(height, width, 3)
    pixels = np.ascontiguousarray(values).reshape(height, width, layout.channels)
    return cv2.cvtColor(pixels if layout.channels > 1 else pixels[:, :, 0], layout.to_rgb)


def _to_8_bit(values: np.ndarray) -> np.ndarray:
    """16-bit values as uint8: shifted right by the bits above 8 of the largest value (the image's bit depth)."""
    top = int(values.max()) if values.size else 0
    shift = max(0, top.bit_length() - 8)
    return (values >> shift).astype(np.uint8)
