"""A camera frame as the verifier takes it: RGB pixels, pinhole intrinsics, and LiDAR points or a depth image.

Points and depth are in the camera's **optical frame** (OpenCV's and ROS's ``*_optical_frame``: x right, y down,
z forward, metres). Internally, as in ``annotate``, they are turned into the RobotCar camera frame (x forward, y
right, z down) with the fixed :data:`~vpr_mcap.geometry.projection.G_CAMERA_OPTICAL`, so the pose features a model
reads (Sum(Euler), Norm(t)) are computed exactly as ``annotate`` computes them. A frame read from a drive
(:meth:`Frame.from_mcap`) keeps the drive's own camera frame, its ``G_camera_image`` and its LiDAR submap as
``annotate`` builds them, so its numbers are ``annotate``'s for that frame.

Everything is checked when the frame is made: a bad image, K, point cloud or depth image is a
:class:`~vpr_mcap.errors.FrameError` with one line naming what is wrong, never a verdict made of part of it.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Collection
from pathlib import Path
from typing import Any

import numpy as np

from vpr_mcap.annotate.frames import Drive, check_image_fits, open_drive
from vpr_mcap.contract import MIN_IMAGE_SIDE_PX
from vpr_mcap.errors import FrameError, InputError, UnusableMessage
from vpr_mcap.geometry.projection import G_CAMERA_OPTICAL, Lens, backproject_depth
from vpr_mcap.geometry.se3 import invert, transform_points
from vpr_mcap.io.codecs import check_pinhole
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.sources.roles import Role
from vpr_mcap.io.sources.source import LogSource, open_source
from vpr_mcap.io.sync import CameraFrame, SyncConfig, iter_camera_frames

__all__ = ["Frame", "camera_frames_at"]


def _array(value: Any, what: str, where: str) -> np.ndarray:
    """``value`` as a numpy array (a FrameError naming ``what`` for anything numpy cannot hold as numbers)."""
    try:
        out = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise FrameError(where, f"{what} is not an array ({exc})") from None
    if out.dtype.kind not in "biuf":
        raise FrameError(where, f"{what} must hold numbers, not {out.dtype}")
    return out


def _image(value: Any, where: str) -> np.ndarray:
    image = _array(value, "image", where)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise FrameError(where, f"image must be (H, W, 3) uint8 RGB, not {image.shape} {image.dtype}")
    if min(image.shape[:2]) < MIN_IMAGE_SIDE_PX:
        raise FrameError(where, f"image is {image.shape[1]}x{image.shape[0]} px, smaller than the "
                                f"{MIN_IMAGE_SIDE_PX} px a side the extractors need")
    return np.ascontiguousarray(image)


def _intrinsics(value: Any, where: str) -> np.ndarray:
    K = _array(value, "K", where).astype(np.float64)
    if K.shape != (3, 3):
        raise FrameError(where, f"K must be 3x3, not {K.shape}")
    try:
        check_pinhole(K)
    except ValueError as exc:
        raise FrameError(where, str(exc)) from None
    return K


def _points(value: Any, where: str) -> np.ndarray:
    points = _array(value, "points", where)
    if points.ndim != 2 or points.shape[1] != 3:
        raise FrameError(where, f"points must be (N, 3) metres in the optical frame, not {points.shape}")
    points = points.astype(np.float64, copy=False)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise FrameError(where, f"points has {int(bad.sum())} of {len(points)} rows that are not finite (the "
                                f"first: row {int(np.flatnonzero(bad)[0])}); drop them")
    return points


def _depth(value: Any, size: tuple[int, int], where: str) -> np.ndarray:
    depth = _array(value, "depth", where).astype(np.float64, copy=False)
    if depth.shape != (size[1], size[0]):
        raise FrameError(where, f"depth must be (H, W) = ({size[1]}, {size[0]}) as the image, not {depth.shape}")
    if np.isinf(depth).any() or (depth < 0).any():
        raise FrameError(where, "depth has infinite or negative values (metres along z; 0 or NaN: no depth)")
    return depth


class Frame:
    """One camera image with its intrinsics and, optionally, 3-D points (what matched ICP aligns).

    ``image`` (H, W, 3) uint8 RGB; ``K`` (3, 3) pinhole intrinsics of that image; ``points`` (N, 3) LiDAR points in
    the optical frame (x right, y down, z forward, metres) or ``depth`` (H, W) metres along z (0 or NaN: none),
    not both; neither: no 3-D points, so no ICP (its pose features are missing, ``icp_status`` says why).
    ``id`` names the content: the verifier's frame cache keys by it, so give each distinct frame its own (a
    keyframe id); None: a hash of the content. ``bonnet_rows``: bottom rows to cut before matching (a vehicle's
    bonnet; default none). The arrays are read, not copied: do not change them after.
    """

    def __init__(self, image: Any, K: Any, points: Any = None, depth: Any = None, id: str | None = None,
                 bonnet_rows: int | None = 0) -> None:
        where = f"frame {id!r}" if id else "frame"
        if id is not None and (not isinstance(id, str) or not id):
            raise FrameError(where, f"id must be a non-empty string, not {id!r}")
        self.image = _image(image, where)
        self.K = _intrinsics(K, where)
        height, width = self.image.shape[:2]
        if bonnet_rows is not None:
            if isinstance(bonnet_rows, bool) or not isinstance(bonnet_rows, int | np.integer) or bonnet_rows < 0:
                raise FrameError(where, f"bonnet_rows must be a whole number of rows >= 0, not {bonnet_rows!r}")
            if height - bonnet_rows < MIN_IMAGE_SIDE_PX:
                raise FrameError(where, f"bonnet_rows {bonnet_rows} leaves {height - bonnet_rows} of the image's "
                                        f"{height} rows, fewer than the {MIN_IMAGE_SIDE_PX} the extractors need")
        self.bonnet_rows = None if bonnet_rows is None else int(bonnet_rows)
        if points is not None and depth is not None:
            raise FrameError(where, "give points or depth, not both")
        if depth is not None:
            points = backproject_depth(_depth(depth, (width, height), where), self.K)
        self._points = None if points is None else _points(points, where)
        self._G: np.ndarray = G_CAMERA_OPTICAL
        self._points_camera = (np.zeros((0, 3)) if self._points is None
                               else transform_points(self._G, self._points))
        self._id = id
        self._drive: Drive | None = None  # the drive of a frame read from MCAP
        self._timestamp_ns = 0
        self._sync: SyncConfig | None = None  # how its submap was built
        self._lens: Lens | None = None  # a drive's camera distortion (its points land on the distorted pixels)

    @property
    def id(self) -> str:
        """What names this frame's content (given, ``<drive id>@<log time>`` for a frame of a drive, else a hash)."""
        if self._id is None:
            self._id = self.content_hash
        return self._id

    @functools.cached_property
    def content_hash(self) -> str:
        """A hash of the pixels, K, 3-D points and bonnet rows (the id of a frame given none)."""
        h = hashlib.blake2b(digest_size=12)
        for part in (self.image, self.K, self._points_camera, self._G, np.array([self.bonnet_rows or 0])):
            h.update(np.ascontiguousarray(part).tobytes())
        return "frame-" + h.hexdigest()

    @property
    def points(self) -> np.ndarray:
        """(N, 3) the frame's 3-D points in the optical frame (a frame of a drive: its LiDAR submap, ±20 m)."""
        if self._points is None:
            self._points = transform_points(invert(self._G), self._points_camera)
        return self._points

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) px."""
        return self.image.shape[1], self.image.shape[0]

    @property
    def points_camera(self) -> np.ndarray:
        """(N, 3) the 3-D points in the camera frame the pose features are computed in (``G_camera_image``)."""
        return self._points_camera

    @property
    def G_camera_image(self) -> np.ndarray:
        """(4, 4) the optical frame in that camera frame: :data:`G_CAMERA_OPTICAL`, or a drive's own."""
        return self._G

    @property
    def drive(self) -> Drive | None:
        """The drive a frame of :meth:`from_mcap` comes from (None for a frame made of arrays)."""
        return self._drive

    @property
    def timestamp_ns(self) -> int:
        """The image's log time for a frame of a drive (0 for a frame made of arrays)."""
        return self._timestamp_ns

    @property
    def sync(self) -> SyncConfig | None:
        """How the LiDAR submap of a frame of a drive was built (None for a frame made of arrays)."""
        return self._sync

    @property
    def lens(self) -> Lens | None:
        """The camera's distortion for a frame of a drive (None: a pinhole, as for a frame made of arrays)."""
        return self._lens

    def __repr__(self) -> str:
        return (f"Frame(id={self.id!r}, image {self.image_size[0]}x{self.image_size[1]}, "
                f"{len(self._points_camera)} points)")

    # ------------------------------------------------------------------ from a drive

    @classmethod
    def from_mcap(cls, path: str | Path, log_time_ns: int, sync: SyncConfig | None = None,
                  bonnet_rows: int | None = None, topics: dict[str, str] | None = None) -> Frame:
        """The camera frame of a drive at image log time ``log_time_ns``, with its calibration, distortion and LiDAR
        submap as ``annotate`` builds them (``sync``; default annotate's). The drive is any log the source layer
        reads (``docs/sources.md``: a vpr-mcap file, a ROS 2 bag folder or its MCAP, a ROS 1 or Foxglove log);
        ``topics`` picks a role's topic where the log has several (``{"image": "/cam/left/image_raw"}``). One read
        of the drive up to the frame's LiDAR window; :meth:`from_mcap_times` reads several in one.
        ``bonnet_rows`` None: as annotate decides (the drive's metadata, RobotCar's 160 of 960 rows)."""
        return cls.from_mcap_times(path, [log_time_ns], sync, bonnet_rows, topics)[0]

    @classmethod
    def from_mcap_times(cls, path: str | Path, log_times_ns: Collection[int], sync: SyncConfig | None = None,
                        bonnet_rows: int | None = None, topics: dict[str, str] | None = None) -> list[Frame]:
        """The frames of a drive at each of ``log_times_ns`` (in that order), in one read (:meth:`from_mcap`)."""
        sync = sync or SyncConfig()
        source = _open(path, topics)
        drive = open_drive(source)
        found = camera_frames_at(source, log_times_ns, sync)
        return [cls._of_drive(drive, found[int(t)], sync, bonnet_rows) for t in log_times_ns]

    @classmethod
    def _of_drive(cls, drive: Drive, frame: CameraFrame, sync: SyncConfig, bonnet_rows: int | None) -> Frame:
        where = f"{drive.path}@{frame.timestamp_ns}"
        try:
            pixels = frame.image
            check_image_fits(pixels, frame, drive)
        except UnusableMessage as exc:
            raise FrameError(where, f"{drive.image_topic}: {exc}") from None
        except InputError as exc:  # its size is not its calibration's
            raise FrameError(exc.path, exc.message) from None
        if bonnet_rows is None:  # checked as annotate's default would crop it (a configured count: at verify)
            default = drive.default_bonnet_rows(pixels.shape[0])
            if pixels.shape[0] - default < MIN_IMAGE_SIDE_PX:
                raise FrameError(where, f"image is {pixels.shape[1]}x{pixels.shape[0]} px; without its {default} "
                                        "bonnet rows it is too small for the extractors")
        out = cls(pixels, frame.K, id=f"{drive.drive_id}@{frame.timestamp_ns}", bonnet_rows=bonnet_rows)
        out._points_camera, out._points, out._G = frame.submap_camera, None, frame.G_camera_image
        out._drive, out._timestamp_ns, out._sync, out._lens = drive, frame.timestamp_ns, sync, frame.lens
        return out

    @staticmethod
    def log_times(path: str | Path | LogSource, topics: dict[str, str] | None = None) -> np.ndarray:
        """(N,) int64 log times of a drive's camera images, sorted (what :meth:`from_mcap` takes)."""
        source = _open(path, topics, strict=False)  # another role's ambiguity does not matter here
        return np.unique(source.log_times(_image_topic(source)))


def _image_topic(source: LogSource) -> str:
    topic = source.roles.topic(Role.IMAGE)
    if topic is None:
        raise FrameError(source.path, "has no camera image topic (vpr-mcap info lists its topics)")
    return topic


def _open(path: str | Path | LogSource, topics: dict[str, str] | None, strict: bool = True) -> LogSource:
    """The drive at ``path`` through the source layer (its roles chosen as annotate chooses them)."""
    return path if isinstance(path, LogSource) else open_source(path, topics or {}, strict)


def camera_frames_at(drive: str | Path | LogSource, log_times_ns: Collection[int], sync: SyncConfig,
                     problems: MessageProblems | None = None) -> dict[int, CameraFrame]:
    """The synchronised camera frames of a drive at the given image log times, read once up to the last of them
    (and its LiDAR window), as ``annotate`` reads them; a FrameError for a time with no image, or whose image
    got no pose. Where a frame of a log is read for the API: the one function that knows how drives are read."""
    wanted = {int(t) for t in log_times_ns}
    if not wanted:
        return {}
    source = _open(drive, None)
    found: dict[int, CameraFrame] = {}
    for frame in iter_camera_frames(source, sync, problems):
        if frame.timestamp_ns in wanted:
            found[frame.timestamp_ns] = frame
            if len(found) == len(wanted):
                return found
        if frame.timestamp_ns > max(wanted):
            break
    times = Frame.log_times(source)
    missing = min(wanted - found.keys())
    image = _image_topic(source)
    if missing not in set(times.tolist()):
        i = int(np.searchsorted(times, missing))
        near = ", ".join(str(int(t)) for t in times[max(i - 1, 0):i + 1]) or "none"
        raise FrameError(f"{source.path}@{missing}", f"no {image} image at this log time (the nearest: {near} ns)")
    raise FrameError(f"{source.path}@{missing}", f"the {image} image at this log time has no pose (outside its pose "
                                                 "track's span, or where the track is split)")
