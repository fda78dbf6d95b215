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
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vpr_mcap.contract import METADATA_SOURCE, MIN_IMAGE_SIDE_PX
from vpr_mcap.errors import InputError, UnusableMessage
from vpr_mcap.geometry.depth import DepthConfig, lookup_points
from vpr_mcap.io.codecs import decode_image, intrinsics_from_calibration
from vpr_mcap.io.integrity import check_file
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.reader import iter_messages, list_metadata, topic_message_counts
from vpr_mcap.io.sync import CameraFrame, SyncConfig
from vpr_mcap.matching import Detections, Features, FrameCache, FrameMatchingStage, FrameResult
from vpr_mcap.matching.pipeline import check_frame_arrays
from vpr_mcap.matching.preprocess import bonnet_rows_for
from vpr_mcap.messages import CompressedImage


@dataclass
class Drive:
    """One input drive: its file, a cache id (traversal name + hash of its content), its source info."""

    path: Path
    drive_id: str
    name: str
    source: dict[str, str]

    @property
    def label(self) -> str:
        """What progress lines call the drive: its file's name, which says what it is (``night``), and the
        traversal it holds where that differs (``night (2014-12-16-18-44-24)``)."""
        stem = self.path.name.removesuffix(".mcap")
        return stem if stem == self.name else f"{stem} ({self.name})"

    @property
    def bonnet_rows_cropped(self) -> int:
        return int(self.source.get("bonnet_rows_cropped", "0") or 0)


def open_drive(path: str | Path) -> Drive:
    """Read a drive's ``vpr_mcap.source`` metadata (absent: the file name stands in for the traversal).

    The cache id is the traversal name (for people reading the cache folder) plus the file's content id
    (:func:`~vpr_mcap.io.integrity.check_file`: its summary and data CRC), so two drives that share a
    traversal name never share cache entries, and a copy or move of one drive keeps its entries.
    """
    path = Path(path)
    source = list_metadata(path).get(METADATA_SOURCE, {})
    name = source.get("traversal") or path.name.removesuffix(".mcap")
    return Drive(path, f"{name}-{check_file(path).content_id[:16]}", name, source)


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


def check_image_fits(pixels: np.ndarray, frame: CameraFrame, sync: SyncConfig, source: str | Path) -> None:
    """An image too small to use is an :class:`UnusableMessage` (skipped); one whose size is not its
    calibration's is an :class:`InputError`: every 3-D point of the frame would land in the wrong pixels."""
    height, width = pixels.shape[:2]
    if min(width, height) < MIN_IMAGE_SIDE_PX:
        raise UnusableMessage(f"image is {width}x{height} px, smaller than the {MIN_IMAGE_SIDE_PX} px a side the "
                              "extractors need")
    if (width, height) != tuple(frame.image_size):
        raise calibration_mismatch(source, sync, (frame.image_size[0], frame.image_size[1]), frame.timestamp_ns,
                                   (width, height))


PREFLIGHT_IMAGES = 5  # images preflight_drive tries before it leaves the calibration check to the stream


def preflight_drive(path: str | Path, sync: SyncConfig, problems: MessageProblems) -> None:
    """Before any work on a drive: refuse one the frame pass can never use (no calibration or static
    transforms; a calibration that cannot describe a camera or does not fit its images, tried on the first
    images that decode), and warn once, through ``problems``, when it has no LiDAR scans (no 3-D points, so no
    ICP: every pair's pose features would be empty)."""
    counts = topic_message_counts(path)  # {} when the file has no statistics: the stream finds out instead
    if counts:
        missing = [t for t in (sync.calibration_topic, sync.tf_static_topic) if not counts.get(t)]
        if missing:
            raise InputError(path, f"no {', '.join(missing)} messages: the frames cannot be placed (topics: "
                                   f"{', '.join(sorted(counts))})")
        if not counts.get(sync.lidar_topic):
            problems.stage_off(path, f"no {sync.lidar_topic} messages: no frame gets 3-D points, so matched ICP "
                                     "cannot run (norm_t_m and sum_euler_deg empty, icp_status too_few_pairs on every "
                                     "pair)")
    latest: tuple[int, int] | None = None  # (width, height) of the newest calibration read
    first: tuple[int, tuple[int, int]] | None = None  # (time, size) of the first image that decodes
    tried = 0
    for topic, t, msg in iter_messages(path, [sync.image_topic, sync.calibration_topic], problems=problems):
        if first is not None and t > first[0]:  # every calibration at or before the image's time has come
            break
        if topic == sync.calibration_topic:
            try:
                _, width, height = intrinsics_from_calibration(msg)
            except ValueError as exc:
                raise InputError(path, f"{sync.calibration_topic} at {t} ns: {exc}") from None
            latest = (width, height)
        elif first is None:
            tried += 1
            try:
                pixels = decode_image(msg)
            except UnusableMessage:
                continue
            if min(pixels.shape[:2]) >= MIN_IMAGE_SIDE_PX:
                first = (t, (pixels.shape[1], pixels.shape[0]))
            elif tried >= PREFLIGHT_IMAGES:
                return
    if first is not None and latest is not None and latest != first[1]:
        raise calibration_mismatch(path, sync, latest, first[0], first[1])


def calibration_mismatch(path: str | Path, sync: SyncConfig, calibrated: tuple[int, int], time_ns: int,
                         size: tuple[int, int]) -> InputError:
    """The error for an image whose size is not its calibration's (both sizes, the topics, the image's time)."""
    (cw, ch), (w, h) = calibrated, size
    return InputError(path, f"{sync.calibration_topic} is for a {cw}x{ch} image, but the {sync.image_topic} image at "
                            f"{time_ns} ns is {w}x{h}: a calibration must describe the image as stored (a resized "
                            "or cropped image needs its own K, width and height)")


@dataclass
class PreparedFrame:
    """A frame's matching result plus a 3-D point (camera frame, NaN if none) and depth reason per keypoint."""

    drive: Drive
    result: FrameResult
    points: np.ndarray  # (N, 3) float64, camera frame of ``camera_frame_id``
    reasons: np.ndarray  # (N,) int8 DepthReason
    compressed: Any  # the stored foxglove.CompressedImage (for the side-by-side pair image)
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

    def depth_key(self, bonnet_rows: int) -> str:
        """Cache key of the 3-D points: the features' key plus everything that changes the lookup."""
        blob = json.dumps({"depth": asdict(self.depth), "radius": self.sync.submap_radius_m,
                           "smoothing": self.sync.smoothing, "smoother": asdict(self.sync.smoother),
                           "lidar": self.sync.lidar_topic}, sort_keys=True, default=str)
        return f"{self.stage.frame_key(bonnet_rows)}+depth-{hashlib.sha1(blob.encode()).hexdigest()[:10]}"

    def bonnet_rows(self, drive: Drive, height: int) -> int:
        """Configured rows, else the default unless the converter already cropped the bonnet."""
        configured = self.stage.config.bonnet_rows
        if configured is not None:
            return 0 if drive.bonnet_rows_cropped else configured
        return bonnet_rows_for(height, drive.bonnet_rows_cropped)

    def prepare(self, drive: Drive, frame: CameraFrame) -> PreparedFrame | UnusableFrame:
        """Per-frame work for one frame (each part read from the cache when present); an :class:`UnusableFrame`
        when its image does not decode or is too small (:func:`check_image_fits`)."""
        rows = self.bonnet_rows(drive, frame.image_size[1])
        try:
            pixels = frame.image
            check_image_fits(pixels, frame, self.sync, drive.path)
            result = self.stage.process_frame(drive.drive_id, frame.timestamp_ns, pixels, frame.K, rows)
        except UnusableMessage as exc:
            return UnusableFrame(drive, frame.timestamp_ns, str(exc))

        def lookup() -> dict[str, np.ndarray]:
            self.depth_lookups += 1
            pts, why = lookup_points(frame.submap_camera, result.K, frame.G_camera_image, result.image_size,
                                     result.features.keypoints, self.depth)
            return {"points": pts.astype(np.float64), "reasons": why.astype(np.int8)}

        arrays = self.stage.cache.get_or_compute(drive.drive_id, frame.timestamp_ns, self.depth_key(rows), lookup,
                                                 depth_check(len(result.features)))
        return PreparedFrame(drive, result, arrays["points"], arrays["reasons"], frame.compressed,
                             frame.image_size, frame.camera_frame_id)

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
            cache.put(frame.drive.drive_id, frame.timestamp_ns, IMAGE_KEY, image_arrays(frame.compressed))
        self._refs[key] = FrameRef(frame.drive, frame.timestamp_ns, self.frames.stage.frame_key(r.bonnet_rows),
                                   self.frames.depth_key(r.bonnet_rows), r.K, r.image_size, r.bonnet_rows,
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
    compressed = None
    if with_image:
        image = cache.get(ref.drive.drive_id, ref.timestamp_ns, IMAGE_KEY, check_image_arrays)
        if image is None:
            raise InputError(cache.path(ref.drive.drive_id, ref.timestamp_ns, IMAGE_KEY),
                             "cache entry vanished or broke during the run")
        compressed = image_from_arrays(image, ref.timestamp_ns)
    return PreparedFrame(ref.drive, result, depth["points"], depth["reasons"], compressed, ref.image_size,
                         ref.camera_frame_id)


IMAGE_KEY = "image"  # cache key of a frame's stored image (the drive id names the content: no config in it)


def image_arrays(msg: Any) -> dict[str, np.ndarray]:
    """A CompressedImage as cache arrays: its bytes, format and frame id."""
    return {"data": np.frombuffer(msg.data, dtype=np.uint8), "format": np.frombuffer(msg.format.encode(), np.uint8),
            "frame_id": np.frombuffer(msg.frame_id.encode(), np.uint8)}


def check_image_arrays(arrays: dict[str, np.ndarray]) -> None:
    """The schema of an image cache entry."""
    for name in ("data", "format", "frame_id"):
        if arrays[name].dtype != np.uint8 or arrays[name].ndim != 1:
            raise ValueError(f"{name}: {arrays[name].dtype} {arrays[name].shape}")


def image_from_arrays(arrays: dict[str, np.ndarray], timestamp_ns: int) -> Any:
    """Inverse of :func:`image_arrays`: the CompressedImage as stored in the drive."""
    msg = CompressedImage(data=arrays["data"].tobytes(), format=arrays["format"].tobytes().decode(),
                          frame_id=arrays["frame_id"].tobytes().decode())
    msg.timestamp.FromNanoseconds(int(timestamp_ns))
    return msg
