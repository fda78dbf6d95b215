"""Readers for the files of one Oxford RobotCar traversal; each raises ``InputError(path, what, line)``.

Formats: ``docs/robotcar-format.md`` of the project spec. Timestamps are UNIX microseconds. Every file is read
through :mod:`vpr_mcap.io.inputs` (recorded as an input of the run, so no output replaces it; bounded: a text
line, a scan, an image file has a size limit) and every image through :func:`vpr_mcap.io.codecs.decode_pixels`
(its declared size checked before it is decoded).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, TypeVar

import cv2
import numpy as np

from vpr_mcap.errors import InputError, UnusableMessage
from vpr_mcap.geometry.se3 import pose_from_xyzrpy
from vpr_mcap.io.codecs import decode_pixels
from vpr_mcap.io.inputs import MiB, input_lines, read_file

INS_HEADER = (
    "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
    "velocity_north,velocity_east,velocity_down,roll,pitch,yaw"
)
INS_GOOD = "INS_SOLUTION_GOOD"

# OpenCV names a Bayer code by the second row's 2nd and 3rd pixels, so GBRG data needs "GR"
# (checked on a synthetic mosaic in tests/test_robotcar_files.py).
BAYER_TO_RGB = {"gbrg": cv2.COLOR_BayerGR2RGB, "rggb": cv2.COLOR_BayerBG2RGB}
BAYER_TO_BGR = {"gbrg": cv2.COLOR_BayerGR2BGR, "rggb": cv2.COLOR_BayerBG2BGR}
IMAGE_FILE_LIMIT = 64 * MiB  # a 1280x960 Bayer PNG is about 1 MB
SCAN_FILE_LIMIT = 64 * MiB  # an HDL-32E .bin of a full turn is about 2 MB
TEXT_FILE_LIMIT = 1 * MiB  # an extrinsics or camera-model file: a few lines

class _Timed(Protocol):
    @property
    def timestamp_us(self) -> int: ...


Record = TypeVar("Record", bound=_Timed)  # a parsed line with ``timestamp_us``: a Stamp or an InsRow


@dataclass(frozen=True)
class Stamp:
    """One line of a ``.timestamps`` file."""

    timestamp_us: int
    chunk: int | None
    line: int


def _parsed_in_order(
    path: Path, lines: Iterable[tuple[int, str]], parse: Callable[[Path, str, int], Record]
) -> Iterator[Record | InputError]:
    """``parse(path, text, line)`` of each non-empty numbered line; a line it rejects, or whose
    ``timestamp_us`` is not after the last accepted one, is yielded as an error instead."""
    last: int | None = None
    for number, text in lines:
        if not text.strip():
            continue
        try:
            record = parse(path, text, number)
        except InputError as exc:
            yield exc
            continue
        if last is not None and record.timestamp_us <= last:
            yield InputError(path, f"timestamp {record.timestamp_us} out of order (not after {last})", number)
            continue
        last = record.timestamp_us
        yield record


def _shown(text: str, limit: int = 80) -> str:
    """``text`` quoted for a message, cut to ``limit`` characters."""
    text = text.strip()
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _parse_stamp(path: Path, text: str, number: int) -> Stamp:
    parts = text.split()
    try:
        return Stamp(int(parts[0]), int(parts[1]) if len(parts) > 1 else None, number)
    except ValueError:
        raise InputError(path, f"expected '<timestamp> <chunk>', got {_shown(text)}", number) from None


def read_timestamps(path: Path) -> Iterator[Stamp | InputError]:
    """Stamps of a ``.timestamps`` file in order; a bad or out-of-order line is yielded as an error.

    Yielding (not raising) lets the caller decide to stop or skip; an accepted stamp is always later
    than the previous accepted one.
    """
    if not path.is_file():
        raise InputError(path, "missing timestamps file")
    yield from _parsed_in_order(path, input_lines(path, "timestamps file"), _parse_stamp)


def read_bayer_png(path: Path, pattern: str, bgr: bool = False) -> np.ndarray:
    """HxWx3 uint8 RGB (or OpenCV BGR) of a single-channel Bayer PNG (``pattern`` ``gbrg`` or ``rggb``)."""
    if not path.is_file():
        raise InputError(path, "missing image file")
    raw = read_image(path)
    if raw.ndim != 2 or raw.dtype != np.uint8:
        raise InputError(path, f"expected a single-channel 8-bit Bayer image, got shape {raw.shape} {raw.dtype}")
    return cv2.cvtColor(raw, (BAYER_TO_BGR if bgr else BAYER_TO_RGB)[pattern])


def read_image(path: Path) -> np.ndarray:
    """The pixels of an image file as stored (OpenCV's IMREAD_UNCHANGED), its declared size checked first."""
    try:
        return decode_pixels(read_file(path, "image file", IMAGE_FILE_LIMIT), "PNG image")
    except UnusableMessage as exc:
        raise InputError(path, str(exc)) from None


def read_float_records(path: Path, dtype: str, fields: int, layout: str = "rows") -> np.ndarray:
    """(N, fields) float64 of a binary scan: ``rows`` = N records of ``fields`` values, ``planes`` = (fields, N)."""
    if not path.is_file():
        raise InputError(path, "missing scan file")
    data = read_file(path, "scan file", SCAN_FILE_LIMIT)
    record = np.dtype(dtype).itemsize * fields
    if len(data) % record:
        raise InputError(path, f"size {len(data)} bytes is not a multiple of the {record}-byte record")
    values = np.frombuffer(data, dtype=dtype)
    shaped = values.reshape(-1, fields) if layout == "rows" else values.reshape(fields, -1).T
    return shaped.astype(np.float64)


def read_lms(path: Path) -> np.ndarray:
    """(N, 3) ``x, y, reflectance`` of an LMS-151 scan (float64 triplets)."""
    return read_float_records(path, "<f8", 3)


def read_ldmrs(path: Path) -> np.ndarray:
    """(N, 3) ``x, y, z`` of an LD-MRS scan (float64 triplets)."""
    return read_float_records(path, "<f8", 3)


def read_velodyne_bin(path: Path) -> np.ndarray:
    """(N, 4) ``x, y, z, intensity`` of a Velodyne ``.bin`` (float32, shape (4, N) row-major)."""
    return read_float_records(path, "<f4", 4, layout="planes")


# Velodyne HDL-32E raw scans (Oxford Radar RobotCar ``velodyne_left/right/<t>.png``): an 8-bit grey PNG of
# 32 + 64 + 2 + 8 rows by one column per azimuth. Rows 0-31: intensity per laser (0 = none); rows 32-95:
# the 32 ranges, laser k as a little-endian uint16 in rows 32 + 2k (low byte) and 33 + 2k (high byte),
# in 2 mm steps; rows 96-97: the azimuth, uint16 in hundredths of a degree; rows 98-105: an int64 time per
# column (us). Ranges up to 1 m are invalid. Values from the dataset's published description (its SDK's
# velodyne.py), checked by hand-built scans in tests/test_robotcar_files.py.
HDL32E_ELEVATIONS_RAD = np.array([
    -0.1862, -0.1628, -0.1396, -0.1164, -0.0930, -0.0698, -0.0466, -0.0232, 0.0, 0.0232, 0.0466, 0.0698,
    0.0930, 0.1164, 0.1396, 0.1628, 0.1862, 0.2094, 0.2327, 0.2560, 0.2793, 0.3025, 0.3259, 0.3491,
    0.3723, 0.3957, 0.4189, 0.4421, 0.4655, 0.4887, 0.5119, 0.5353,
])  # per laser row; positive looks down (the sensor frame is z-down, like the vehicle's)
HDL32E_LASERS = 32
HDL32E_ROWS = HDL32E_LASERS + 2 * HDL32E_LASERS + 2 + 8
HDL32E_RANGE_STEP_M = 0.002
HDL32E_MIN_RANGE_M = 1.0
HDL32E_BASE_TO_FIRE_M = 0.090805  # the beams leave this far above the sensor frame's origin


@dataclass(frozen=True)
class VelodyneScan:
    """One raw HDL-32E scan: (32, N) ranges in metres (0 = none), (32, N) uint8 intensities, (N,) azimuths in
    radians and (N,) int64 column times (us)."""

    ranges_m: np.ndarray
    intensities: np.ndarray
    azimuths_rad: np.ndarray
    times_us: np.ndarray


def _little_endian(rows: np.ndarray, dtype: str) -> np.ndarray:
    """Per column, the column's bytes (top row first) as little-endian values of ``dtype``: (k, N) uint8
    rows -> (k / itemsize, N)."""
    return np.ascontiguousarray(rows.T).view(np.dtype(dtype)).T


def read_velodyne_raw(path: Path) -> VelodyneScan:
    """The rows of a raw HDL-32E PNG, decoded (layout above)."""
    if not path.is_file():
        raise InputError(path, "missing scan file")
    image = read_image(path)
    if image.ndim != 2 or image.dtype != np.uint8 or image.shape[0] != HDL32E_ROWS:
        raise InputError(path, f"expected an 8-bit grey {HDL32E_ROWS}-row raw Velodyne scan, "
                               f"got {image.shape} {image.dtype}")
    n = HDL32E_LASERS
    return VelodyneScan(
        ranges_m=_little_endian(image[n : 3 * n], "<u2") * HDL32E_RANGE_STEP_M,
        intensities=image[:n],
        azimuths_rad=np.deg2rad(_little_endian(image[3 * n : 3 * n + 2], "<u2")[0] / 100.0),
        times_us=_little_endian(image[3 * n + 2 :], "<i8")[0],
    )


def hdl32e_directions(azimuths_rad: np.ndarray) -> np.ndarray:
    """(32, N, 3) unit beam directions in the sensor frame: azimuth a, elevation e ->
    (sin a cos e, -cos a cos e, sin e)."""
    a = np.asarray(azimuths_rad, dtype=float)[None, :]
    e = HDL32E_ELEVATIONS_RAD[:, None]
    return np.stack(np.broadcast_arrays(np.sin(a) * np.cos(e), -np.cos(a) * np.cos(e), np.sin(e)), axis=-1)


def hdl32e_origin() -> np.ndarray:
    """Where the beams start in the sensor frame (z-down: above the origin)."""
    return np.array([0.0, 0.0, -HDL32E_BASE_TO_FIRE_M])


def read_velodyne_png(path: Path) -> np.ndarray:
    """(N, 4) ``x, y, z, intensity`` of a raw HDL-32E PNG in the sensor frame; ranges <= 1 m dropped."""
    scan = read_velodyne_raw(path)
    points = hdl32e_directions(scan.azimuths_rad) * scan.ranges_m[..., None] + hdl32e_origin()
    valid = scan.ranges_m > HDL32E_MIN_RANGE_M
    return np.column_stack([points[valid], scan.intensities[valid].astype(np.float64)])


@dataclass(frozen=True)
class InsRow:
    """One ``gps/ins.csv`` row: the fix and the INS pose ``T_world_ins`` (UTM north-east-down)."""

    timestamp_us: int
    status: str
    latitude: float
    longitude: float
    altitude: float
    T_world_ins: np.ndarray
    line: int

    @property
    def good(self) -> bool:
        return self.status == INS_GOOD


def _parse_ins_row(path: Path, text: str, number: int) -> InsRow:
    cols = text.strip().split(",")
    if len(cols) != 15:
        raise InputError(path, f"expected 15 columns, got {len(cols)}", number)
    try:
        ts = int(cols[0])
        lat, lon, alt, north, east, down = (float(v) for v in cols[2:8])
        roll, pitch, yaw = (float(v) for v in cols[12:15])
    except ValueError as exc:
        raise InputError(path, f"bad number ({exc})", number) from None
    values = np.array([lat, lon, alt, north, east, down, roll, pitch, yaw])
    if not np.isfinite(values).all():
        raise InputError(path, "non-finite value", number)
    return InsRow(ts, cols[1], lat, lon, alt, pose_from_xyzrpy(north, east, down, roll, pitch, yaw), number)


def read_ins(path: Path) -> Iterator[InsRow | InputError]:
    """Rows of ``gps/ins.csv`` in order, streaming; a malformed or out-of-order row is yielded as an error."""
    if not path.is_file():
        raise InputError(path, "missing INS file")
    lines = input_lines(path, "INS file")
    _, header = next(lines, (1, ""))
    if header.strip() != INS_HEADER:
        raise InputError(path, f"unexpected header {header.strip()[:60]!r}; expected {INS_HEADER[:40]}...", 1)
    yield from _parsed_in_order(path, lines, _parse_ins_row)


def count_lines(path: Path) -> int:
    """Number of newline-terminated lines (for progress totals), read in blocks."""
    with open(path, "rb") as handle:
        return sum(block.count(b"\n") for block in iter(lambda: handle.read(1 << 20), b""))


def _read_numbers(path: Path, count: int) -> list[list[float]]:
    """Whitespace-separated numbers, one list per non-empty line; ``count`` lines expected."""
    if not path.is_file():
        raise InputError(path, "missing file")
    rows = []
    text_of_file = read_file(path, "text file", TEXT_FILE_LIMIT).decode("utf-8", "replace")
    for number, text in enumerate(text_of_file.splitlines(), start=1):
        if text.strip():
            try:
                rows.append([float(v) for v in text.replace(",", " ").split()])
            except ValueError:
                raise InputError(path, f"expected numbers, got {_shown(text)}", number) from None
    if len(rows) < count:
        raise InputError(path, f"expected {count} lines of numbers, got {len(rows)}")
    return rows


def read_extrinsics(path: Path) -> np.ndarray:
    """4x4 sensor pose in the vehicle frame from an ``x y z roll pitch yaw`` line."""
    row = _read_numbers(path, 1)[0]
    if len(row) != 6:
        raise InputError(path, f"expected 'x y z roll pitch yaw', got {len(row)} numbers", 1)
    return pose_from_xyzrpy(*row)


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics, ``G_camera_image``, and the optional undistortion LUT of a camera."""

    K: np.ndarray
    G_camera_image: np.ndarray
    lut_path: Path | None


def read_camera_model(models_dir: Path, name: str) -> CameraModel:
    """``models/<name>.txt`` (``fx fy cx cy`` then the 4x4 ``G_camera_image``) and its LUT, if any."""
    path = models_dir / f"{name}.txt"
    rows = _read_numbers(path, 5)
    if len(rows[0]) != 4 or any(len(r) != 4 for r in rows[1:5]):
        raise InputError(path, "expected 'fx fy cx cy' and a 4x4 G_camera_image")
    fx, fy, cx, cy = rows[0]
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    lut = models_dir / f"{name}_distortion_lut.bin"
    return CameraModel(K, np.array(rows[1:5]), lut if lut.is_file() else None)


def read_undistort_maps(path: Path, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps of a distortion LUT (float64 (2, H*W): where to sample the distorted image)."""
    expected = 2 * width * height * 8
    size = path.stat().st_size if path.is_file() else 0
    if size != expected:
        raise InputError(path, f"size {size} bytes does not match a {width}x{height} LUT ({expected})")
    data = read_file(path, "distortion LUT", expected)
    if len(data) != expected:  # it changed since
        raise InputError(path, f"size {len(data)} bytes does not match a {width}x{height} LUT ({expected})")
    lut = np.frombuffer(data, dtype="<f8").reshape(2, height, width)
    return lut[0].astype(np.float32), lut[1].astype(np.float32)


def undistort(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Resample with the LUT maps, bilinear; pixels sampled outside the image become black."""
    return cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
