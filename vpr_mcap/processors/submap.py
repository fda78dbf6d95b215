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
from vpr_mcap.errors import InputError
from vpr_mcap.geometry.se3 import transform_points
from vpr_mcap.io.codecs import pointcloud_from_array
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.sources.roles import Role
from vpr_mcap.io.sources.source import LogSource, open_source
from vpr_mcap.io.sync import CameraFrame, FrameSynchroniser, SyncConfig, synchroniser_for
from vpr_mcap.processors.base import FRAMES, Emitted, Processor, StreamContext
from vpr_mcap.processors.runner import run_processors
from vpr_mcap.text import count
from vpr_mcap.timing import Timer


def submap_cloud(frame: CameraFrame, max_points: int = 0) -> Any:
    """The frame's LiDAR submap (camera frame) as a PointCloud, evenly thinned to at most ``max_points``
    (0: all)."""
    pts = np.asarray(frame.submap_camera, dtype=np.float32).reshape(-1, 3)
    if len(pts) > max_points > 0:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(np.int64)]
    if not np.array_equal(frame.T_published_camera, np.eye(4)):  # the camera frame is not in the log's tree
        pts = transform_points(frame.T_published_camera, pts).astype(np.float32)
    return pointcloud_from_array(pts, ("x", "y", "z"), frame.timestamp_ns, frame.camera_frame_id)


class SubmapProcessor(Processor):
    """Synchronised frames on ``@frames``; the +-radius LiDAR submap of every ``every``-th frame (or of the
    frames at ``publish`` times; ``every=0``: none) on ``/vpr/submap``, thinned to ``max_points`` (0: all).

    Its ``synchroniser`` (:func:`vpr_mcap.io.sync.synchroniser_for` of the drive) says which topics it reads;
    without one it builds its own when the runner binds it to the drive it streams (one pass over the drive's
    poses first).
    """

    name = "submap"
    produces = (FRAMES, TOPIC_SUBMAP)

    def __init__(self, cfg: SyncConfig | None = None, every: int = 1, topic: str = TOPIC_SUBMAP,
                 publish: Collection[int] | None = None, max_points: int = 0,
                 synchroniser: FrameSynchroniser | None = None) -> None:
        self.cfg = cfg or SyncConfig()
        if every < 0:
            raise ValueError(f"every must be >= 0 (0: publish no submap), got {every}")
        self.every, self.topic, self.max_points = every, topic, max_points
        self.publish = None if publish is None else {int(t) for t in publish}
        self._sync = synchroniser
        self.topics = tuple(synchroniser.topics) if synchroniser is not None else ()
        self._count = 0

    @classmethod
    def create(cls, context: StreamContext | None = None, **options: Any) -> SubmapProcessor:
        """In a chain: the context's drive (its pose track smoothed as configured), publishing the submaps of the
        context's frames unless ``every`` says otherwise (0: none)."""
        if context is None:
            return cls(**options)
        publish = options.pop("publish", context.times if options.get("every", 1) else ())
        return cls(context.sync, publish=publish, synchroniser=context.synchroniser(), **options)

    def bind(self, source: LogSource, problems: MessageProblems) -> None:
        """Without a synchroniser given: the drive's own (its pose track read first)."""
        if self._sync is None:
            self._sync = synchroniser_for(source, self.cfg, problems=problems)
            self.topics = tuple(self._sync.topics)

    @property
    def synchroniser(self) -> FrameSynchroniser:
        if self._sync is None:
            raise RuntimeError("SubmapProcessor used before it was bound to a drive (run_processors binds it)")
        return self._sync

    def process(self, topic: str, log_time_ns: int, message: Any) -> Iterable[Emitted]:
        return self._emit(self.synchroniser.push(topic, log_time_ns, message))

    def flush(self) -> Iterable[Emitted]:
        return self._emit(self.synchroniser.finish())

    def pending_since(self) -> int | None:
        return self._sync.oldest_pending_ns if self._sync is not None else None

    def metadata(self) -> dict[str, str]:
        cfg = asdict(self.cfg)
        cfg.pop("smoother")
        roles = {f"{role}_topic": topic for role, topic in self._sync.roles.as_dict().items()} if self._sync else {}
        return {**{k: str(v) for k, v in cfg.items()}, **roles, "every": str(self.every),
                "lag": str(self.cfg.smoother.lag)}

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


def add_submap(drive: str | Path | LogSource, output: str | Path, config: SyncConfig | None = None, every: int = 1,
               progress: Callable[[int, int], None] | None = None, problems: MessageProblems | None = None,
               topics: dict[str, str] | None = None) -> SubmapReport:
    """``output``: the drive with the submap of every ``every``-th camera frame on ``/vpr/submap``.
    ``progress(done, total)`` counts seconds of log time. A message that cannot be used is skipped through
    ``problems`` (default: with a warning) and counted in the output's ``vpr_mcap.problems`` record."""
    cfg = config or SyncConfig()
    problems = problems if problems is not None else MessageProblems()
    source = drive if isinstance(drive, LogSource) else open_source(drive, topics)
    missing = [r.value for r in (Role.IMAGE, Role.CAMERA_INFO, Role.LIDAR) if source.roles.topic(r) is None]
    if missing:
        raise InputError(source.path, f"no topic for the {', '.join(missing)} role{'s' if len(missing) > 1 else ''}: "
                                      "the submap needs a camera, its calibration and LiDAR scans "
                                      f"(topics: {', '.join(source.topics) or 'none'})")
    processor = SubmapProcessor(cfg, every=every, synchroniser=synchroniser_for(source, cfg, problems=problems))
    start, end = source.time_range()
    tick = progress or (lambda *_: None)
    with Timer() as timer:
        report = run_processors(source, output, [processor],
                                progress=lambda t: tick(int((t - start) / 1e9), int((end - start) / 1e9)),
                                problems=problems, closing_metadata=lambda: {METADATA_PROBLEMS: problems.record()})
    return SubmapReport(Path(output), report.emitted.get(processor.topic, 0), report.read, timer.seconds, problems)
