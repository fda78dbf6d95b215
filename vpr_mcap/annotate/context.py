"""What annotate's processors share: the typed context a chain configured by name is built from.

A stream's own context (:class:`~vpr_mcap.processors.base.StreamContext`: the drive, its synchronisation, the
frames that matter, where problems go) is what any processor may read; :class:`AnnotateContext` adds what
annotate has made by the time the query pass starts: both drives, the matching stage, the frame pass, the
store of prepared reference frames, the executor, the pairs of each query frame, and the model. Every field
annotate always fills has a concrete type; only what a run may lack (a model, a progress callback) is
optional. A processor that needs annotate's context narrows the one it is given with :func:`annotate_context`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vpr_mcap.annotate.candidates import LabelledPair
from vpr_mcap.annotate.config import AnnotateConfig
from vpr_mcap.annotate.executors import PassExecutor
from vpr_mcap.annotate.frames import Drive, FramePass, FrameStore
from vpr_mcap.matching import FrameMatchingStage
from vpr_mcap.processors.base import StreamContext
from vpr_mcap.verifier import Verifier

# progress(step, done, total): step is "pairs", "frames <drive>" or "pairs matched"
Progress = Callable[[str, int, int | None], None]
# a query frame's pairs: (index in the pair list, pair), pair-list order kept
QueryPairList = list[tuple[int, LabelledPair]]


@dataclass(kw_only=True)
class AnnotateContext(StreamContext):
    """The query pass's context (the stream's fields, then annotate's, by keyword): ``path``, ``times`` and
    ``pose_track`` are the query drive's (its frames in pairs, its INS track as read)."""

    config: AnnotateConfig
    drive: Drive  # the query drive
    reference: Drive  # the reference drive (the query drive itself for revisits)
    stage: FrameMatchingStage  # the writer's stage (its cache)
    frames: FramePass  # prepares a frame: features, boxes, 3-D points
    store: FrameStore  # the reference frames the reference pass prepared
    executor: PassExecutor  # where the frame and pair passes run
    image_times: np.ndarray  # (N,) sorted image log times of the query drive (within its INS span)
    pairs_by_query: dict[int, QueryPairList] = field(default_factory=dict)  # query time -> its pairs
    model: Verifier | None = None  # scores each pair (None: no scores)
    model_path: Path | None = None  # where the model was read from (named in its errors)
    progress: Progress | None = None

    def ticker(self, step: str) -> Callable[[int, int], None]:
        """``tick(done, total)`` reporting ``step`` to the run's progress callback."""
        tick = self.progress or (lambda *_: None)
        return lambda done, total: tick(step, done, total)

    def frame_gaps(self) -> dict[int, int]:
        """Time from each query frame to the drive's next image (the last frame: the median gap), ns."""
        times = np.asarray(self.image_times)
        if len(times) < 2:
            return {}
        gaps = np.diff(times)
        after = dict(zip(times[:-1].tolist(), gaps.tolist(), strict=True))
        return {int(t): int(after.get(int(t), np.median(gaps))) for t in (self.times or ())}

    def options_for(self, name: str) -> dict[str, Any]:
        """Options of processor ``name``: annotate's defaults, then the configured ones."""
        defaults = {"submap": {"max_points": self.config.submap_max_points,
                               "every": 1 if self.config.submap_max_points else 0}}.get(name, {})
        return {**defaults, **self.config.processor_options.get(name, {})}


def annotate_context(context: StreamContext | None, processor: str) -> AnnotateContext:
    """``context`` as annotate's, for a processor that runs only in annotate's chain; else a ``TypeError``
    naming the processor (annotate turns it into a one-line error)."""
    if not isinstance(context, AnnotateContext):
        got = "none" if context is None else type(context).__name__
        raise TypeError(f"processor {processor!r} runs in annotate's chain: it needs an AnnotateContext "
                        f"(vpr_mcap.annotate.context), got {got}; build it with explicit arguments instead")
    return context
