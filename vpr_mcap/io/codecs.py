"""Foxglove messages <-> numpy: the one place that knows how arrays are packed into messages.

Every stage builds and reads messages through these functions, so an image, a point cloud or a pose
means the same thing in the converter, the annotator and the viewer.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import re
import sys
import tempfile
import threading
import warnings
import zlib
from collections.abc import Iterator, Sequence

import cv2
import numpy as np
from PIL import Image

from vpr_mcap.errors import UnusableMessage
from vpr_mcap.geometry.se3 import quaternion_from_rotation, rotation_from_quaternion
from vpr_mcap.messages import (
    CameraCalibration,
    CompressedImage,
    FrameTransform,
    LocationFix,
    PackedElementField,
    PointCloud,
    Pose,
    PoseInFrame,
)

JPEG_QUALITY = 90
FIX_GOOD_RGBA = (0.2, 0.8, 0.2, 1.0)  # LocationFix colours by fix quality
FIX_DEGRADED_RGBA = (1.0, 0.55, 0.0, 1.0)
PNG_COMPRESSION = 1  # zlib level: fast; the files are lossless either way, and chunks are zstd'd on top
# pixels an image may declare (8192 x 8192, 200 MB as RGB): its header is read first, so a small file claiming a huge
# image (a 934 KB PNG of 31000 x 31000) is refused before anything is decoded, whatever memory is free
MAX_IMAGE_PIXELS = 1 << 26
# Pillow's own warning for an image above its limit (89 megapixels, more than ours): such an image is refused here
warnings.filterwarnings("ignore", category=Image.DecompressionBombWarning)
log = logging.getLogger(__name__)

_NUMPY_OF_FIELD_TYPE = {
    PackedElementField.UINT8: "u1",
    PackedElementField.INT8: "i1",
    PackedElementField.UINT16: "<u2",
    PackedElementField.INT16: "<i2",
    PackedElementField.UINT32: "<u4",
    PackedElementField.INT32: "<i4",
    PackedElementField.FLOAT32: "<f4",
    PackedElementField.FLOAT64: "<f8",
}


# ------------------------------------------------------------------------------------------ images


def encode_image(
    rgb: np.ndarray,
    timestamp_ns: int,
    frame_id: str,
    lossless: bool,
    jpeg_quality: int = JPEG_QUALITY,
    bgr: bool = False,
) -> CompressedImage:
    """Compress an HxWx3 uint8 RGB image: ``png`` when ``lossless``, else ``jpeg``.

    ``bgr``: the pixels are already in OpenCV's BGR order (saves a copy on the converter's hot path).
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected HxWx3 uint8 RGB, got {rgb.shape} {rgb.dtype}")
    bgr_pixels = rgb if bgr else cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if lossless:
        ok, buf = cv2.imencode(".png", bgr_pixels, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    else:
        ok, buf = cv2.imencode(".jpg", bgr_pixels, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    if not ok:
        raise ValueError("OpenCV could not encode the image")
    msg = CompressedImage(frame_id=frame_id, data=buf.tobytes(), format="png" if lossless else "jpeg")
    msg.timestamp.FromNanoseconds(int(timestamp_ns))
    return msg


def decode_image(msg: CompressedImage) -> np.ndarray:
    """HxWx3 uint8 RGB pixels of a ``CompressedImage`` (any format OpenCV reads); an
    :class:`~vpr_mcap.errors.UnusableMessage` when its data is empty, declares more than :data:`MAX_IMAGE_PIXELS`
    or does not decode (:func:`decode_compressed`)."""
    return decode_compressed(msg.data, msg.format)


def decode_compressed(data: bytes, format: str) -> np.ndarray:
    """HxWx3 uint8 RGB pixels of compressed image bytes (any format OpenCV reads; ``format`` only names it in the
    error): the one decoder of every compressed image, whatever message it came in. An
    :class:`~vpr_mcap.errors.UnusableMessage` when the data is empty, declares more than :data:`MAX_IMAGE_PIXELS`
    or does not decode (:func:`decode_pixels`)."""
    if not data:
        raise UnusableMessage(f"empty {format!r} image (0 bytes)")
    return decode_pixels(bytes(data), f"{format!r} image", color=True)


def declared_size(data: bytes, what: str = "image") -> tuple[int, int, Image.Image]:
    """``(width, height, header)`` an encoded image declares, read from its header without decoding it (Pillow
    opens lazily); an :class:`~vpr_mcap.errors.UnusableMessage` when it has no header Pillow reads, or declares
    more than :data:`MAX_IMAGE_PIXELS`."""
    try:
        header = Image.open(io.BytesIO(data))
    except Image.DecompressionBombError as exc:  # beyond Pillow's own limit (twice its 89 megapixels), above ours
        count = re.search(r"\((\d+) pixels\)", str(exc))  # Pillow names the count, not the sides
        pixels = f"{int(count.group(1)):,} pixels" if count else "more pixels than Pillow opens"
        raise UnusableMessage(f"{what} declares {pixels}, more than the {MAX_IMAGE_PIXELS:,} an image may have: not "
                              "decoded") from None
    except Exception as exc:  # UnidentifiedImageError, and whatever a damaged header makes a plugin raise
        raise UnusableMessage(f"cannot decode {what} of {len(data)} bytes (no image header can be read: "
                              f"{type(exc).__name__})") from None
    width, height = header.size
    if width * height > MAX_IMAGE_PIXELS:
        raise UnusableMessage(f"{what} declares {width}x{height} px ({width * height:,} pixels), more than the "
                              f"{MAX_IMAGE_PIXELS:,} an image may have: not decoded")
    return width, height, header


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# PNG modes Pillow decodes to exactly the pixels OpenCV gives (checked per mode in tests/test_hostile_round3.py)
_EXACT_PNG_MODES = {"1", "L", "LA", "P", "RGB", "RGBA"}


def decode_pixels(data: bytes, what: str = "image", color: bool = False) -> np.ndarray:
    """The pixels of an encoded image: RGB (``color``: HxWx3, as OpenCV's ``IMREAD_COLOR`` reads any image), else
    as stored (OpenCV's ``IMREAD_UNCHANGED``, as BGR). Its declared size is checked first (:func:`declared_size`);
    a PNG is checked chunk by chunk (every CRC) and decoded by Pillow, which prints nothing; any other format by
    OpenCV, whose image libraries may print to the process's stderr: what they say goes into the error of an image
    that does not decode, and with -v into a line for one that does (:func:`_library_messages`), never raw."""
    if data.startswith(PNG_SIGNATURE):  # its chunks checked first: Pillow would refuse a bad CRC less precisely
        _check_png_chunks(data, what)
    _, _, header = declared_size(data, what)
    if header.format == "PNG" and header.mode in _EXACT_PNG_MODES:
        try:
            image = header.convert("RGB") if color else header
            pixels = np.asarray(image)
        except Exception as exc:  # a damaged stream behind sound CRCs (zlib, truncation)
            raise UnusableMessage(f"cannot decode {what} of {len(data)} bytes ({type(exc).__name__}: {exc})") from None
        return pixels if color else (cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR) if pixels.ndim == 3 and
                                     pixels.shape[2] == 3 else pixels)
    flags = cv2.IMREAD_COLOR if color else cv2.IMREAD_UNCHANGED
    with _library_messages(header.format) as said:
        try:
            decoded = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
        except cv2.error:  # some truncations trip an assertion inside the decoder instead of returning None
            decoded = None
    if decoded is None or decoded.size == 0:
        told = f" ({'; '.join(said)})" if said else ""
        raise UnusableMessage(f"cannot decode {what} of {len(data)} bytes{told}")
    if said:
        log.info("%s of %d bytes decoded; its decoder said: %s", what, len(data), "; ".join(said))
    return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB) if color else decoded


def _check_png_chunks(data: bytes, what: str) -> None:
    """Every chunk of a PNG up to IEND within the data and its CRC right (libpng would warn of a bad ancillary one
    on stderr, or fail): else an :class:`~vpr_mcap.errors.UnusableMessage` naming the chunk."""
    at = len(PNG_SIGNATURE)
    while at + 12 <= len(data):
        length = int.from_bytes(data[at:at + 4], "big")
        kind = data[at + 4:at + 8]
        end = at + 12 + length
        if end > len(data):
            raise UnusableMessage(f"damaged {what}: its {kind.decode('latin-1')!r} chunk at byte {at} runs past the "
                                  f"end of the {len(data)} bytes")
        if zlib.crc32(data[at + 4:end - 4]) != int.from_bytes(data[end - 4:end], "big"):
            raise UnusableMessage(f"damaged {what}: CRC error in its {kind.decode('latin-1')!r} chunk at byte {at}")
        if kind == b"IEND":
            return
        at = end
    raise UnusableMessage(f"damaged {what}: it ends after {len(data)} bytes without its IEND chunk")


# what libpng and libjpeg print on stderr (their default handlers): everything else captured is put back
_LIBRARY_LINE = re.compile(r"libpng|libjpeg|JPEG|JFIF|Huffman|marker|Premature end|Bogus|Invalid SOS|Corrupt")
_capture_lock = threading.Lock()
_prints: dict[str, bool] = {}  # image format -> whether this build's decoder prints on a damaged image


@contextlib.contextmanager
def _library_messages(image_format: str | None) -> Iterator[list[str]]:
    """Yield a list that, after the block, holds what the image libraries printed on the process's stderr
    (file descriptor 2) during it. Only one thread at a time can redirect it, so decodes through here take turns:
    a format whose decoder in this OpenCV build prints nothing (JPEG in OpenCV 5, found out once by decoding a
    damaged one) runs without the redirect, in parallel."""
    said: list[str] = []
    if not _decoder_prints(image_format or ""):
        yield said
        return
    with _capture_lock, tempfile.TemporaryFile() as capture:
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            os.dup2(capture.fileno(), 2)
            try:
                yield said
            finally:
                os.dup2(saved, 2)
            capture.seek(0)
            printed = capture.read().decode("utf-8", "replace").splitlines()
            said += [line.strip() for line in printed if _LIBRARY_LINE.search(line)]
            others = "".join(f"{line}\n" for line in printed if line.strip() and not _LIBRARY_LINE.search(line))
            if others:  # another thread's lines, written while the redirect was on
                os.write(saved, others.encode())
        finally:
            os.close(saved)


def _decoder_prints(image_format: str) -> bool:
    """Whether OpenCV's decoder of ``image_format`` prints on stderr when an image is damaged (found out for
    JPEG once per process; any other format is assumed to)."""
    if image_format != "JPEG":
        return True
    if image_format not in _prints:
        probe = cv2.imencode(".jpg", np.zeros((16, 16, 3), np.uint8))[1].tobytes()
        damaged = probe[:-2] + b"\x00\x00\x00" + probe[-2:]  # extraneous bytes before the end marker
        _prints[image_format] = True  # while finding out: through the redirect
        with _library_messages(image_format) as said:
            cv2.imdecode(np.frombuffer(damaged, dtype=np.uint8), cv2.IMREAD_COLOR)
        _prints[image_format] = bool(said)
    return _prints[image_format]


# ------------------------------------------------------------------------------------ point clouds


def pointcloud_from_array(
    points: np.ndarray, field_names: Sequence[str], timestamp_ns: int, frame_id: str
) -> PointCloud:
    """Pack (N, k) values as a ``PointCloud`` of k float32 fields, in ``frame_id`` (identity pose, both parts
    written: a viewer reading an absent position as null, as Rerun's MCAP importer does, then has zeros)."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != len(field_names):
        raise ValueError(f"points shape {points.shape} does not match fields {list(field_names)}")
    msg = PointCloud(frame_id=frame_id, point_stride=4 * len(field_names))
    msg.timestamp.FromNanoseconds(int(timestamp_ns))
    msg.pose.position.SetInParent()
    msg.pose.orientation.w = 1.0
    for i, name in enumerate(field_names):
        msg.fields.add(name=name, offset=4 * i, type=PackedElementField.FLOAT32)
    msg.data = np.ascontiguousarray(points, dtype="<f4").tobytes()
    return msg


def pointcloud_dtype(msg: PointCloud) -> np.dtype:
    """The numpy record type of one point of ``msg``; an :class:`~vpr_mcap.errors.UnusableMessage` when its
    fields, their types or offsets, the point stride and the data length do not fit together."""
    names = [f.name for f in msg.fields]
    if not names:
        raise UnusableMessage("point cloud has no fields")
    if len(set(names)) != len(names):
        raise UnusableMessage(f"point cloud fields repeat a name ({', '.join(names)})")
    unknown = [f"{f.name} (type {f.type})" for f in msg.fields if f.type not in _NUMPY_OF_FIELD_TYPE]
    if unknown:
        raise UnusableMessage(f"point cloud field of unknown numeric type: {', '.join(unknown)}")
    formats = [np.dtype(_NUMPY_OF_FIELD_TYPE[f.type]) for f in msg.fields]
    end = max(f.offset + fmt.itemsize for f, fmt in zip(msg.fields, formats, strict=True))
    if msg.point_stride < end:
        raise UnusableMessage(f"point_stride {msg.point_stride} is shorter than its fields, which end at byte {end} "
                              f"({', '.join(f'{f.name}@{f.offset}' for f in msg.fields)})")
    if len(msg.data) % msg.point_stride:
        raise UnusableMessage(f"point cloud data of {len(msg.data)} bytes is not a multiple of point_stride "
                              f"{msg.point_stride}")
    try:
        return np.dtype({"names": names, "formats": formats, "offsets": [f.offset for f in msg.fields],
                         "itemsize": msg.point_stride})
    except ValueError as exc:  # e.g. overlapping fields of object type; numeric ones may overlap
        raise UnusableMessage(f"point cloud fields do not fit point_stride {msg.point_stride}: {exc}") from None


def array_from_pointcloud(msg: PointCloud) -> tuple[np.ndarray, list[str]]:
    """(N, k) float32 values and the field names of a ``PointCloud`` (any numeric field types); an
    :class:`~vpr_mcap.errors.UnusableMessage` when its layout does not fit together (:func:`pointcloud_dtype`)."""
    dtype = pointcloud_dtype(msg)
    names = list(dtype.names or ())
    records = np.frombuffer(msg.data, dtype=dtype)
    out = np.empty((len(records), len(names)), dtype=np.float32)
    for i, name in enumerate(names):
        out[:, i] = records[name]
    return out, names


# ------------------------------------------------------------------------------------------- poses


def pose_to_msg(T: np.ndarray) -> Pose:
    """``Pose`` (position + quaternion) of a 4x4 rigid transform."""
    msg = Pose()
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in T[:3, 3])
    q = quaternion_from_rotation(T[:3, :3])
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (float(v) for v in q)
    return msg


QUATERNION_MIN_NORM = 1e-6  # a quaternion this short holds no rotation (all zero: an unset orientation)


def rigid_transform(t, q) -> np.ndarray:
    """4x4 transform of a translation and a quaternion given as objects with ``x, y, z`` and ``x, y, z, w`` (a
    Foxglove ``Vector3``/``Point`` and ``Quaternion``, or a ROS ``geometry_msgs`` one); an
    :class:`~vpr_mcap.errors.UnusableMessage` for a non-finite value or a quaternion of (near) zero length."""
    translation, quaternion = np.array([t.x, t.y, t.z]), np.array([q.x, q.y, q.z, q.w])
    if not np.isfinite(translation).all():
        raise UnusableMessage(f"non-finite position ({', '.join(f'{v:g}' for v in translation)})")
    if not np.isfinite(quaternion).all():
        raise UnusableMessage(f"non-finite orientation (quaternion {', '.join(f'{v:g}' for v in quaternion)})")
    if np.linalg.norm(quaternion) < QUATERNION_MIN_NORM:
        raise UnusableMessage(f"orientation is no rotation (quaternion of length {np.linalg.norm(quaternion):g})")
    T = np.eye(4)
    T[:3, :3] = rotation_from_quaternion(quaternion)
    T[:3, 3] = translation
    return T



def pose_from_msg(msg: Pose) -> np.ndarray:
    """4x4 transform of a ``Pose`` (an :class:`~vpr_mcap.errors.UnusableMessage` when it holds none)."""
    return rigid_transform(msg.position, msg.orientation)


def pose_in_frame(T: np.ndarray, timestamp_ns: int, frame_id: str) -> PoseInFrame:
    """``PoseInFrame``: the pose ``T`` expressed in ``frame_id``."""
    msg = PoseInFrame(frame_id=frame_id, pose=pose_to_msg(T))
    msg.timestamp.FromNanoseconds(int(timestamp_ns))
    return msg


def frame_transform(T_parent_child: np.ndarray, timestamp_ns: int, parent: str, child: str) -> FrameTransform:
    """``FrameTransform`` placing ``child`` in ``parent`` (maps child points into parent)."""
    return frame_transform_from_pose(pose_to_msg(T_parent_child), timestamp_ns, parent, child)


def frame_transform_from_pose(pose: Pose, timestamp_ns: int, parent: str, child: str) -> FrameTransform:
    """``FrameTransform`` of a ``Pose`` of ``child`` in ``parent`` (no second quaternion computation)."""
    msg = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    msg.timestamp.FromNanoseconds(int(timestamp_ns))
    msg.translation.x, msg.translation.y, msg.translation.z = pose.position.x, pose.position.y, pose.position.z
    msg.rotation.CopyFrom(pose.orientation)
    return msg


def transform_from_msg(msg: FrameTransform) -> np.ndarray:
    """4x4 ``T_parent_child`` of a ``FrameTransform``."""
    return rigid_transform(msg.translation, msg.rotation)


def location_fix(
    latitude: float, longitude: float, altitude: float, timestamp_ns: int, frame_id: str, good: bool
) -> LocationFix:
    """``LocationFix``; covariance type UNKNOWN and an orange (not green) colour mark a degraded fix (``good``
    false). The colour is always written: viewers that map it to a non-nullable colour need it."""
    msg = LocationFix(frame_id=frame_id, latitude=latitude, longitude=longitude, altitude=altitude)
    msg.timestamp.FromNanoseconds(int(timestamp_ns))
    msg.position_covariance.extend([0.0] * 9)
    msg.position_covariance_type = LocationFix.APPROXIMATED if good else LocationFix.UNKNOWN
    msg.color.r, msg.color.g, msg.color.b, msg.color.a = FIX_GOOD_RGBA if good else FIX_DEGRADED_RGBA
    return msg


# ------------------------------------------------------------------------------------- calibration


def calibration_msg(K: np.ndarray, width: int, height: int, timestamp_ns: int, frame_id: str) -> CameraCalibration:
    """Pinhole ``CameraCalibration`` of an image as stored (no distortion: D all zero)."""
    K = np.asarray(K, dtype=float)
    P = np.zeros((3, 4))
    P[:, :3] = K
    msg = CameraCalibration(frame_id=frame_id, width=int(width), height=int(height), distortion_model="plumb_bob")
    msg.timestamp.FromNanoseconds(int(timestamp_ns))
    msg.D.extend([0.0] * 5)
    msg.K.extend(K.ravel().tolist())
    msg.R.extend(np.eye(3).ravel().tolist())
    msg.P.extend(P.ravel().tolist())
    return msg


def intrinsics_from_calibration(msg: CameraCalibration) -> tuple[np.ndarray, int, int]:
    """``(K 3x3, width, height)`` of a ``CameraCalibration``; a ``ValueError`` saying what is wrong when it
    cannot describe a pinhole camera: K not 9 values, a size of 0, a non-finite entry, a focal length or
    principal point that is not positive, or a last row other than ``0 0 1``."""
    return pinhole_intrinsics(msg.K, msg.width, msg.height, "CameraCalibration.K")


def pinhole_intrinsics(K_values: Sequence[float] | np.ndarray, width: int, height: int,
                       name: str = "K") -> tuple[np.ndarray, int, int]:
    """``(K 3x3, width, height)`` of a calibration's K (9 values, row-major, or a 3x3 array) and image size, whatever
    message it came in; a ``ValueError`` saying what is wrong when they cannot describe a pinhole camera (the rules
    of :func:`intrinsics_from_calibration`; ``name`` is what the message calls K)."""
    values = np.asarray(K_values, dtype=float).ravel()
    if len(values) != 9:
        raise ValueError(f"{name} has {len(values)} values, expected 9")
    K, width, height = values.reshape(3, 3), int(width), int(height)
    if width <= 0 or height <= 0:
        raise ValueError(f"calibration size is {width}x{height}: width and height must be positive")
    check_pinhole(K)
    return K, width, height


def check_pinhole(K: np.ndarray) -> None:
    """A ``ValueError`` saying what is wrong unless the 3x3 ``K`` describes a pinhole camera: finite, positive focal
    lengths and principal point, last row ``0 0 1``."""
    if not np.isfinite(K).all():
        raise ValueError(f"K has a non-finite value ({', '.join(f'{v:g}' for v in K.ravel())})")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if fx <= 0 or fy <= 0:
        raise ValueError(f"focal length fx={fx:g}, fy={fy:g} px: both must be positive")
    if cx <= 0 or cy <= 0:
        raise ValueError(f"principal point ({cx:g}, {cy:g}) px: both coordinates must be positive")
    if not np.allclose(K[2], (0.0, 0.0, 1.0)) or K[1, 0] != 0:
        raise ValueError(f"K's last row is ({', '.join(f'{v:g}' for v in K[2])}) and K[1,0] {K[1, 0]:g}: a pinhole "
                         "K is [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
