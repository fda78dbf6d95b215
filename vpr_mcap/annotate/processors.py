"""annotate's processors: frames, detections, matches, pair features, pair image (docs/annotate.md).

Chained after the submap processor over one read of a drive::

    submap ──@frames──▶ frames ──@prepared──▶ detections ─▶ /vpr/detections
                                      └──────▶ matches ─▶ /vpr/matches
                                                  └──@pairs──▶ pair-features ─▶ /vpr/pair_features
                                                          └──▶ pair-image ─▶ /vpr/pair_image

Each is usable alone with explicit arguments (a :class:`FramesProcessor` and a :class:`DetectionsProcessor`
after a submap processor put boxes on any drive); :meth:`create` builds it from annotate's context, which is
how a chain configured by name gets them. Every message goes out at the query image's log time.

The frames and matches processors hand their work to an executor (:mod:`vpr_mcap.annotate.executors`:
inline by default, or worker processes, or Ray) and emit the results in stream order as they finish,
holding back (``pending_since``) until the oldest is in, so the output is the same whichever runs them.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable
from typing import Any

from vpr_mcap.annotate import draw
from vpr_mcap.annotate.candidates import LabelledPair
from vpr_mcap.annotate.executors import PassExecutor
from vpr_mcap.annotate.frames import Drive, FramePass, FrameStore, PreparedFrame
from vpr_mcap.annotate.jobs import InOrder
from vpr_mcap.annotate.verify import ModelMismatch, QueryPairs, VerifiedPair
from vpr_mcap.contract import TOPIC_DETECTIONS, TOPIC_MATCHES, TOPIC_PAIR_FEATURES, TOPIC_PAIR_IMAGE
from vpr_mcap.errors import InputError
from vpr_mcap.io.sync import CameraFrame
from vpr_mcap.matching import FrameMatchingStage
from vpr_mcap.processors.base import FRAMES, PAIRS, PREPARED, Emitted, Processor

Tick = Callable[[int, int], None]  # (done, total)


class FramesProcessor(Processor):
    """``@frames`` -> ``@prepared`` for the frames at the ``needed`` times of ``drive``: features, boxes and a
    3-D point per keypoint (:meth:`FramePass.prepare`, cached; run by ``executor``, default inline). A needed
    frame that never comes (outside the INS span) is an error at the end."""

    name = "frames"
    topics = (FRAMES,)
    produces = (PREPARED,)

    def __init__(self, frames: FramePass, drive: Drive, needed: Collection[int], tick: Tick | None = None,
                 executor: PassExecutor | None = None) -> None:
        self.frames, self.drive, self.tick = frames, drive, tick
        self.needed = {int(t) for t in needed}
        self.done: set[int] = set()  # handed to the executor
        self.emitted = 0
        self.seconds = 0.0
        if executor is None:
            executor = PassExecutor()
            executor.bind(frames)
        self.executor = executor
        self.jobs: InOrder[PreparedFrame] = InOrder(executor.capacity)

    @classmethod
    def create(cls, context: Any = None, **options: Any) -> FramesProcessor:
        return cls(context.frames, context.drive, context.times, context.ticker(f"frames {context.drive.name}"),
                   context.executor, **options)

    @property
    def missing(self) -> set[int]:
        return self.needed - self.done

    def process(self, topic: str, log_time_ns: int, message: CameraFrame) -> Iterable[Emitted]:
        t = message.timestamp_ns
        if t in self.needed and t not in self.done:
            self.done.add(t)
            self.jobs.add(t, None, [self.executor.prepare(self.drive, message)])
        return self._finished()

    def _finished(self, wait_all: bool = False) -> list[Emitted]:
        out = []
        for done in self.jobs.ready(wait_all):
            self.seconds += done.seconds
            self.emitted += 1
            if self.tick:
                self.tick(self.emitted, len(self.needed))
            out.append(Emitted(PREPARED, done.time_ns, done.results[0]))
        return out

    def pending_since(self) -> int | None:
        return self.jobs.oldest()

    def flush(self) -> Iterable[Emitted]:
        out = self._finished(wait_all=True)
        if self.missing:
            raise InputError(self.drive.path, f"{len(self.missing)} needed image(s) have no complete INS/LiDAR data "
                                              "(outside the INS span?)")
        return out


class StoreProcessor(Processor):
    """Keeps every prepared frame in a :class:`FrameStore` (the reference pass)."""

    name = "store"
    topics = (PREPARED,)

    def __init__(self, store: FrameStore) -> None:
        self.store = store

    def process(self, topic: str, log_time_ns: int, message: PreparedFrame) -> Iterable[Emitted]:
        self.store.add(message)
        return ()


class DetectionsProcessor(Processor):
    """The dynamic-object boxes of every prepared frame on ``/vpr/detections``."""

    name = "detections"
    topics = (PREPARED,)
    produces = (TOPIC_DETECTIONS,)

    def process(self, topic: str, log_time_ns: int, message: PreparedFrame) -> Iterable[Emitted]:
        return [Emitted(TOPIC_DETECTIONS, message.timestamp_ns, draw.detections_annotation(message))]


class MatchesProcessor(Processor):
    """The pair pass for every pair of each prepared query frame (:func:`verify_pair`, run by ``executor``,
    default inline; references from the store; ``pairs_by_query``: query time -> (index in the pair list,
    pair)): ``@pairs`` for the processors after it, and the match points of all the frame's pairs on
    ``/vpr/matches``, frame by frame in stream order."""

    name = "matches"
    topics = (PREPARED,)
    produces = (PAIRS, TOPIC_MATCHES)

    def __init__(self, stage: FrameMatchingStage, store: FrameStore, reference: Drive,
                 pairs_by_query: dict[int, list[tuple[int, LabelledPair]]], model: Any = None, model_path: Any = None,
                 tick: Tick | None = None, executor: PassExecutor | None = None) -> None:
        self.stage, self.store, self.reference = stage, store, reference
        self.pairs_by_query, self.model, self.model_path, self.tick = pairs_by_query, model, model_path, tick
        self.total = sum(len(p) for p in pairs_by_query.values())
        self.verified = 0
        self.seconds = 0.0
        if executor is None:
            executor = PassExecutor()
            executor.bind(store.frames, model)
        self.executor = executor
        self.jobs: InOrder[VerifiedPair] = InOrder(executor.capacity)

    @classmethod
    def create(cls, context: Any = None, **options: Any) -> MatchesProcessor:
        return cls(context.stage, context.store, context.reference, context.pairs_by_query, context.model,
                   context.model_path, context.ticker("pairs matched"), context.executor, **options)

    def process(self, topic: str, log_time_ns: int, message: PreparedFrame) -> Iterable[Emitted]:
        pairs = self.pairs_by_query.get(message.timestamp_ns)
        if pairs:
            jobs = [self.executor.verify(message, self.store.get(self.reference.drive_id, pair.reference_timestamp),
                                         pair, index) for index, pair in pairs]
            self.jobs.add(message.timestamp_ns, message, jobs)
        return self._finished()

    def _finished(self, wait_all: bool = False) -> list[Emitted]:
        out = []
        try:
            finished = self.jobs.ready(wait_all)
        except ModelMismatch as exc:
            raise InputError(self.model_path, f"cannot score with this model: {exc.message}") from None
        for done in finished:
            self.seconds += done.seconds
            for _ in done.results:
                self.verified += 1
                if self.tick:
                    self.tick(self.verified, self.total)
            frame = QueryPairs(done.item, done.results)
            out += [Emitted(PAIRS, done.time_ns, frame), Emitted(TOPIC_MATCHES, done.time_ns, draw.matches_annotation(frame))]
        return out

    def pending_since(self) -> int | None:
        return self.jobs.oldest()

    def flush(self) -> Iterable[Emitted]:
        return self._finished(wait_all=True)


class PairFeaturesProcessor(Processor):
    """One ``vpr.PairFeatures`` per verified pair on ``/vpr/pair_features``, in pair-list order. With the
    time to each query frame's next image (``gaps``), a frame's pairs are spread evenly over it, so that a
    raw-message panel stepping through the drive shows each pair (not only the last at the frame's time)."""

    name = "pair-features"
    topics = (PAIRS,)
    produces = (TOPIC_PAIR_FEATURES,)

    def __init__(self, gaps: dict[int, int] | None = None) -> None:
        self.gaps = gaps or {}

    @classmethod
    def create(cls, context: Any = None, **options: Any) -> PairFeaturesProcessor:
        return cls(context.frame_gaps(), **options)

    def process(self, topic: str, log_time_ns: int, message: QueryPairs) -> Iterable[Emitted]:
        t, k = message.query.timestamp_ns, len(message.pairs)
        gap = self.gaps.get(t, 0)
        return [Emitted(TOPIC_PAIR_FEATURES, t + i * gap // k, p.features) for i, p in enumerate(message.pairs)]


class PairImageProcessor(Processor):
    """Every pair of a query frame in one picture (query | reference rows) on ``/vpr/pair_image``."""

    name = "pair-image"
    topics = (PAIRS,)
    produces = (TOPIC_PAIR_IMAGE,)

    def process(self, topic: str, log_time_ns: int, message: QueryPairs) -> Iterable[Emitted]:
        return [Emitted(TOPIC_PAIR_IMAGE, message.query.timestamp_ns, draw.pair_image(message))]
