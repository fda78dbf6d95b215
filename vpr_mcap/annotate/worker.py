"""One worker of the frame and pair passes: its own model, its own torch threads, no files.

A :class:`PassWorker` is built from a :class:`WorkSpec` (the run's matching, sync and depth configuration
and the model: everything the per-frame and per-pair results depend on) and computes
:meth:`FramePass.prepare <vpr_mcap.annotate.frames.FramePass.prepare>` and
:func:`~vpr_mcap.annotate.verify.verify_pair` exactly as the writer's process would. It touches no file: the
frame cache belongs to the writer, which sends the entries it already has (:class:`JobCache`) and stores
what the worker computed, so workers on other machines need no shared disk. Process pools run one per
process (:mod:`vpr_mcap.annotate.executors`), Ray one per actor (:mod:`vpr_mcap.annotate.ray_executor`).
"""

from __future__ import annotations

import copyreg
import dataclasses
import threading
from dataclasses import dataclass, field
from typing import Any

from vpr_mcap import messages
from vpr_mcap.annotate.candidates import LabelledPair
from vpr_mcap.annotate.frames import Drive, FramePass, PreparedFrame, UnusableFrame
from vpr_mcap.annotate.methods import lane_models, method_stages
from vpr_mcap.annotate.verify import VerifiedPair, verify_pair
from vpr_mcap.geometry.depth import DepthConfig
from vpr_mcap.io.sync import CameraFrame, SyncConfig
from vpr_mcap.matching import FrameCache, FrameMatchingStage, MatchingConfig
from vpr_mcap.matching.cache import Arrays, CacheStats
from vpr_mcap.matching.methods import Method
from vpr_mcap.timing import Timer

EntryKey = tuple[str, int, str]  # (drive id, timestamp ns, cache key)


def _message(name: str, data: bytes) -> Any:
    """Rebuild a :mod:`vpr_mcap.messages` message from its wire bytes (the other end of :func:`_reduce`)."""
    message = getattr(messages, name)()
    message.ParseFromString(data)
    return message


def _reduce(message: Any) -> tuple:
    return _message, (type(message).__name__, message.SerializeToString())


# The message classes do not pickle by reference (their modules are named by their .proto packages, e.g.
# foxglove.CompressedImage_pb2, which do not import); they travel to and from workers as their wire bytes.
for _name in messages.__all__:
    copyreg.pickle(getattr(messages, _name), _reduce)


@dataclass
class WorkSpec:
    """What a worker builds its stage from: every setting the frame and pair results depend on."""

    matching: MatchingConfig = field(default_factory=MatchingConfig)
    sync: SyncConfig = field(default_factory=SyncConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)
    model: Any = None  # a trained linear SVM (vpr_mcap.learn.train.LinearModel) scoring each pair, or None


class JobCache(FrameCache):
    """The cache one frame job sees: the entries the writer already had (``found``), and what the job puts
    (``written``, for the writer to store)."""

    def __init__(self, found: dict[EntryKey, Arrays] | None = None) -> None:
        super().__init__(None)
        self.found = dict(found or {})
        self.written: dict[EntryKey, Arrays] = {}

    def get(self, drive_id: str, timestamp_ns: int, key: str, check=None) -> Arrays | None:
        k = (drive_id, int(timestamp_ns), key)
        return self.written.get(k, self.found.get(k))

    def put(self, drive_id: str, timestamp_ns: int, key: str, arrays: Arrays) -> None:
        self.written[(drive_id, int(timestamp_ns), key)] = arrays


@dataclass
class FrameOutcome:
    """A prepared frame (or why it cannot be used) and what preparing it did: the cache entries to store, the
    work counters, seconds."""

    prepared: PreparedFrame | UnusableFrame
    written: dict[EntryKey, Arrays]
    stats: CacheStats
    extractions: int
    depth_lookups: int
    seconds: float


@dataclass
class PairOutcome:
    """A verified pair (its ``reference`` left out: the writer has it) and the seconds it took."""

    verified: VerifiedPair
    seconds: float


def set_threads(threads: int | None) -> None:
    """Intra-op threads of torch (and OpenCV) in this process; None leaves the defaults."""
    if not threads:
        return
    import cv2
    import torch

    torch.set_num_threads(int(threads))
    cv2.setNumThreads(int(threads))


class OneAtATime:
    """``plugin`` with its work method ``call`` made by one thread at a time (a plugin that does not declare
    ``thread_safe``, shared by the threads of :class:`~vpr_mcap.annotate.executors.ThreadPassExecutor`); every
    other attribute is the plugin's own."""

    def __init__(self, plugin: Any, call: str) -> None:
        self.plugin, self.lock = plugin, threading.Lock()
        work = getattr(plugin, call)

        def locked(*args: Any, **kwargs: Any) -> Any:
            with self.lock:
                return work(*args, **kwargs)

        setattr(self, call, locked)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.plugin, name)


def concurrent_stage(stage: FrameMatchingStage) -> FrameMatchingStage:
    """``stage``'s method and detector for several threads at once: each plugin not declared thread-safe behind
    its own lock."""

    def share(plugin: Any, call: str) -> Any:
        return plugin if getattr(plugin, "thread_safe", False) else OneAtATime(plugin, call)

    m = stage.method
    method = Method(m.name, share(m.extractor, "extract"), share(m.matcher, "match"))
    return FrameMatchingStage(stage.config, stage.cache, method, share(stage.detector, "detect"))


class PassWorker:
    """The frame and pair passes with this worker's own stage (model loaded once, here), or with the writer's
    (:meth:`sharing`: threads of the writer's process). Calls may come from several threads at once: each
    frame job works on its own view of the stage and its own :class:`JobCache`. A run of several matchers
    (``spec.matching.matcher`` ``sift,orb``) has a stage per method, and each call names its method."""

    def __init__(self, spec: WorkSpec, threads: int | None = None, stage: FrameMatchingStage | None = None) -> None:
        set_threads(threads)
        stages = [stage] if stage is not None else method_stages(spec.matching, JobCache())
        self.stages = {s.method.name: s for s in stages}
        self.models = dict(zip(self.stages, lane_models(spec.model, list(self.stages)), strict=True))
        self.sync, self.depth = spec.sync, spec.depth

    @classmethod
    def sharing(cls, frames: FramePass, model: Any = None) -> PassWorker:
        """A worker on the writer's frame pass (its stage, sync and depth settings, no copy of the model)."""
        return cls(WorkSpec(frames.stage.config, frames.sync, frames.depth, model),
                   stage=concurrent_stage(frames.stage))

    def prepare(self, drive: Drive, frame: CameraFrame, found: dict[EntryKey, Arrays], method: str) -> FrameOutcome:
        """:meth:`FramePass.prepare` of one frame by ``method``, with the writer's cache entries ``found`` for it."""
        with Timer() as timer:
            cache, own = JobCache(found), self.stages[method]
            stage = FrameMatchingStage(own.config, cache, own.method, own.detector)
            frames = FramePass(stage, self.sync, self.depth)
            prepared = frames.prepare(drive, frame)
            if isinstance(prepared, PreparedFrame):
                prepared = dataclasses.replace(prepared, stored=None)  # the writer has it
        return FrameOutcome(prepared, cache.written, cache.stats, stage.extractions, frames.depth_lookups,
                            timer.seconds)

    def verify(self, query: PreparedFrame, reference: PreparedFrame, pair: LabelledPair, index: int,
               method: str) -> PairOutcome:
        """:func:`verify_pair` of pair ``index`` (pair-list order) by ``method``."""
        with Timer() as timer:
            verified = verify_pair(self.stages[method], query, reference, pair, index, self.models[method])
        return PairOutcome(dataclasses.replace(verified, reference=None), timer.seconds)
