"""The typed records every dialect decodes to: what the synchroniser, the frame pass and the viewer use.

One record per message kind, in SI units and the message's own frame, whatever the log's encoding: a camera
image (decoded to RGB on demand), a calibration, a LiDAR cloud (finite x, y, z), a pose, a set of transforms, a
satellite fix and an IMU sample. ``stamp_ns`` is the message's own time (``header.stamp`` in ROS, ``timestamp``
in Foxglove schemas); None when the message carries none (or zero), and the reader then uses its log time.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np


class Kind(StrEnum):
    """What a message is, whatever its dialect's type name (a role is found from its topic's kind)."""

    IMAGE = "image"
    CALIBRATION = "calibration"
    CLOUD = "cloud"
    POSE = "pose"
    TRANSFORMS = "transforms"
    FIX = "fix"
    IMU = "imu"


@dataclass(frozen=True)
class Image:
    """A camera image as stored: ``compressed`` bytes in ``format`` (``jpeg``, ``png``, image_transport's
    ``"rgb8; jpeg compressed bgr8"``, ...), or raw pixels in ROS ``encoding`` (rgb8, bgr8, mono16, bayer_rggb8,
    yuv422, ...) with their size, row ``step`` and byte order. :func:`vpr_mcap.io.sources.images.rgb_pixels`
    decodes it."""

    stamp_ns: int | None
    frame_id: str
    compressed: bool
    encoding: str  # compressed: the format string as stored; raw: the pixel encoding
    data: bytes
    width: int = 0  # raw only (a compressed image's size is in its bytes)
    height: int = 0
    step: int = 0  # bytes per row (raw; 0: width * bytes per pixel)
    big_endian: bool = False  # raw multi-byte pixels


@dataclass(frozen=True)
class Calibration:
    """A camera's calibration for images of ``width`` x ``height`` as stored: ``K`` (3, 3), distortion ``D`` of
    ``distortion_model`` (``plumb_bob``, ``rational_polynomial``, ``equidistant``, ...; D empty or all zero: none),
    rectification ``R`` (3, 3) and projection ``P`` (3, 4). ``frame_id`` is the camera's optical frame."""

    stamp_ns: int | None
    frame_id: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    distortion_model: str
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    P: np.ndarray = field(default_factory=lambda: np.zeros((3, 4)))

    @property
    def distorted(self) -> bool:
        """Whether ``D`` holds any distortion (all-zero or empty coefficients are none)."""
        return bool(len(self.D)) and bool(np.any(self.D != 0))


@dataclass(frozen=True)
class Cloud:
    """A LiDAR scan: (N, 3) float64 finite x, y, z in ``frame_id`` (a message's own pose applied), and how many
    points of the message were dropped as not finite (or, for a laser scan, out of range)."""

    stamp_ns: int | None
    frame_id: str
    points: np.ndarray
    dropped: int = 0


@dataclass(frozen=True)
class Pose:
    """``T`` (4, 4): the pose of ``child_frame_id`` in ``frame_id`` (maps child points into the frame);
    ``child_frame_id`` is "" when the message does not name what it places (PoseStamped, foxglove.PoseInFrame)."""

    stamp_ns: int | None
    frame_id: str
    child_frame_id: str
    T: np.ndarray


@dataclass(frozen=True)
class Transform:
    """One edge of the transform tree: ``T`` (4, 4) places ``child`` in ``parent``."""

    stamp_ns: int | None
    parent: str
    child: str
    T: np.ndarray


@dataclass(frozen=True)
class Transforms:
    """The transforms of one message (a ROS ``TFMessage`` holds several, a ``foxglove.FrameTransform`` one).
    Whether they are static is the topic's (``/tf_static``), not the message's: the reader decides."""

    transforms: tuple[Transform, ...]


@dataclass(frozen=True)
class Fix:
    """A satellite fix: WGS84 degrees and metres above the ellipsoid; ``ok`` false for a message that says it has
    no fix (ROS ``status.status`` -1, Foxglove covariance type UNKNOWN with zero covariance is still a fix);
    ``covariance`` (3, 3) m^2 in east-north-up, None when unknown."""

    stamp_ns: int | None
    frame_id: str
    latitude: float
    longitude: float
    altitude: float
    ok: bool = True
    covariance: np.ndarray | None = None


@dataclass(frozen=True)
class Imu:
    """An IMU sample in ``frame_id``: ``orientation`` (x, y, z, w) of the frame in its fixed frame, None when the
    message says it has none (ROS ``orientation_covariance[0] == -1``); rates in rad/s, accelerations in m/s^2."""

    stamp_ns: int | None
    frame_id: str
    orientation: np.ndarray | None
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray


Record = Image | Calibration | Cloud | Pose | Transforms | Fix | Imu
