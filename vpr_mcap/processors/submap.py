"""Processor that synchronises a drive's camera frames and publishes the rolling LiDAR submap of some of them.

Every released :class:`~vpr_mcap.io.sync.CameraFrame` (pose, calibration, extrinsics, submap window) is
emitted on the internal topic :data:`~vpr_mcap.processors.base.FRAMES` for the processors after it; the
submap of the selected frames goes to ``/vpr/submap`` as a ``foxglove.PointCloud`` in the camera frame,
at the image's log time, so a viewer overlays it on the image.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vpr_mcap.contract import METADATA_PROBLEMS, TOPIC_SUBMAP
from vpr_mcap.io.codecs import pointcloud_from_array
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.reader import require_topics
from vpr_mcap.io.sync import (
    CameraFrame,
    FrameSynchroniser,
    SyncConfig,
    synchroniser_for,
)
from vpr_mcap.processors.base import FRAMES, Emitted, Processor, StreamContext
from vpr_mcap.processors.runner import log_time_progress, run_processors
from vpr_mcap.text import count
from vpr_mcap.timing import Timer


def submap_cloud(frame: CameraFrame, max_points: int = 0) -> Any:
    """The frame's LiDAR submap (camera frame) as a PointCloud, evenly thinned to at most ``max_points``
    (0: all)."""
    pts = np.asarray(frame.submap_camera, dtype=np.float32).reshape(-1, 3)
    if len(pts) > max_points > 0:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(np.int64)]
    return pointcloud_from_array(pts, ("x", "y", "z"), frame.timestamp_ns, frame.camera_frame_id)


class SubmapProcessor(Processor):
    """Synchronised frames on ``@frames``; the +-radius LMS-front submap of every ``every``-th frame (or of
    the frames at ``publish`` times; ``every=0``: none) on ``/vpr/submap``, thinned to ``max_points`` (0: all).

    ``"rts"`` smoothing needs the drive's pose track first (``rts_track``, as
    :func:`vpr_mcap.io.sync.synchroniser_for` builds it); ``"none"`` and ``"fixed_lag"`` stream as they are.
    """

    name = "submap"
    produces = (FRAMES, TOPIC_SUBMAP)

    def __init__(self, cfg: SyncConfig | None = None, every: int = 1, topic: str = TOPIC_SUBMAP,
                 publish: Collection[int] | None = None, max_points: int = 0,
                 synchroniser: FrameSynchroniser | None = None) -> None:
        self.cfg = cfg or SyncConfig()
        if synchroniser is None and self.cfg.smoothing == "rts":
            raise ValueError("SubmapProcessor streams: use smoothing 'none' or 'fixed_lag', or pass the "
                             "synchroniser_for() of the drive")
        if every < 0:
            raise ValueError(f"every must be >= 0 (0: publish no submap), got {every}")
        self.every, self.topic, self.max_points = every, topic, max_points
        self.publish = None if publish is None else {int(t) for t in publish}
        self.topics = tuple(self.cfg.topics)
        self._sync = synchroniser or FrameSynchroniser(self.cfg)
        self._count = 0

    @classmethod
    def create(cls, context: StreamContext | None = None, **options: Any) -> SubmapProcessor:
        """In a chain: the context's drive (its pose track smoothed as configured), publishing the submaps of the
        context's frames unless ``every`` says otherwise (0: none)."""
        if context is None:
            return cls(**options)
        publish = options.pop("publish", context.times if options.get("every", 1) else ())
        return cls(context.sync, publish=publish, synchroniser=context.synchroniser(), **options)

    def process(self, topic: str, log_time_ns: int, message: Any) -> Iterable[Emitted]:
        return self._emit(self._sync.push(topic, log_time_ns, message))

    def flush(self) -> Iterable[Emitted]:
        return self._emit(self._sync.finish())

    def pending_since(self) -> int | None:
        return self._sync.oldest_pending_ns

    def metadata(self) -> dict[str, str]:
        cfg = asdict(self.cfg)
        cfg.pop("smoother")
        return {**{k: str(v) for k, v in cfg.items()}, "every": str(self.every), "lag": str(self.cfg.smoother.lag)}

    def _published(self, frame: CameraFrame) -> bool:
        if self.every == 0:
            return False
        if self.publish is not None:
            return frame.timestamp_ns in self.publish
        return self._count % self.every == 0

    def _emit(self, frames: list[CameraFrame]) -> list[Emitted]:
        out = []
        for frame in frames:
            out.append(Emitted(FRAMES, frame.timestamp_ns, frame))
            if self._published(frame):
                out.append(Emitted(self.topic, frame.timestamp_ns, submap_cloud(frame, self.max_points)))
            self._count += 1
        return out


@dataclass
class SubmapReport:
    """What :func:`add_submap` wrote: submaps published, input messages copied, wall seconds, what it skipped."""

    output: Path
    submaps: int
    input_messages: int
    seconds: float
    problems: MessageProblems = field(default_factory=MessageProblems)

    def summary(self) -> str:
        return (f"wrote {self.output}: {count(self.submaps, 'submap')} on {TOPIC_SUBMAP}, "
                f"{count(self.input_messages, 'input message')} copied; {self.problems.summary()}")


def add_submap(drive: str | Path, output: str | Path, config: SyncConfig | None = None, every: int = 1,
               progress: Callable[[int, int], None] | None = None,
               problems: MessageProblems | None = None) -> SubmapReport:
    """``output``: the drive with the submap of every ``every``-th camera frame on ``/vpr/submap``.
    ``progress(done, total)`` counts seconds of log time. A message that cannot be used is skipped through
    ``problems`` (default: with a warning) and counted in the output's ``vpr_mcap.problems`` record."""
    cfg = config or SyncConfig()
    problems = problems if problems is not None else MessageProblems()
    require_topics(drive, cfg.topics, "the submap")
    processor = SubmapProcessor(cfg, every=every, synchroniser=synchroniser_for(drive, cfg, problems=problems))
    with Timer() as timer:
        report = run_processors(drive, output, [processor], progress=log_time_progress(drive, progress),
                                problems=problems, closing_metadata=lambda: {METADATA_PROBLEMS: problems.record()})
    return SubmapReport(Path(output), report.emitted.get(processor.topic, 0), report.read, timer.seconds, problems)
