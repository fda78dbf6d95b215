"""Run a chain of streaming processors over one read of a drive, writing everything in log-time order.

The input is read once, in log-time order. Each message a processor reads is decoded once and given to the
processors in chain order; what a processor emits on an internal topic (``@...``) goes straight on to the
processors after it, what it emits on a file topic goes to the output. The output is a reorder buffer: a
copied or emitted message is written only when no processor can still emit anything earlier (the oldest
:meth:`~vpr_mcap.processors.base.Processor.pending_since` and the input's own time), so chunks come out in
log-time order and never overlap, and a viewer streaming the file never sees time go backwards. Messages of
one log time are written input first, then by processor in chain order, each processor's in the order it
emitted them: so the file does not depend on when a processor's results came in (a processor whose work
runs in other processes emits later, not differently).
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vpr_mcap.contract import processor_metadata
from vpr_mcap.errors import InputError
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.raw import RawMessage
from vpr_mcap.io.sources.source import LogSource, open_source
from vpr_mcap.io.writer import McapWriter
from vpr_mcap.processors.base import Emitted, Processor, is_internal

# progress(log_time_ns of the message just handled); the CLI turns it into a progress bar
Progress = Callable[[int], None]


@dataclass
class RunReport:
    """Messages read, and messages emitted per output topic."""

    read: int = 0
    emitted: dict[str, int] = field(default_factory=dict)


def check_chain(processors: Sequence[Processor]) -> None:
    """Every internal topic a processor reads is produced by a processor before it; else a ``ValueError``."""
    made: set[str] = set()
    for p in processors:
        missing = [t for t in p.topics if is_internal(t) and t not in made]
        if missing:
            makers = "nothing before it makes it" if not made else f"before it: {', '.join(sorted(made))}"
            raise ValueError(f"processor {p.name!r} reads {', '.join(missing)}, which {makers}")
        made.update(t for t in p.produces if is_internal(t))


class OrderedOutput:
    """Messages to write, held until :meth:`release` says nothing earlier can come any more."""

    def __init__(self, writer: McapWriter | None) -> None:
        self.writer = writer
        # (log time, rank: -1 input, else the emitting processor's place in the chain, arrival, raw?, message, topic)
        self._heap: list[tuple[int, int, int, bool, Any, str]] = []
        self._arrival = itertools.count()
        self.released_to = -(1 << 63)  # everything before this log time has been written

    def add_raw(self, raw: RawMessage) -> None:
        heapq.heappush(self._heap, (raw.log_time_ns, -1, next(self._arrival), True, raw, raw.topic))

    def add(self, emitted: Emitted, source: str, rank: int = 0) -> None:
        """Hold a processor's message, serialized (a protobuf object takes 3-4 times its bytes: a frame's pair
        features wait here for the LiDAR window); ``rank`` (its processor's place in the chain) orders messages
        of one time."""
        t = int(emitted.log_time_ns)
        if t < self.released_to:
            raise RuntimeError(f"processor {source!r} emitted {emitted.topic} at {t} ns, before {self.released_to} ns "
                               "which it had let pass (its pending_since was wrong)")
        if self.writer is None:
            return  # nothing is written: nothing to hold
        held = self.writer.encode(emitted.message)
        heapq.heappush(self._heap, (t, int(rank), next(self._arrival), False, held, emitted.topic))

    def release(self, before_ns: int | None = None) -> None:
        """Write every held message earlier than ``before_ns`` (all of them when None), in log-time order."""
        heap = self._heap
        while heap and (before_ns is None or heap[0][0] < before_ns):
            t, _, _, raw, message, topic = heapq.heappop(heap)
            if self.writer is None:
                continue
            if raw:
                self.writer.write_raw(message)
            else:
                self.writer.write_encoded(topic, message, t)
        if before_ns is not None:
            self.released_to = max(self.released_to, before_ns)

    def __len__(self) -> int:
        return len(self._heap)


class Chain:
    """Processors in order, each fed the topics it reads; internal emissions go to the later ones."""

    def __init__(self, processors: Sequence[Processor], output: OrderedOutput, report: RunReport) -> None:
        check_chain(processors)
        self.processors = list(processors)
        self.output, self.report = output, report

    def dispatch(self, topic: str, log_time_ns: int, message: Any, after: int = -1) -> None:
        """Give a message to every processor after index ``after`` that reads ``topic``."""
        for i in range(after + 1, len(self.processors)):
            p = self.processors[i]
            if topic in p.topics:
                self.route(p.process(topic, log_time_ns, message), i)

    def route(self, emitted: Iterable[Emitted], source: int) -> None:
        name = self.processors[source].name
        for e in emitted:
            if is_internal(e.topic):
                self.dispatch(e.topic, e.log_time_ns, e.message, after=source)
            else:
                self.report.emitted[e.topic] = self.report.emitted.get(e.topic, 0) + 1
                self.output.add(e, name, source)

    def flush(self) -> None:
        for i, p in enumerate(self.processors):
            self.route(p.flush(), i)

    def watermark(self, now_ns: int) -> int:
        """Nothing earlier than this can still be emitted: the input's time, or a processor's held input."""
        pending = [t for p in self.processors if (t := p.pending_since()) is not None]
        return min([now_ns, *pending])

    @property
    def wanted(self) -> set[str]:
        return {t for p in self.processors for t in p.topics if not is_internal(t)}


def run_processors(
    drive: str | Path | LogSource,
    output_path: str | Path | None,
    processors: Sequence[Processor],
    copy_input: bool = True,
    progress: Progress | None = None,
    until: Callable[[], bool] | None = None,
    metadata: dict[str, dict[str, str]] | None = None,
    processor_records: bool = True,
    problems: MessageProblems | None = None,
    closing_metadata: Callable[[], dict[str, dict[str, str]]] | None = None,
    encoding: str = "protobuf",
) -> RunReport:
    """Stream ``drive`` (a file or a rosbag2 folder, or the drive already opened) once through ``processors`` into
    ``output_path`` (written atomically). Each processor is bound to the drive first (:meth:`Processor.bind`).

    With ``copy_input`` every input message and metadata record is copied unchanged, so the output opens in
    a viewer with the processors' channels over the sensor data. ``output_path=None`` writes nothing (a pass
    for the processors' side effects); ``until()`` true stops the read early. ``metadata`` records are
    written as given; ``processor_records`` adds each processor's own (``vpr_mcap.<name>``); the records
    ``closing_metadata()`` returns are written after the stream (what it found: counts of skipped messages).
    ``encoding`` is what the processors' messages are written as (``protobuf``, or ``ros2`` for a ROS 2 log).
    A message the processors read that does not decode is skipped through ``problems`` (an error without).
    """
    source = drive if isinstance(drive, LogSource) else open_source(drive)
    if output_path is not None and any(f.resolve() == Path(output_path).resolve() for f in source.files.files):
        raise InputError(output_path, "output must differ from the input file")
    for p in processors:
        p.bind(source, problems if problems is not None else MessageProblems())
    report = RunReport()
    if output_path is None:
        _stream(source, processors, None, copy_input, progress, until, report, problems)
        return report
    with McapWriter(output_path, encoding=encoding) as writer:
        if copy_input:
            for name, record in source.metadata().items():
                writer.add_metadata(name, record)
        for name, record in (metadata or {}).items():
            writer.add_metadata(name, record)
        for p in processors if processor_records else ():
            if meta := p.metadata():
                writer.add_metadata(processor_metadata(p.name), meta)
        _stream(source, processors, writer, copy_input, progress, until, report, problems)
        for name, record in (closing_metadata() if closing_metadata else {}).items():
            writer.add_metadata(name, record)
    return report


def _stream(source: LogSource, processors: Sequence[Processor], writer: McapWriter | None, copy_input: bool,
            progress: Progress | None, until: Callable[[], bool] | None, report: RunReport,
            problems: MessageProblems | None) -> None:
    output = OrderedOutput(writer)
    chain = Chain(processors, output, report)
    wanted = chain.wanted
    for raw in source.raw_messages(None if copy_input else sorted(wanted)):
        report.read += 1
        if copy_input:
            output.add_raw(raw)
        if raw.topic in wanted and (message := source.decode(raw, problems)) is not None:
            chain.dispatch(raw.topic, raw.log_time_ns, message)
        output.release(chain.watermark(raw.log_time_ns))
        if progress is not None:
            progress(raw.log_time_ns)
        if until is not None and until():
            break
    chain.flush()
    output.release()
