"""The per-frame work: bonnet crop, features, dynamic-object boxes and a 3-D point per keypoint, once per frame.

:meth:`FramePass.prepare` turns one synchronised camera frame into a :class:`PreparedFrame` (the matching
stage, cached per frame, and the depth lookup in the frame's LiDAR submap, cached beside it under its own
key): a pure function of the configuration and the frame, so it can run anywhere. The reference drive's
frames are prepared in one streaming pass (:mod:`vpr_mcap.annotate.processors`) into a :class:`FrameStore`,
which keeps them bounded in memory and hands them to the pair pass; a query frame is prepared in the query
drive's stream and used at once.

A frame that cannot be used (its image does not decode, or is too small for the crop and the extractor)
becomes an :class:`UnusableFrame`, which the frames processor reports as a skipped message; an image whose
size disagrees with its calibration is refused (the geometry would land in the wrong pixels).
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from vpr_mcap.contract import METADATA_SOURCE, MIN_IMAGE_SIDE_PX, TOPIC_LMS_FRONT
from vpr_mcap.errors import InputError, UnusableMessage
from vpr_mcap.geometry.depth import DepthConfig, lookup_points
from vpr_mcap.geometry.projection import Lens
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.sources.calibration import intrinsics
from vpr_mcap.io.sources.images import is_depth_encoding, rgb_pixels
from vpr_mcap.io.sources.records import Image
from vpr_mcap.io.sources.roles import Role
from vpr_mcap.io.sources.source import LogSource, open_source
from vpr_mcap.io.sync import CameraFrame, SyncConfig
from vpr_mcap.matching import Detections, Features, FrameCache, FrameMatchingStage, FrameResult
from vpr_mcap.matching.pipeline import check_frame_arrays
from vpr_mcap.matching.preprocess import bonnet_rows_for

log = logging.getLogger(__name__)


@dataclass
class Drive:
    """One input drive: where it is, a cache id (its name + a hash of its content), its ``vpr_mcap.source``
    metadata (vpr-mcap's files) and the topic of each role (``"image"`` -> ``/camera/image_raw``), so that a
    frame's problems name its topics (picklable: it travels to workers with the frames)."""

    path: Path
    drive_id: str
    name: str
    source: dict[str, str]
    topics: dict[str, str] = field(default_factory=dict)

    @property
    def bonnet_rows_cropped(self) -> int:
        return int(self.source.get("bonnet_rows_cropped", "0") or 0)

    def default_bonnet_rows(self, height: int) -> int:
        """Rows cut from the bottom of a ``height``-row frame when none are configured: RobotCar's bonnet in a drive
        vpr-mcap converted (0 if the converter cut it already); none in a robot's own log, whose camera may see no
        bonnet at all (``matching.bonnet_rows`` sets a count for it)."""
        return bonnet_rows_for(height, self.bonnet_rows_cropped) if self.source else 0

    @property
    def image_topic(self) -> str:
        return self.topics.get(Role.IMAGE, "") or "image"

    @property
    def lidar_topic(self) -> str:
        return self.topics.get(Role.LIDAR, "") or ""

    @property
    def calibration_topic(self) -> str:
        return self.topics.get(Role.CAMERA_INFO, "") or "camera_info"


def open_drive(drive: str | Path | LogSource) -> Drive:
    """The drive's identity (``vpr_mcap.source`` metadata; absent: the file or bag name stands in for the
    traversal) and its roles' topics.

    The cache id is the traversal name (for people reading the cache folder) plus the drive's content id
    (:attr:`LogSource.content_id`: its files' summaries and data CRCs), so two drives that share a traversal name
    never share cache entries, and a copy or move of one drive keeps its entries.
    """
    source = drive if isinstance(drive, LogSource) else open_source(drive)
    metadata = source.metadata().get(METADATA_SOURCE, {})
    name = metadata.get("traversal") or source.name
    return Drive(source.path, f"{name}-{source.content_id[:16]}", name, metadata, source.roles.as_dict())


def depth_check(n_keypoints: int) -> Callable[[dict[str, np.ndarray]], None]:
    """The schema of a depth cache entry: a 3-D point and a reason per keypoint."""

    def check(arrays: dict[str, np.ndarray]) -> None:
        points, reasons = arrays["points"], arrays["reasons"]
        if points.shape != (n_keypoints, 3) or reasons.shape != (n_keypoints,):
            raise ValueError(f"points {points.shape} and reasons {reasons.shape} for {n_keypoints} keypoints")

    return check


@dataclass(frozen=True)
class UnusableFrame:
    """A frame :meth:`FramePass.prepare` could not use: its time and why (the image topic is the drive's)."""

    drive: Drive
    timestamp_ns: int
    reason: str


def check_image_fits(pixels: np.ndarray, frame: CameraFrame, drive: Drive) -> None:
    """An image too small to use is an :class:`UnusableMessage` (skipped); one whose size is not its
    calibration's is an :class:`InputError`: every 3-D point of the frame would land in the wrong pixels."""
    height, width = pixels.shape[:2]
    if min(width, height) < MIN_IMAGE_SIDE_PX:
        raise UnusableMessage(f"image is {width}x{height} px, smaller than the {MIN_IMAGE_SIDE_PX} px a side the "
                              "extractors need")
    if (width, height) != tuple(frame.image_size):
        raise calibration_mismatch(drive.path, drive.topics, (frame.image_size[0], frame.image_size[1]),
                                   frame.timestamp_ns, (width, height))


PREFLIGHT_IMAGES = 5  # images preflight_drive tries before it leaves the calibration check to the stream
STAMP_OFFSET_SAID_NS = 1_000_000  # a camera's stamps this far from its log times are said (1 ms)


def preflight_drive(source: LogSource, problems: MessageProblems) -> None:
    """Before any work on a drive: refuse one the frame pass can never use (no camera or calibration; a
    calibration that cannot describe a camera or does not fit its images, tried on the first images that decode),
    warn once, through ``problems``, when it has no LiDAR scans (no 3-D points, so no ICP: every pair's pose
    features would be empty), and say when the camera's stamps (where frames are placed) are not its log times
    (how frames are named)."""
    roles, path = source.roles, source.path
    missing = [r.value for r in (Role.IMAGE, Role.CAMERA_INFO) if roles.topic(r) is None]
    if missing:
        raise InputError(path, f"no topic for the {' and '.join(missing)} role{'s' if len(missing) > 1 else ''}: "
                               f"the frames cannot be placed (topics: {', '.join(source.topics) or 'none'})")
    image_topic, calibration_topic = roles.topic(Role.IMAGE), roles.topic(Role.CAMERA_INFO)
    assert image_topic is not None and calibration_topic is not None
    if roles.topic(Role.LIDAR) is None:
        problems.stage_off(path, "no LiDAR topic: no frame gets 3-D points, so matched ICP cannot run (norm_t_m and "
                                 "sum_euler_deg empty, icp_status too_few_pairs on every pair)")
    topics = roles.as_dict()
    latest: tuple[int, int] | None = None  # (width, height) of the newest calibration read
    first: tuple[int, tuple[int, int]] | None = None  # (time, size) of the first image that decodes
    offsets: list[int] = []
    tried = 0
    for topic, t, record in source.records([image_topic, calibration_topic], problems):
        if first is not None and t > first[0]:  # every calibration at or before the image's time has come
            break
        if topic == calibration_topic:
            try:
                _, width, height = intrinsics(record)
                Lens.of(record.distortion_model, record.D)
            except ValueError as exc:
                raise InputError(path, f"{calibration_topic} at {t} ns: {exc}") from None
            latest = (width, height)
        elif first is None:
            tried += 1
            offsets.append(int(record.stamp_ns) - t)
            if not record.compressed and is_depth_encoding(record.encoding):
                raise InputError(path, f"{image_topic} holds {record.encoding} depth images, not a camera's: choose "
                                       "the camera with --topic image=TOPIC")
            try:
                pixels = rgb_pixels(record)
            except UnusableMessage:
                continue
            if min(pixels.shape[:2]) >= MIN_IMAGE_SIDE_PX:
                first = (t, (pixels.shape[1], pixels.shape[0]))
            elif tried >= PREFLIGHT_IMAGES:
                break
    if first is not None and latest is not None and latest != first[1]:
        raise calibration_mismatch(path, topics, latest, first[0], first[1])
    if offsets and abs(np.median(offsets)) >= STAMP_OFFSET_SAID_NS:
        lag = float(np.median(offsets)) / 1e6
        log.warning("%s: the %s messages' header.stamp is %.1f ms %s their log time: frames are placed at their "
                    "stamps and named by their log times (pair lists, outputs)", path, image_topic, abs(lag),
                    "after" if lag > 0 else "before")


def calibration_mismatch(path: str | Path, topics: dict[str, str], calibrated: tuple[int, int], time_ns: int,
                         size: tuple[int, int]) -> InputError:
    """The error for an image whose size is not its calibration's (both sizes, the topics, the image's time)."""
    (cw, ch), (w, h) = calibrated, size
    return InputError(path, f"{topics.get(Role.CAMERA_INFO) or 'the calibration'} is for a {cw}x{ch} image, but the "
                            f"{topics.get(Role.IMAGE) or 'camera'} image at {time_ns} ns is {w}x{h}: a calibration "
                            "must describe the image as stored (a resized or cropped image needs its own K, width and "
                            "height)")


@dataclass
class PreparedFrame:
    """A frame's matching result plus a 3-D point (camera frame, NaN if none) and depth reason per keypoint."""

    drive: Drive
    result: FrameResult
    points: np.ndarray  # (N, 3) float64, camera frame of ``camera_frame_id``
    reasons: np.ndarray  # (N,) int8 DepthReason
    stored: Image | None  # the image as read (for the side-by-side pair image; None where not needed)
    image_size: tuple[int, int]  # (W, H) of the stored image
    camera_frame_id: str

    @property
    def timestamp_ns(self) -> int:
        return self.result.timestamp_ns


class FramePass:
    """Prepares the needed frames of drives; counts the per-frame work actually done (cache misses)."""

    def __init__(self, stage: FrameMatchingStage, sync: SyncConfig | None = None,
                 depth: DepthConfig | None = None) -> None:
        self.stage = stage
        self.sync = sync or SyncConfig()
        self.depth = depth or DepthConfig()
        self.depth_lookups = 0  # frames whose 3-D points were computed (not read from the cache)

    def depth_key(self, bonnet_rows: int, lidar_topic: str = TOPIC_LMS_FRONT, sync: SyncConfig | None = None) -> str:
        """Cache key of the 3-D points: the features' key plus everything that changes the lookup (``sync``: the
        settings the frame's submap was built with, default this pass's)."""
        sync = sync or self.sync
        blob = json.dumps({"depth": asdict(self.depth), "radius": sync.submap_radius_m,
                           "smoothing": sync.smoothing, "smoother": asdict(sync.smoother),
                           "lidar": lidar_topic, **({"vehicle": sync.vehicle_frame} if sync.vehicle_frame
                                                    else {})}, sort_keys=True, default=str)
        return f"{self.stage.frame_key(bonnet_rows)}+depth-{hashlib.sha1(blob.encode()).hexdigest()[:10]}"

    def bonnet_rows(self, drive: Drive, height: int) -> int:
        """Configured rows, else the drive's default (:meth:`Drive.default_bonnet_rows`); none where the converter
        already cut the bonnet."""
        configured = self.stage.config.bonnet_rows
        if configured is not None:
            return 0 if drive.bonnet_rows_cropped else configured
        return drive.default_bonnet_rows(height)

    def prepare(self, drive: Drive, frame: CameraFrame) -> PreparedFrame | UnusableFrame:
        """Per-frame work for one frame (each part read from the cache when present); an :class:`UnusableFrame`
        when its image does not decode or is too small (:func:`check_image_fits`)."""
        rows = self.bonnet_rows(drive, frame.image_size[1])
        try:
            pixels = frame.image
            check_image_fits(pixels, frame, drive)
            return self.prepare_pixels(drive, frame.timestamp_ns, pixels, frame.K, frame.G_camera_image,
                                       lambda: frame.submap_camera, rows, frame.stored, frame.camera_frame_id,
                                       lens=frame.lens)
        except UnusableMessage as exc:
            return UnusableFrame(drive, frame.timestamp_ns, str(exc))

    def prepare_pixels(self, drive: Drive, timestamp_ns: int, pixels: np.ndarray, K: np.ndarray,
                       G_camera_image: np.ndarray, points_camera: Callable[[], np.ndarray], bonnet_rows: int,
                       stored: Image | None = None, camera_frame_id: str = "", sync: SyncConfig | None = None,
                       lens: Lens | None = None) -> PreparedFrame:
        """The per-frame work on decoded RGB ``pixels`` with intrinsics ``K``: features and boxes (cached under the
        frame key), then a 3-D point per keypoint from ``points_camera()`` (N, 3, camera frame; called only on a
        cache miss; ``lens``: the camera's distortion, None for a pinhole), cached under :meth:`depth_key` (``sync``:
        the submap's settings). What ``annotate`` and the public API (:mod:`vpr_mcap.api`) both prepare a frame
        with; an UnusableMessage for an image too small."""
        result = self.stage.process_frame(drive.drive_id, timestamp_ns, pixels, K, bonnet_rows)

        def lookup() -> dict[str, np.ndarray]:
            self.depth_lookups += 1
            pts, why = lookup_points(points_camera(), result.K, G_camera_image, result.image_size,
                                     result.features.keypoints, self.depth, lens)
            return {"points": pts.astype(np.float64), "reasons": why.astype(np.int8)}

        arrays = self.stage.cache.get_or_compute(drive.drive_id, timestamp_ns,
                                                 self.depth_key(bonnet_rows, drive.lidar_topic, sync),
                                                 lookup, depth_check(len(result.features)))
        return PreparedFrame(drive, result, arrays["points"], arrays["reasons"], stored,
                             (pixels.shape[1], pixels.shape[0]), camera_frame_id)


@dataclass
class FrameRef:
    """What re-loads a prepared frame from the disk cache: its keys and the light fields of its result."""

    drive: Drive
    timestamp_ns: int
    frame_key: str
    depth_key: str
    K: np.ndarray  # of the prepared (cropped, resized) image
    prepared_size: tuple[int, int]
    bonnet_rows: int
    scale: tuple[float, float]
    image_size: tuple[int, int]
    camera_frame_id: str


class FrameStore:
    """Prepared (reference) frames for the pair pass, bounded in memory when the cache is on disk.

    With an on-disk cache only a :class:`FrameRef` per frame is held: the frame's stored image goes into the
    cache beside its features (when ``with_image``: the pair images need it), and frames are loaded back
    through an LRU of ``lru_size`` frames, never re-reading the drive. With the in-memory cache
    (``FrameCache(None)``) every frame is held as it is.
    """

    def __init__(self, frames: FramePass, lru_size: int = 64, with_image: bool = True) -> None:
        self.frames = frames
        self.lru_size = max(1, int(lru_size))
        self.with_image = with_image
        self.hold = frames.stage.cache.root is None
        self._held: dict[tuple[str, int], PreparedFrame] = {}
        self._refs: dict[tuple[str, int], FrameRef] = {}
        # the last lru_size frames asked for, each loaded back from the disk cache on a miss (the closure holds
        # no reference to the store: no cycle keeps a finished run's frames alive until the garbage collector)
        refs = self._refs
        self._recent = functools.lru_cache(maxsize=self.lru_size)(
            lambda key: load_frame(frames.stage.cache, refs[key], with_image))

    @property
    def loads(self) -> int:
        """Frames loaded back from the disk cache (the LRU's misses)."""
        return self._recent.cache_info().misses

    def __len__(self) -> int:
        return len(self._held) + len(self._refs)

    def has(self, drive_id: str, timestamp_ns: int) -> bool:
        """Whether the frame was prepared (a frame that could not be used never is)."""
        key = (drive_id, int(timestamp_ns))
        return key in self._held or key in self._refs

    def add(self, frame: PreparedFrame) -> None:
        """Keep ``frame`` (in-memory cache) or only what re-loads it (disk cache)."""
        key = (frame.drive.drive_id, frame.timestamp_ns)
        if self.hold:
            self._held[key] = frame
            return
        r = frame.result
        cache = self.frames.stage.cache
        if (self.with_image
                and cache.get(frame.drive.drive_id, frame.timestamp_ns, IMAGE_KEY, check_image_arrays) is None):
            assert frame.stored is not None, "a frame the store keeps with its image has one"
            cache.put(frame.drive.drive_id, frame.timestamp_ns, IMAGE_KEY, image_arrays(frame.stored))
        self._refs[key] = FrameRef(frame.drive, frame.timestamp_ns, self.frames.stage.frame_key(r.bonnet_rows),
                                   self.frames.depth_key(r.bonnet_rows, frame.drive.lidar_topic), r.K, r.image_size,
                                   r.bonnet_rows,
                                   r.scale, frame.image_size, frame.camera_frame_id)

    def get(self, drive_id: str, timestamp_ns: int) -> PreparedFrame:
        """The prepared frame, from memory or the LRU, else loaded back from the disk cache."""
        key = (drive_id, int(timestamp_ns))
        if self.hold:
            return self._held[key]
        return self._recent(key)


def load_frame(cache: FrameCache, ref: FrameRef, with_image: bool) -> PreparedFrame:
    """A prepared frame from the disk cache (its features, boxes, 3-D points and, ``with_image``, its image)."""
    arrays = cache.get(ref.drive.drive_id, ref.timestamp_ns, ref.frame_key, check_frame_arrays)
    depth = arrays and cache.get(ref.drive.drive_id, ref.timestamp_ns, ref.depth_key,
                                 depth_check(len(Features.from_arrays(arrays))))
    if arrays is None or depth is None:
        raise InputError(cache.path(ref.drive.drive_id, ref.timestamp_ns, ref.frame_key if arrays is None
                                    else ref.depth_key), "cache entry vanished or broke during the run")
    result = FrameResult(ref.drive.drive_id, ref.timestamp_ns, ref.K, ref.prepared_size, ref.bonnet_rows,
                         ref.scale, Features.from_arrays(arrays), Detections.from_arrays(arrays))
    stored = None
    if with_image:
        image = cache.get(ref.drive.drive_id, ref.timestamp_ns, IMAGE_KEY, check_image_arrays)
        if image is None:
            raise InputError(cache.path(ref.drive.drive_id, ref.timestamp_ns, IMAGE_KEY),
                             "cache entry vanished or broke during the run")
        stored = image_from_arrays(image)
    return PreparedFrame(ref.drive, result, depth["points"], depth["reasons"], stored, ref.image_size,
                         ref.camera_frame_id)


IMAGE_KEY = "image2"  # cache key of a frame's stored image (the drive id names the content: no config in it)
_IMAGE_TEXT = ("encoding", "frame_id")
_IMAGE_NUMBERS = ("compressed", "width", "height", "step", "big_endian", "stamp_ns")


def image_arrays(image: Image) -> dict[str, np.ndarray]:
    """An image record as cache arrays: its bytes, encoding, frame id and sizes."""
    numbers = np.array([int(image.compressed), image.width, image.height, image.step, int(image.big_endian),
                        image.stamp_ns if image.stamp_ns is not None else -1], dtype=np.int64)
    return {"data": np.frombuffer(image.data, dtype=np.uint8), "numbers": numbers,
            **{name: np.frombuffer(getattr(image, name).encode(), np.uint8) for name in _IMAGE_TEXT}}


def check_image_arrays(arrays: dict[str, np.ndarray]) -> None:
    """The schema of an image cache entry."""
    for name in ("data", *_IMAGE_TEXT):
        if arrays[name].dtype != np.uint8 or arrays[name].ndim != 1:
            raise ValueError(f"{name}: {arrays[name].dtype} {arrays[name].shape}")
    if arrays["numbers"].shape != (len(_IMAGE_NUMBERS),):
        raise ValueError(f"numbers: {arrays['numbers'].shape}")


def image_from_arrays(arrays: dict[str, np.ndarray]) -> Image:
    """Inverse of :func:`image_arrays`: the image record as read from the drive."""
    compressed, width, height, step, big_endian, stamp = (int(v) for v in arrays["numbers"])
    return Image(stamp if stamp >= 0 else None, arrays["frame_id"].tobytes().decode(), bool(compressed),
                 arrays["encoding"].tobytes().decode(), arrays["data"].tobytes(), width, height, step,
                 bool(big_endian))
