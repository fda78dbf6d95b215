"""Files other writers make: when a summary cannot index a file, read it from the start, record by record.

MCAP makes chunks, chunk and message indexes, the statistics, the repeated schemas and channels, and the
summary itself optional, and other writers leave each of them out (``mcap`` Writer options
``use_chunking``, ``index_types``, ``use_statistics``, ``repeat_channels``/``repeat_schemas``, ...). The mcap
library's seeking reader then misses metadata (no metadata index), fails on a chunk whose channel the
summary does not repeat, and reads an unchunked file into memory to order it. Here :func:`indexed`,
:func:`metadata_indexed` and :func:`messages_indexed` say which parts of a summary can be trusted, and
:func:`scan` reads everything else in one pass (memoised per file version): per channel the message count
and time range, the metadata records, and whether the messages are stored in log-time order, which lets
:func:`iter_linear` stream them without holding the file in memory.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Chunk, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary

log = logging.getLogger(__name__)


def indexed(summary: Summary | None) -> bool:
    """Whether the summary indexes every chunk and repeats every channel and schema, so that messages can be
    found by seeking (what the mcap library's seeking reader assumes)."""
    if summary is None or not summary.chunk_indexes:
        return False
    stats = summary.statistics
    if stats is not None and (stats.chunk_count != len(summary.chunk_indexes)
                              or stats.channel_count != len(summary.channels)):
        return False
    if not summary.channels:
        return False
    return all(c.schema_id == 0 or c.schema_id in summary.schemas for c in summary.channels.values())


def messages_indexed(summary: Summary | None) -> bool:
    """:func:`indexed`, and every chunk that holds messages has its message indexes (per-channel log times)."""
    return summary is not None and indexed(summary) and all(
        ci.message_index_offsets or (ci.message_start_time == ci.message_end_time == 0)
        for ci in summary.chunk_indexes)


def metadata_indexed(summary: Summary | None) -> bool:
    """Whether the summary indexes every metadata record (the statistics say how many there are)."""
    if summary is None:
        return False
    if summary.statistics is None:
        return bool(summary.metadata_indexes)  # some indexed: the writer indexes metadata
    return summary.statistics.metadata_count == len(summary.metadata_indexes)


@dataclass(frozen=True)
class Scan:
    """What one pass over every record finds."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)  # channel id -> messages
    ranges: dict[int, tuple[int, int]] = field(default_factory=dict)  # channel id -> first, last log time (ns)
    metadata: tuple[tuple[str, dict[str, str]], ...] = ()
    chunks: int = 0
    in_order: bool = True  # every message's log time >= the one stored before it

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    @property
    def start_ns(self) -> int:
        return min((lo for lo, _ in self.ranges.values()), default=0)

    @property
    def end_ns(self) -> int:
        return max((hi for _, hi in self.ranges.values()), default=0)


def _records(stream, validate_crcs: bool) -> Iterator[tuple[object, bool]]:
    """Every record of the data section in file order, chunks opened: ``(record, starts a chunk)``."""
    for record in StreamReader(stream, emit_chunks=True, validate_crcs=validate_crcs).records:
        if isinstance(record, DataEnd):
            return  # the summary section only repeats what came before
        if isinstance(record, Chunk):
            yield record, True
            for inner in breakup_chunk(record, validate_crc=validate_crcs):
                yield inner, False
        else:
            yield record, False


_scanned: dict[tuple, Scan] = {}


def scan(path: str | Path, validate_crcs: bool = True) -> Scan:
    """One pass over ``path`` (memoised per device, inode, size and mtime)."""
    st = os.stat(path)
    key = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    if key in _scanned:
        return _scanned[key]
    schemas, channels, counts, ranges, metadata = {}, {}, {}, {}, []
    chunks, in_order, last = 0, True, None
    with open(path, "rb") as stream:
        for record, chunk in _records(stream, validate_crcs):
            chunks += chunk
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata):
                metadata.append((record.name, dict(record.metadata)))
            elif isinstance(record, Message):
                t, cid = record.log_time, record.channel_id
                counts[cid] = counts.get(cid, 0) + 1
                lo, hi = ranges.get(cid, (t, t))
                ranges[cid] = (min(lo, t), max(hi, t))
                in_order = in_order and (last is None or t >= last)
                last = t
    found = Scan(schemas, channels, counts, ranges, tuple(metadata), chunks, in_order)
    _scanned[key] = found
    return found


def iter_linear(path: str | Path, stream, topics: Iterable[str] | None, start_ns: int | None, end_ns: int | None,
                validate_crcs: bool) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """``(schema, channel, message)`` in log-time order, reading ``stream`` from the start: streamed when the file
    stores its messages in that order, else (rare: an unchunked file written out of order) sorted in memory."""
    wanted = set(topics) if topics is not None else None
    found = scan(path, validate_crcs)

    def selected() -> Iterator[tuple[Schema | None, Channel, Message]]:
        stream.seek(0)
        schemas, channels = {}, {}
        for record, _chunk in _records(stream, validate_crcs):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id) or found.channels[record.channel_id]
                if wanted is not None and channel.topic not in wanted:
                    continue
                if ((start_ns is not None and record.log_time < start_ns)
                        or (end_ns is not None and record.log_time >= end_ns)):
                    continue
                yield schemas.get(channel.schema_id) if channel.schema_id else None, channel, record

    if found.in_order:
        yield from selected()
        return
    log.warning("%s: its messages are not stored in log-time order and it has no chunk index to order them by: "
                "read into memory to sort them", path)
    yield from sorted(selected(), key=lambda item: item[2].log_time)
