"""The frame pass: one streaming read per drive, per-frame work once per needed frame, cached.

For every frame a pair needs: bonnet crop, features and dynamic-object boxes (the matching stage,
cached per frame), and a 3-D point in the camera frame for every keypoint from the frame's LiDAR submap
(cached beside the features under its own key). Frames nobody asked for are passed over undecoded.
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from collections.abc import Callable, Collection, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vpr_mcap.contract import METADATA_SOURCE
from vpr_mcap.errors import InputError
from vpr_mcap.geometry.depth import DepthConfig, lookup_points
from vpr_mcap.io.integrity import check_file
from vpr_mcap.io.reader import iter_messages, list_metadata
from vpr_mcap.io.sync import CameraFrame, SyncConfig, iter_camera_frames
from vpr_mcap.matching import Detections, Features, FrameMatchingStage, FrameResult
from vpr_mcap.matching.pipeline import check_frame_arrays
from vpr_mcap.matching.preprocess import bonnet_rows_for

Progress = Callable[[int, int], None]


@dataclass
class Drive:
    """One input drive: its file, a cache id (traversal name + hash of its content), its source info."""

    path: Path
    drive_id: str
    name: str
    source: dict[str, str]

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

    def __init__(self, stage: FrameMatchingStage, sync: SyncConfig | None = None, depth: DepthConfig | None = None) -> None:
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

    def prepare(self, drive: Drive, frame: CameraFrame) -> PreparedFrame:
        """Per-frame work for one frame (each part read from the cache when present)."""
        rows = self.bonnet_rows(drive, frame.image_size[1])
        result = self.stage.process_frame(drive.drive_id, frame.timestamp_ns, frame.image, frame.K, rows)

        def lookup() -> dict[str, np.ndarray]:
            self.depth_lookups += 1
            pts, why = lookup_points(frame.submap_camera, result.K, frame.G_camera_image, result.image_size,
                                     result.features.keypoints, self.depth)
            return {"points": pts.astype(np.float64), "reasons": why.astype(np.int8)}

        arrays = self.stage.cache.get_or_compute(drive.drive_id, frame.timestamp_ns, self.depth_key(rows), lookup,
                                                 depth_check(len(result.features)))
        return PreparedFrame(drive, result, arrays["points"], arrays["reasons"], frame.compressed,
                             frame.image_size, frame.camera_frame_id)

    def run(self, drive: Drive, needed: Collection[int], progress: Progress | None = None) -> Iterator[tuple[PreparedFrame, CameraFrame]]:
        """Stream ``drive`` once and yield each needed frame prepared (with its raw CameraFrame)."""
        needed = set(int(t) for t in needed)
        done = 0
        for frame in iter_camera_frames(drive.path, self.sync):
            if frame.timestamp_ns not in needed:
                continue
            yield self.prepare(drive, frame), frame
            done += 1
            if progress:
                progress(done, len(needed))
            if done == len(needed):
                return
        raise InputError(drive.path, f"{len(needed) - done} needed image(s) have no complete INS/LiDAR data "
                                     "(outside the INS span?)")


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
    """Prepared frames between the two passes, bounded in memory when the cache is on disk.

    With an on-disk cache only a :class:`FrameRef` per frame is held and frames are loaded back
    through an LRU of ``lru_size`` frames (their JPEG re-read from the drive when ``with_image``);
    with the in-memory cache (``FrameCache(None)``) every frame is held as it is.
    """

    def __init__(self, frames: FramePass, lru_size: int = 64, with_image: bool = True) -> None:
        self.frames = frames
        self.lru_size = max(1, int(lru_size))
        self.with_image = with_image
        self.hold = frames.stage.cache.root is None
        self._held: dict[tuple[str, int], PreparedFrame] = {}
        self._refs: dict[tuple[str, int], FrameRef] = {}
        self._lru: OrderedDict[tuple[str, int], PreparedFrame] = OrderedDict()
        self.loads = 0  # frames loaded back from the disk cache

    def __len__(self) -> int:
        return len(self._held) + len(self._refs)

    def add(self, frame: PreparedFrame) -> None:
        """Keep ``frame`` (in-memory cache) or only what re-loads it (disk cache)."""
        key = (frame.drive.drive_id, frame.timestamp_ns)
        if self.hold:
            self._held[key] = frame
            return
        r = frame.result
        self._refs[key] = FrameRef(frame.drive, frame.timestamp_ns, self.frames.stage.frame_key(r.bonnet_rows),
                                   self.frames.depth_key(r.bonnet_rows), r.K, r.image_size, r.bonnet_rows,
                                   r.scale, frame.image_size, frame.camera_frame_id)

    def get(self, drive_id: str, timestamp_ns: int) -> PreparedFrame:
        """The prepared frame, from memory or the LRU, else loaded back from the disk cache."""
        key = (drive_id, int(timestamp_ns))
        if self.hold:
            return self._held[key]
        if key in self._lru:
            self._lru.move_to_end(key)
            return self._lru[key]
        frame = self._load(self._refs[key])
        self._lru[key] = frame
        while len(self._lru) > self.lru_size:
            self._lru.popitem(last=False)
        return frame

    def _load(self, ref: FrameRef) -> PreparedFrame:
        cache = self.frames.stage.cache
        arrays = cache.get(ref.drive.drive_id, ref.timestamp_ns, ref.frame_key, check_frame_arrays)
        depth = arrays and cache.get(ref.drive.drive_id, ref.timestamp_ns, ref.depth_key,
                                     depth_check(len(Features.from_arrays(arrays))))
        if arrays is None or depth is None:
            raise InputError(cache.path(ref.drive.drive_id, ref.timestamp_ns, ref.frame_key if arrays is None
                                        else ref.depth_key), "cache entry vanished or broke during the run")
        self.loads += 1
        result = FrameResult(ref.drive.drive_id, ref.timestamp_ns, ref.K, ref.prepared_size, ref.bonnet_rows,
                             ref.scale, Features.from_arrays(arrays), Detections.from_arrays(arrays))
        compressed = self._read_image(ref) if self.with_image else None
        return PreparedFrame(ref.drive, result, depth["points"], depth["reasons"], compressed, ref.image_size,
                             ref.camera_frame_id)

    def _read_image(self, ref: FrameRef) -> Any:
        """The stored CompressedImage of the frame, read back from its drive by log time."""
        topic = self.frames.sync.image_topic
        for _topic, _t, msg in iter_messages(ref.drive.path, [topic], start_ns=ref.timestamp_ns,
                                             end_ns=ref.timestamp_ns + 1):
            return msg
        raise InputError(ref.drive.path, f"no {topic} message at {ref.timestamp_ns} ns (file changed during the run?)")
