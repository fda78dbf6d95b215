"""The RobotCar sensors the converter knows: where their files are and which channel they go to.

Topics and frames follow ``docs/channels.md``; adding a sensor is one entry here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vpr_mcap.contract import (
    FRAME_MAP,
    FRAME_WORLD,
    TOPIC_CAMERA_INFO,
    TOPIC_IMAGE,
    TOPIC_INS_FIX,
    TOPIC_INS_POSE,
    TOPIC_LMS_FRONT,
    TOPIC_TF,
    TOPIC_TF_STATIC,
)

from . import files


@dataclass(frozen=True)
class CameraSpec:
    """A Bayer camera: images in ``folder``, listed in ``timestamps``, calibrated by ``models/<model>``."""

    name: str  # also the frame id of the camera body
    folder: str
    timestamps: str
    pattern: str  # Bayer layout of the raw PNG
    model: str
    topic: str
    info_topic: str
    extrinsics: str  # extrinsics/<extrinsics>.txt

    @property
    def image_frame(self) -> str:
        """Optical frame (z forward) the image and its calibration are published in."""
        return f"{self.name}_image"


@dataclass(frozen=True)
class ScanSpec:
    """A LiDAR: one ``.bin`` per scan in ``folder`` (or a raw ``.png``, where ``read_png`` is set), listed
    in ``timestamps``."""

    name: str  # also the frame id
    folder: str
    timestamps: str
    read: Callable[[Path], np.ndarray]  # (N, k) float64 in the scanner frame
    fields: tuple[str, ...]  # point cloud fields written (2-D scans get z = 0)
    topic: str
    extrinsics: str
    read_png: Callable[[Path], np.ndarray] | None = None  # raw scans (Velodyne), same columns as ``read``

    def scan_file(self, folder: Path, timestamp_us: int) -> Path:
        """``<t>.bin``, or the raw ``<t>.png`` when only that exists and this sensor has a raw format."""
        path = folder / f"{timestamp_us}.bin"
        raw = path.with_suffix(".png")
        return raw if self.read_png is not None and not path.exists() and raw.exists() else path

    def points(self, path: Path) -> np.ndarray:
        """(N, len(fields)) values of one scan file, z = 0 inserted for 2-D scanners."""
        values = self.read_png(path) if path.suffix == ".png" and self.read_png is not None else self.read(path)
        if self.fields == ("x", "y", "z", "reflectance") and values.shape[1] == 3:
            values = np.column_stack([values[:, :2], np.zeros(len(values)), values[:, 2]])
        return values


CAMERAS: dict[str, CameraSpec] = {
    spec.name: spec
    for spec in (
        CameraSpec("stereo_centre", "stereo/centre", "stereo.timestamps", "gbrg", "stereo_narrow_left",
                   TOPIC_IMAGE, TOPIC_CAMERA_INFO, "stereo"),
        CameraSpec("mono_left", "mono_left", "mono_left.timestamps", "rggb", "mono_left",
                   "/mono_left/image", "/mono_left/camera_info", "mono_left"),
        CameraSpec("mono_right", "mono_right", "mono_right.timestamps", "rggb", "mono_right",
                   "/mono_right/image", "/mono_right/camera_info", "mono_right"),
        CameraSpec("mono_rear", "mono_rear", "mono_rear.timestamps", "rggb", "mono_rear",
                   "/mono_rear/image", "/mono_rear/camera_info", "mono_rear"),
    )
}

_LMS_FIELDS = ("x", "y", "z", "reflectance")
SCANS: dict[str, ScanSpec] = {
    spec.name: spec
    for spec in (
        ScanSpec("lms_front", "lms_front", "lms_front.timestamps", files.read_lms, _LMS_FIELDS, TOPIC_LMS_FRONT,
                 "lms_front"),
        ScanSpec("lms_rear", "lms_rear", "lms_rear.timestamps", files.read_lms, _LMS_FIELDS, "/lms_rear/points",
                 "lms_rear"),
        ScanSpec("ldmrs", "ldmrs", "ldmrs.timestamps", files.read_ldmrs, ("x", "y", "z"), "/ldmrs/points", "ldmrs"),
        ScanSpec("velodyne_left", "velodyne_left", "velodyne_left.timestamps", files.read_velodyne_bin,
                 ("x", "y", "z", "intensity"), "/velodyne_left/points", "velodyne_left", files.read_velodyne_png),
        ScanSpec("velodyne_right", "velodyne_right", "velodyne_right.timestamps", files.read_velodyne_bin,
                 ("x", "y", "z", "intensity"), "/velodyne_right/points", "velodyne_right", files.read_velodyne_png),
    )
}

INS = "ins"
INS_FILE = "gps/ins.csv"
INS_FIX_TOPIC = TOPIC_INS_FIX
INS_POSE_TOPIC = TOPIC_INS_POSE
TF_TOPIC = TOPIC_TF
TF_STATIC_TOPIC = TOPIC_TF_STATIC
WORLD = FRAME_WORLD  # UTM north-east-down
MAP = FRAME_MAP  # the drive's local metric frame: world axes, origin at the first INS fix (whole metres)
VEHICLE = "vehicle"

ALL_SENSORS: tuple[str, ...] = (*CAMERAS, *SCANS, INS)


def spec_of(name: str) -> CameraSpec | ScanSpec:
    """The camera or LiDAR called ``name`` (the INS has no spec: one file, ``INS_FILE``)."""
    return CAMERAS.get(name) or SCANS[name]


def frame_of_extrinsics(stem: str) -> str:
    """Frame id of ``extrinsics/<stem>.txt`` (``stereo`` is the centre camera's body)."""
    return "stereo_centre" if stem == "stereo" else stem
