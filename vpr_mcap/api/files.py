"""``vpr-mcap verify``: one pair of frames from files, for people who try a pair before they write code.

A frame is an image file (PNG, JPEG: whatever OpenCV decodes) with its intrinsics and, optionally, its points
(``.npy`` (N, 3), optical frame, metres) or depth image (``.png`` 16-bit millimetres, as ROS depth cameras write
them, or ``.npy`` float metres); or a drive's frame, ``DRIVE.mcap@LOG_TIME_NS``. Each file's problem is an
:class:`~vpr_mcap.errors.InputError` naming the file (a frame's own a :class:`~vpr_mcap.errors.FrameError`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from vpr_mcap.api.frame import Frame
from vpr_mcap.api.verifier import Verdict, Verifier, VerifyConfig
from vpr_mcap.errors import FrameError, InputError
from vpr_mcap.io.inputs import is_regular_file, read_input, read_input_text
from vpr_mcap.io.sync import SyncConfig

__all__ = ["FrameFiles", "read_frame", "verify_files"]

_DRIVE_FRAME = re.compile(r"^(?P<path>.+)@(?P<time>\d+)$")


@dataclass
class FrameFiles:
    """What names one frame on the command line: an image file or ``DRIVE.mcap@LOG_TIME_NS``, and for an image its
    intrinsics (``fx,fy,cx,cy`` or a file), points or depth file, and bonnet rows."""

    frame: str
    K: str | None = None
    points: Path | None = None
    depth: Path | None = None
    bonnet_rows: int = 0


def _decoded(path: Path, flags: int) -> np.ndarray:
    """An image file decoded by OpenCV (a FrameError naming it when it does not decode)."""
    data = read_input(path, "image file").data
    try:
        image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    except cv2.error:
        image = None
    if image is None or image.size == 0:
        raise FrameError(path, f"not an image OpenCV can decode ({len(data)} bytes)")
    return image


def read_intrinsics(text: str) -> np.ndarray:
    """K from ``fx,fy,cx,cy``, or from a file: ``.npy`` (3, 3), or text holding 4 (fx fy cx cy) or 9 numbers."""
    path = Path(text)
    if path.suffix.lower() == ".npy":
        values, where = _npy(path, "K"), str(path)
    else:
        source = read_input_text(path, "intrinsics file") if is_regular_file(path) else text
        where = str(path) if is_regular_file(path) else "--K"
        try:
            values = np.array([float(v) for v in re.split(r"[\s,]+", source.strip()) if v], dtype=np.float64)
        except ValueError:
            raise InputError(where, f"expected fx,fy,cx,cy or a file holding K, not {source.strip()[:60]!r}") from None
    values = np.asarray(values, dtype=np.float64)
    if values.size == 4:
        fx, fy, cx, cy = values.ravel()
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if values.size == 9:
        return values.reshape(3, 3)
    raise InputError(where, f"K needs 4 numbers (fx, fy, cx, cy) or 9 (3x3), not {values.size}")


def _npy(path: Path, what: str) -> np.ndarray:
    """A numpy ``.npy`` array (never a pickle); an InputError naming the file otherwise."""
    import io

    data = read_input(path, f"{what} file").data
    try:
        return np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise FrameError(path, f"not a numpy .npy array ({exc})") from None


def read_depth(path: Path) -> np.ndarray:
    """A depth image in metres: ``.npy`` float metres, or a 16-bit PNG of millimetres (0: no depth)."""
    if path.suffix.lower() == ".npy":
        return _npy(path, "depth")
    image = _decoded(path, cv2.IMREAD_UNCHANGED)
    if image.ndim != 2 or image.dtype != np.uint16:
        raise FrameError(path, f"a depth PNG must be one 16-bit channel of millimetres, not {image.shape} "
                               f"{image.dtype} (or give a .npy of metres)")
    return image.astype(np.float64) / 1000.0


def _is_log(path: str) -> bool:
    """An MCAP file, or a folder (a rosbag2 bag: the source layer says what is wrong with one that is not)."""
    return is_regular_file(path) or Path(path).is_dir()


def read_frame(files: FrameFiles, sync: SyncConfig | None = None, topics: dict[str, str] | None = None) -> Frame:
    """The frame ``files`` names (a drive's: its submap built with ``sync``, as annotate builds it, its roles'
    topics ``topics`` where it has several)."""
    drive = _DRIVE_FRAME.match(files.frame)
    if drive is not None and _is_log(drive["path"]) and not is_regular_file(files.frame):
        given = [flag for flag, value in (("--K", files.K), ("points", files.points), ("depth", files.depth))
                 if value is not None]
        if given:
            raise InputError(files.frame, f"a drive's frame has its own calibration and LiDAR; {', '.join(given)} "
                                          "apply to image files")
        return Frame.from_mcap(drive["path"], int(drive["time"]), sync, topics=topics)
    path = Path(files.frame)
    if files.K is None:
        raise InputError(path, "an image file needs its intrinsics: --K fx,fy,cx,cy (or a file); a drive's frame is "
                               "DRIVE.mcap@LOG_TIME_NS")
    image = cv2.cvtColor(_decoded(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    points = None
    if files.points is not None:
        if files.points.suffix.lower() != ".npy":
            raise InputError(files.points, "points must be a numpy .npy file of (N, 3) metres in the optical frame")
        points = _npy(files.points, "points")
    depth = read_depth(files.depth) if files.depth is not None else None
    try:
        return Frame(image, read_intrinsics(files.K), points=points, depth=depth, id=str(path),
                     bonnet_rows=files.bonnet_rows)
    except FrameError as exc:  # named by the file the user gave
        raise FrameError(path, exc.message) from None


def verify_files(query: FrameFiles, reference: FrameFiles, model: str | Path, method: str | None = None,
                 config: VerifyConfig | None = None) -> Verdict:
    """The verdict on two frames named on the command line, by the model (a JSON or a folder: ``method``); both
    frames are read and checked before the networks load."""
    config = config or VerifyConfig()
    frames = read_frame(query, config.sync, config.topics), read_frame(reference, config.sync, config.topics)
    return Verifier.load(model, method, config=config).verify(*frames)
