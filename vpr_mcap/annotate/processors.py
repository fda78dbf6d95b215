"""annotate's processors: frames, detections, matches, pair features, pair image (docs/annotate.md).

Chained after the submap processor over one read of a drive::

    submap ──@frames──▶ frames ──@prepared──▶ detections ─▶ /vpr/detections
                                      └──────▶ matches ─▶ /vpr/matches
                                                  └──@pairs──▶ pair-features ─▶ /vpr/pair_features
                                                          └──▶ pair-image ─▶ /vpr/pair_image

Each is usable alone with explicit arguments (a :class:`FramesProcessor` and a :class:`DetectionsProcessor`
after a submap processor put boxes on any drive); :meth:`create` builds it from annotate's typed context
(:class:`~vpr_mcap.annotate.context.AnnotateContext`), which is how a chain configured by name gets them.
Every message goes out at the query image's log time.

The frames and matches processors hand their work to an executor (:mod:`vpr_mcap.annotate.executors`:
inline by default, or worker processes, or Ray) and emit the results in stream order as they finish,
holding back (``pending_since``) until the oldest is in, so the output is the same whichever runs them.

A frame that cannot be used is skipped (reported to the run's :class:`~vpr_mcap.io.problems.MessageProblems`),
and so are the pairs it is in: they get no pair features. A query frame with many pairs is matched a window
of pairs at a time and handed on in batches of :data:`~vpr_mcap.annotate.draw.DRAWN_PAIRS` (memory holds a
window, whatever the pair list); its pictures show the first batch.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable, Collection, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vpr_mcap.annotate import draw
from vpr_mcap.annotate.context import QueryPairList, annotate_context
from vpr_mcap.annotate.executors import PassExecutor
from vpr_mcap.annotate.frames import Drive, FramePass, FrameStore, PreparedFrame, UnusableFrame
from vpr_mcap.annotate.jobs import InOrder, Job
from vpr_mcap.annotate.verify import ModelMismatch, QueryPairs, VerifiedPair
from vpr_mcap.contract import TOPIC_DETECTIONS, TOPIC_MATCHES, TOPIC_PAIR_FEATURES, TOPIC_PAIR_IMAGE
from vpr_mcap.errors import InputError
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.sync import CameraFrame
from vpr_mcap.matching import FrameMatchingStage
from vpr_mcap.processors.base import FRAMES, PAIRS, PREPARED, Emitted, Processor, StreamContext
from vpr_mcap.verifier import Verifier

Tick = Callable[[int, int], None]  # (done, total)


class FramesProcessor(Processor):
    """``@frames`` -> ``@prepared`` for the frames at the ``needed`` times of ``drive``: features, boxes and a
    3-D point per keypoint (:meth:`FramePass.prepare`, cached; run by ``executor``, default inline). A frame
    that cannot be used, or a needed frame that never comes (no pose), is skipped through ``problems``."""

    name = "frames"
    topics = (FRAMES,)
    produces = (PREPARED,)
    report_step = "frames"

    def __init__(self, frames: FramePass, drive: Drive, needed: Collection[int], tick: Tick | None = None,
                 executor: PassExecutor | None = None, problems: MessageProblems | None = None) -> None:
        self.frames, self.drive, self.tick = frames, drive, tick
        self.problems = problems if problems is not None else MessageProblems()
        self.needed = {int(t) for t in needed}
        self.done: set[int] = set()  # handed to the executor
        self.skipped: set[int] = set()  # frames that could not be used
        self.emitted = 0
        self.seconds = 0.0
        if executor is None:
            executor = PassExecutor()
            executor.bind(frames)
        self.executor = executor
        self.jobs: InOrder[PreparedFrame | UnusableFrame] = InOrder(executor.capacity)

    @classmethod
    def create(cls, context: StreamContext | None = None, **options: Any) -> FramesProcessor:
        """The query drive's frames in pairs, on annotate's frame pass and executor."""
        c = annotate_context(context, cls.name)
        return cls(c.frames, c.drive, c.times or (), c.ticker(f"frames {c.drive.name}"), c.executor, c.problems,
                   **options)

    @property
    def missing(self) -> set[int]:
        return self.needed - self.done

    def process(self, topic: str, log_time_ns: int, message: CameraFrame) -> Iterable[Emitted]:
        t = message.timestamp_ns
        if t in self.needed and t not in self.done:
            self.done.add(t)
            self.jobs.add(t, None, [self.executor.prepare(self.drive, message)])
        return self._finished()

    def _finished(self, wait_head: bool = False) -> list[Emitted]:
        out = []
        for done in self.jobs.ready(wait_head):
            self.seconds += done.seconds
            self.emitted += 1
            if self.tick:
                self.tick(self.emitted, len(self.needed))
            prepared = done.results[0]
            if isinstance(prepared, UnusableFrame):
                self.skipped.add(prepared.timestamp_ns)
                self.problems.skip(self.drive.path, self.drive.image_topic, prepared.timestamp_ns,
                                   prepared.reason)
                continue
            out.append(Emitted(PREPARED, done.time_ns, prepared))
        return out

    def pending_since(self) -> int | None:
        return self.jobs.oldest()

    def flush(self) -> Iterator[Emitted]:
        """The frames still in work, each handed on as soon as it (and every one before it) is done, so that the
        next processor starts the first one's pairs while the last is prepared; then the frames that never came."""
        while len(self.jobs):
            yield from self._finished(wait_head=True)
        topic = self.drive.image_topic
        for t in sorted(self.missing):
            self.skipped.add(t)
            if not self.problems.skipped_at(self.drive.path, topic, t):  # else already said why
                self.problems.skip(self.drive.path, topic, t, "never got a pose and its LiDAR window (no INS data "
                                                             "around it?)")
        self.done |= self.missing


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
    method_independent = True  # the boxes of a frame: once in a run of several matchers

    def process(self, topic: str, log_time_ns: int, message: PreparedFrame) -> Iterable[Emitted]:
        return [Emitted(TOPIC_DETECTIONS, message.timestamp_ns, draw.detections_annotation(message))]


@dataclass
class _QueryWork:
    """One query frame in the pair pass: its usable pairs, how many were submitted and handed on, the batch
    being filled."""

    query: PreparedFrame
    pairs: QueryPairList
    submitted: int = 0
    handed: int = 0
    batch: list[VerifiedPair] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return self.handed + len(self.batch) == len(self.pairs)


class MatchesProcessor(Processor):
    """The pair pass for every pair of each prepared query frame (:func:`verify_pair`, run by ``executor``,
    default inline; references from the store; ``pairs_by_query``: query time -> (index in the pair list,
    pair)): ``@pairs`` for the processors after it, in batches of ``batch`` pairs, and the match points of the
    frame's first batch on ``/vpr/matches``, frame by frame in stream order. At most ``window`` pairs are in
    flight at once, whatever the number of pairs of a frame. A pair whose query or reference frame was
    skipped is dropped through ``problems``."""

    name = "matches"
    topics = (PREPARED,)
    produces = (PAIRS, TOPIC_MATCHES)
    report_step = "pairs"

    def __init__(self, stage: FrameMatchingStage, store: FrameStore, reference: Drive,
                 pairs_by_query: dict[int, QueryPairList], model: Verifier | None = None,
                 model_path: Path | None = None,
                 tick: Tick | None = None, executor: PassExecutor | None = None,
                 problems: MessageProblems | None = None, batch: int = draw.DRAWN_PAIRS,
                 window: int | None = None) -> None:
        self.stage, self.store, self.reference = stage, store, reference
        self.pairs_by_query, self.model, self.model_path, self.tick = pairs_by_query, model, model_path, tick
        self.problems = problems if problems is not None else MessageProblems()
        self.total = sum(len(p) for p in pairs_by_query.values())
        self.verified = 0
        self.seconds = 0.0
        if executor is None:
            executor = PassExecutor()
            executor.bind(store.frames, model)
        self.executor = executor
        self.batch = max(1, int(batch))
        self.window = int(window) if window else max(16, 4 * executor.capacity)
        self.frame_limit = executor.capacity  # query frames queued before the oldest is waited for
        self.queue: deque[_QueryWork] = deque()  # query frames not handed on completely, in stream order
        self.jobs: deque[tuple[_QueryWork, Job[VerifiedPair]]] = deque()  # pairs in flight, in submission order
        self.seen: set[int] = set()  # query frames that came
        self.labels: Counter[int] = Counter()  # labels of the pairs verified (what the output holds)

    @classmethod
    def create(cls, context: StreamContext | None = None, **options: Any) -> MatchesProcessor:
        """Annotate's pairs against its reference store, on its stage, model and executor."""
        c = annotate_context(context, cls.name)
        return cls(c.stage, c.store, c.reference, c.pairs_by_query, c.model, c.model_path, c.ticker("pairs matched"),
                   c.executor, c.problems, **options)

    def process(self, topic: str, log_time_ns: int, message: PreparedFrame) -> Iterable[Emitted]:
        self.seen.add(message.timestamp_ns)
        usable = []
        for index, pair in self.pairs_by_query.get(message.timestamp_ns, ()):
            if self.store.has(self.reference.drive_id, pair.reference_timestamp):
                usable.append((index, pair))
            else:
                self.problems.skip_pair(index, "reference frame skipped")
                self._tick()
        if usable:
            self.queue.append(_QueryWork(message, usable))
            self._submit()
        return self._finished()

    def _tick(self) -> None:
        self.verified += 1
        if self.tick:
            self.tick(self.verified, self.total)

    def _submit(self) -> None:
        """Start pairs, oldest query frame first, while fewer than ``window`` are in flight."""
        for work in self.queue:
            while work.submitted < len(work.pairs) and len(self.jobs) < self.window:
                index, pair = work.pairs[work.submitted]
                reference = self.store.get(self.reference.drive_id, pair.reference_timestamp)
                self.jobs.append((work, self.executor.verify(work.query, reference, pair, index)))
                work.submitted += 1
            if len(self.jobs) >= self.window:
                return

    def _finished(self, wait_head: bool = False) -> list[Emitted]:
        out: list[Emitted] = []
        while self.jobs:
            work, job = self.jobs[0]
            must_wait = wait_head or len(self.jobs) >= self.window or len(self.queue) > self.frame_limit
            if not (must_wait or job.done()):
                break
            self.jobs.popleft()
            wait_head = False
            try:
                verified = job.result()
            except ModelMismatch as exc:
                raise InputError(self.model_path or "model", f"cannot score with this model: {exc.message}") from None
            self.seconds += job.seconds
            self._tick()
            self.labels[verified.pair.label] += 1
            work.batch.append(verified)
            if len(work.batch) >= self.batch or work.complete:
                out += self._hand_on(work)
            while self.queue and self.queue[0].complete and not self.queue[0].batch:
                self.queue.popleft()
            self._submit()
        return out

    def _hand_on(self, work: _QueryWork) -> list[Emitted]:
        """The batch as ``@pairs`` (and, for the frame's first, its match points on ``/vpr/matches``)."""
        t = work.query.timestamp_ns
        frame = QueryPairs(work.query, work.batch, work.handed, len(work.pairs))
        work.handed += len(work.batch)
        work.batch = []
        out = [Emitted(PAIRS, t, frame)]
        if frame.first == 0:
            out.append(Emitted(TOPIC_MATCHES, t, draw.matches_annotation(frame)))
        return out

    def pending_since(self) -> int | None:
        return self.queue[0].query.timestamp_ns if self.queue else None

    def flush(self) -> Iterator[Emitted]:
        """The pairs still in work, each batch handed on as soon as it is complete (its picture is drawn and
        written while later pairs run); then the pairs of query frames that never came."""
        while self.jobs:
            yield from self._finished(wait_head=True)
        for t, pairs in self.pairs_by_query.items():
            if t not in self.seen:
                for index, _ in pairs:
                    self.problems.skip_pair(index, "query frame skipped")
                    self._tick()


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
    def create(cls, context: StreamContext | None = None, **options: Any) -> PairFeaturesProcessor:
        """Spread over the query drive's gaps between images."""
        return cls(annotate_context(context, cls.name).frame_gaps(), **options)

    def process(self, topic: str, log_time_ns: int, message: QueryPairs) -> Iterable[Emitted]:
        t, k = message.query.timestamp_ns, message.count
        gap = self.gaps.get(t, 0)
        return [Emitted(TOPIC_PAIR_FEATURES, t + (message.first + i) * gap // k, p.features)
                for i, p in enumerate(message.pairs)]


class PairImageProcessor(Processor):
    """The pairs of a query frame in one picture (query | reference rows) on ``/vpr/pair_image``: its first
    batch, at most :data:`~vpr_mcap.annotate.draw.DRAWN_PAIRS` pairs (the picture says when there are more)."""

    name = "pair-image"
    topics = (PAIRS,)
    produces = (TOPIC_PAIR_IMAGE,)
    needs_image = True  # draws the reference frames too

    def process(self, topic: str, log_time_ns: int, message: QueryPairs) -> Iterable[Emitted]:
        if message.first != 0:
            return []
        return [Emitted(TOPIC_PAIR_IMAGE, message.query.timestamp_ns, draw.pair_image(message))]
