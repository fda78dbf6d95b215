"""Processor that publishes the rolling LiDAR submap of selected camera frames, in the camera frame."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict
from typing import Any

import numpy as np

from vpr_mcap.contract import TOPIC_SUBMAP
from vpr_mcap.io.codecs import pointcloud_from_array
from vpr_mcap.io.sync import CameraFrame, FrameSynchroniser, SyncConfig
from vpr_mcap.processors.base import Emitted, Processor



class SubmapProcessor(Processor):
    """Every ``every``-th camera frame: its +-radius LMS-front submap as a ``foxglove.PointCloud`` on
    ``/vpr/submap`` at the image's log time, in the camera frame (``stereo_centre``) so a viewer can
    overlay it on the image. ``"none"`` and ``"fixed_lag"`` smoothing stream; ``"rts"`` needs the smoothed
    track from a pre-pass over the drive (:func:`vpr_mcap.io.sync.rts_track`) as ``rts_track``."""

    name = "submap"

    def __init__(self, cfg: SyncConfig | None = None, every: int = 1, topic: str = TOPIC_SUBMAP,
                 rts_track: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.cfg = cfg or SyncConfig()
        if (self.cfg.smoothing == "rts") != (rts_track is not None):
            raise ValueError("smoothing 'rts' needs the smoothed track (io.sync.rts_track), and only it takes one")
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.every = every
        self.topic = topic
        self.topics = tuple(self.cfg.topics)
        self._sync = FrameSynchroniser(self.cfg, rts_track=rts_track)
        self._count = 0

    def process(self, topic: str, log_time_ns: int, message: Any) -> Iterable[Emitted]:
        return self._emit(self._sync.push(topic, log_time_ns, message))

    def flush(self) -> Iterable[Emitted]:
        return self._emit(self._sync.finish())

    def metadata(self) -> dict[str, str]:
        cfg = asdict(self.cfg)
        cfg.pop("smoother")
        return {**{k: str(v) for k, v in cfg.items()}, "every": str(self.every), "lag": str(self.cfg.smoother.lag)}

    def _emit(self, frames: list[CameraFrame]) -> list[Emitted]:
        out = []
        for frame in frames:
            if self._count % self.every == 0:
                cloud = pointcloud_from_array(
                    frame.submap_camera, ("x", "y", "z"), frame.timestamp_ns, frame.camera_frame_id
                )
                out.append(Emitted(self.topic, frame.timestamp_ns, cloud))
            self._count += 1
        return out
