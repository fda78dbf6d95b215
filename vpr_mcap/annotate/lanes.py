"""Several matchers in one annotate pass (``--matcher sift,orb``): a lane of per-method processors each.

``matching.matcher`` may name several methods, comma-separated. The drives are still read once, and what
does not depend on the method is done once per frame: the image is decoded once (the synchronised frame is
shared), its LiDAR submap built once, its boxes drawn once. Each method then has its own lane: its stage
(extraction cached under its own key, as a single-method run's), frame pass, store of reference frames and
processors. A lane's processor is the single-method processor wrapped by :class:`ForMethod`, which renames
the topics that carry one method's results: the internal ``@prepared`` and ``@pairs`` become
``@prepared/<method>`` and ``@pairs/<method>``, and each file topic gets the method as a last level
(``/vpr/pair_features/sift``, ``/vpr/matches/orb``, ``/vpr/pair_image/orb``), so each method's pairs are
one message per pair on a topic of their own, and a viewer toggles each method's overlays. A run of one
method builds no lane: its chain and its output are exactly a single-method run's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from vpr_mcap.annotate.context import AnnotateContext, Progress
from vpr_mcap.annotate.frames import FramePass, FrameStore
from vpr_mcap.matching import FrameMatchingStage
from vpr_mcap.processors.base import PAIRS, PREPARED, Emitted, Processor, is_internal
from vpr_mcap.verifier import Verifier

# the internal topics that carry one method's results (a lane renames them)
METHOD_TOPICS = (PREPARED, PAIRS)


def method_topic(topic: str, method: str) -> str:
    """``/vpr/matches`` -> ``/vpr/matches/<method>`` (``@pairs`` -> ``@pairs/<method>``): a lane's topic."""
    return f"{topic}/{method}"


def per_method(processor: Processor) -> bool:
    """Whether ``processor`` works on one method's results (it reads or makes ``@prepared`` or ``@pairs``)."""
    return any(t in METHOD_TOPICS for t in (*processor.topics, *processor.produces))


class ForMethod(Processor):
    """``inner`` in the lane of ``method``: it reads and makes that method's internal topics, and writes its
    file topics with the method as a last level (``own_topics=False``: as they are, for a processor whose
    output does not depend on the method, such as the boxes of a frame). Everything else is ``inner``'s."""

    def __init__(self, inner: Processor, method: str, own_topics: bool = True) -> None:
        self.inner, self.method, self.own_topics = inner, method, own_topics
        self.name = f"{inner.name}/{method}"
        self.topics = tuple(self.outer(t) for t in inner.topics)
        self.produces = tuple(self.outer(t) for t in inner.produces)
        self.needs_image, self.report_step = inner.needs_image, inner.report_step
        self._inner_topics = {self.outer(t): t for t in inner.topics}

    def outer(self, topic: str) -> str:
        """The lane's name of ``inner``'s topic."""
        if topic in METHOD_TOPICS or (self.own_topics and not is_internal(topic)):
            return method_topic(topic, self.method)
        return topic

    def _renamed(self, emitted: Iterable[Emitted]) -> Iterator[Emitted]:
        """The inner processor's messages on this lane's topics, one by one (a flush hands each on as it is done)."""
        return (dataclasses.replace(e, topic=self.outer(e.topic)) for e in emitted)

    def process(self, topic: str, log_time_ns: int, message: Any) -> Iterable[Emitted]:
        return self._renamed(self.inner.process(self._inner_topics[topic], log_time_ns, message))

    def flush(self) -> Iterable[Emitted]:
        return self._renamed(self.inner.flush())

    def pending_since(self) -> int | None:
        return self.inner.pending_since()

    def metadata(self) -> dict[str, str]:
        return self.inner.metadata()

    def __getattr__(self, name: str) -> Any:  # what annotate reads of a processor: seconds, labels, missing
        if name == "inner":  # not set yet (while unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)


def lane_progress(progress: Progress | None, method: str) -> Progress | None:
    """``progress`` with each step named for ``method`` (``pairs matched (orb)``)."""
    if progress is None:
        return None
    return lambda step, done, total: progress(f"{step} ({method})", done, total)


def lane_contexts(context: AnnotateContext, stages: list[FrameMatchingStage],
                  models: list[Verifier | None]) -> list[AnnotateContext]:
    """One context per method: ``context`` with that method's stage, frame pass, store, executor and model
    (``context`` itself for a single method). The further lanes run on ``context.executor``'s workers."""
    if len(stages) == 1:
        return [context]
    out = []
    for i, (stage, model) in enumerate(zip(stages, models, strict=True)):
        if i == 0:
            frames, executor, store = context.frames, context.executor, context.store
        else:
            frames = FramePass(stage, context.frames.sync, context.frames.depth)
            executor = context.executor.lane(frames, model, stage.config)
            store = FrameStore(frames, context.store.lru_size, context.store.with_image)
        out.append(dataclasses.replace(context, stage=stage, frames=frames, store=store, executor=executor,
                                       model=model, progress=lane_progress(context.progress, stage.method.name)))
    return out


def lane_chain(contexts: list[AnnotateContext], build: Callable[[AnnotateContext], Processor]) -> list[Processor]:
    """The processors ``build`` makes, for a run of ``len(contexts)`` methods: for one, the processor as it is;
    for several, one per method (:class:`ForMethod`) when it works on one method's results, or one on the
    first method's when it declares ``method_independent``; a processor of the drive alone (the submap) once."""
    first = build(contexts[0])
    if len(contexts) == 1 or not per_method(first):
        return [first]
    name = contexts[0].stage.method.name
    if first.method_independent:
        return [ForMethod(first, name, own_topics=False)]
    return [ForMethod(first, name), *(ForMethod(build(c), c.stage.method.name) for c in contexts[1:])]
