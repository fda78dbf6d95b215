"""The streaming stage interface: consume messages in log-time order, emit messages, flush at the end.

A processor names the topics it reads; the runner (:mod:`vpr_mcap.processors.runner`) decodes only those,
copies the input through, and writes whatever processors emit, in log-time order. Topics starting with
``@`` carry Python objects from one processor to the next and are never written: the submap processor
emits every synchronised :class:`~vpr_mcap.io.sync.CameraFrame` on :data:`FRAMES`, annotate's frame
processor a prepared frame (features, boxes, 3-D points) on :data:`PREPARED`, its matches processor a
query frame's verified pairs on :data:`PAIRS` (in batches: ``first`` and ``total`` say which); any
processor later in the chain can read them.

A processor that holds input back (a frame waiting for its LiDAR window) says how far back its next
emission may lie (:meth:`Processor.pending_since`), so the runner can hold the copied messages until
then and write every chunk in log-time order. Third-party processors register a class in the
``vpr_mcap.processors`` entry-point group (:mod:`vpr_mcap.registry`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Collection, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vpr_mcap.io.poses import DrivePoses
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.sources.source import LogSource
from vpr_mcap.io.sync import FrameSynchroniser, SyncConfig, synchroniser_for

INTERNAL = "@"  # topics starting with this carry Python objects between processors; never written
FRAMES = "@frames"  # vpr_mcap.io.sync.CameraFrame, at the image's log time
PREPARED = "@prepared"  # vpr_mcap.annotate.frames.PreparedFrame of a query frame
PAIRS = "@pairs"  # vpr_mcap.annotate.verify.QueryPairs: a query frame and a batch of its verified pairs


def is_internal(topic: str) -> bool:
    """True for a topic between processors (``@...``), False for one written to the output."""
    return topic.startswith(INTERNAL)


@dataclass
class StreamContext:
    """What the processors of a chain built by name share: the drive streamed (its roles found), how its frames
    are synchronised (with its pose track, as stored, when already read), which frames matter (None: all) and
    where the messages that cannot be used are reported (:mod:`vpr_mcap.io.problems`)."""

    source: LogSource
    sync: SyncConfig
    poses: DrivePoses | None = None
    times: Collection[int] | None = None
    problems: MessageProblems = field(default_factory=MessageProblems)

    @property
    def path(self) -> Path:
        return self.source.path

    def synchroniser(self) -> FrameSynchroniser:
        return synchroniser_for(self.source, self.sync, self.poses, self.problems)


@dataclass
class Emitted:
    """A message a processor produced: written on ``topic`` at ``log_time_ns`` (may be earlier than the
    message that triggered it, e.g. a frame held back until its LiDAR window was complete, but never
    earlier than the processor's :meth:`~Processor.pending_since` said before)."""

    topic: str
    log_time_ns: int
    message: Any  # a protobuf message (foxglove.* or vpr.*), or any object on an internal topic


class Processor(ABC):
    """One streaming stage. Subclasses set ``name``, ``topics`` (and ``produces``) and implement
    :meth:`process`.

    What a processor reads and makes is declared, never inferred from its name: the chain is wired from
    ``topics`` and ``produces`` (what a processor reads must be made before it), and annotate reads
    ``needs_image`` and ``report_step``. Each has a default, so a processor written before they existed runs
    as it did: it needs no image and counts toward no step.
    """

    name: str = "processor"
    topics: tuple[str, ...] = ()  # topics this processor wants to see (decoded), internal ones included
    produces: tuple[str, ...] = ()  # topics it emits (the runner checks that what a processor reads is made)
    # reads the stored image of the reference frames of ``@pairs`` (``PreparedFrame.stored``): annotate then
    # keeps each reference frame's image beside its features; when no processor of the chain says so, a
    # reference frame loaded back from a disk cache comes without it (None)
    needs_image: bool = False
    # the step of annotate's report (``seconds``: "frames", "pairs") the processor's ``seconds`` attribute, its
    # jobs' work, counts toward; None: none
    report_step: str | None = None
    # reads one method's ``@prepared`` but makes the same output whichever method's it reads (a frame's boxes): in
    # an annotate run of several matchers it runs once, on the first method's (vpr_mcap.annotate.lanes)
    method_independent: bool = False

    @classmethod
    def create(cls, context: StreamContext | None = None, **options: Any) -> Processor:
        """Build from options when a chain is configured by name; ``context`` is what the chain shares (a
        :class:`StreamContext`; annotate gives its :class:`~vpr_mcap.annotate.context.AnnotateContext`, with its
        drives, frames, pairs and stage). Default: ``cls(**options)``."""
        return cls(**options)

    def bind(self, source: LogSource, problems: MessageProblems) -> None:
        """Called by the runner before the stream, with the drive it reads (its roles found): a processor whose
        ``topics`` depend on the drive sets them here. Default: nothing."""
        return None

    @abstractmethod
    def process(self, topic: str, log_time_ns: int, message: Any) -> Iterable[Emitted]:
        """Consume one message of :attr:`topics`; return the messages it completes (often none)."""

    def flush(self) -> Iterable[Emitted]:
        """End of input: return everything still held back."""
        return ()

    def pending_since(self) -> int | None:
        """The earliest log time a later emission may have (None: it emits only at the time of the input it
        is given); the runner writes nothing from that time on until it has moved past."""
        return None

    def metadata(self) -> dict[str, str]:
        """Configuration to record in the output's ``vpr_mcap.<name>`` metadata (empty: none)."""
        return {}
