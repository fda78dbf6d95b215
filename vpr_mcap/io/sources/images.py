"""Camera images to RGB pixels: compressed ones through OpenCV (:func:`vpr_mcap.io.codecs.decode_image`), raw
ones by their ROS encoding. (The lead's first cut: compressed and 8-bit RGB/BGR/mono only.)"""

from __future__ import annotations

import cv2
import numpy as np

from vpr_mcap.errors import UnusableMessage
from vpr_mcap.io.codecs import decode_compressed
from vpr_mcap.io.sources.records import Image

DEPTH_ENCODINGS = frozenset({"16UC1", "32FC1", "16SC1", "32SC1", "64FC1"})
_CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}


def is_depth_encoding(encoding: str) -> bool:
    """Whether a raw image encoding holds depth (or other single-channel measurements), not a camera's image."""
    return encoding in DEPTH_ENCODINGS


def rgb_pixels(image: Image) -> np.ndarray:
    """(H, W, 3) uint8 RGB pixels of a camera image (an :class:`UnusableMessage` saying why not)."""
    if image.compressed:
        return decode_compressed(image.data, image.encoding)
    if is_depth_encoding(image.encoding):
        raise UnusableMessage(f"a {image.encoding} depth image, not a camera image")
    channels = _CHANNELS.get(image.encoding)
    if channels is None:
        raise UnusableMessage(f"raw image encoding {image.encoding!r} is not read")
    step = image.step or image.width * channels
    if image.width <= 0 or image.height <= 0 or step < image.width * channels:
        raise UnusableMessage(f"{image.width}x{image.height} image with row step {step}: the sizes do not fit")
    if len(image.data) < step * image.height:
        raise UnusableMessage(f"{len(image.data)} bytes for {image.height} rows of {step}")
    rows = np.frombuffer(image.data, np.uint8, step * image.height).reshape(image.height, step)
    pixels = rows[:, : image.width * channels].reshape(image.height, image.width, channels)
    code = {"bgr8": cv2.COLOR_BGR2RGB, "mono8": cv2.COLOR_GRAY2RGB, "rgba8": cv2.COLOR_RGBA2RGB,
            "bgra8": cv2.COLOR_BGRA2RGB}.get(image.encoding)
    return np.ascontiguousarray(pixels) if code is None else cv2.cvtColor(pixels, code)
