"""What is in an MCAP file, from its summary and message indexes (the file's CRCs checked, no chunk decompressed);
a file whose summary cannot say (no summary, statistics, chunk or message indexes: other writers' options)
is read once from the start instead (:mod:`vpr_mcap.io.linear`) and checked against what statistics it has."""

from __future__ import annotations

import datetime as _dt
import struct
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vpr_mcap.errors import InputError
from vpr_mcap.io import linear
from vpr_mcap.io.integrity import chunk_label, verifying
from vpr_mcap.io.reader import metadata_records, open_reader

OP_MESSAGE_INDEX = 0x07
METADATA_VALUE_CHARS = 80  # a longer metadata value (a recorded configuration) is summarised; --json has it whole


def iso_utc(ns: int) -> str:
    """A log time (ns since the Unix epoch) as an ISO 8601 UTC time to the millisecond."""
    when = (_dt.datetime.fromtimestamp(ns // 1_000_000_000, _dt.UTC)
            + _dt.timedelta(microseconds=(ns % 1_000_000_000) // 1000))
    return when.isoformat(timespec="milliseconds").replace("+00:00", "Z")


@dataclass
class ChannelInfo:
    """One topic: its schema, message count, time range (ns) and mean rate over that range."""

    topic: str
    schema: str
    message_encoding: str
    messages: int
    rate_hz: float
    start_ns: int
    end_ns: int


@dataclass
class FileInfo:
    """Summary of a file: channels, time range (ns), metadata records."""

    path: str
    size_bytes: int
    library: str
    profile: str
    messages: int
    chunks: int
    start_ns: int
    end_ns: int
    channels: list[ChannelInfo] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def to_dict(self) -> dict:
        """JSON-ready dictionary (``duration_s`` included)."""
        return {**asdict(self), "duration_s": self.duration_s}

    # What a person reads (``vpr-mcap info`` without --json): seconds, rounded rates, ISO times.

    def headline(self) -> str:
        """Two lines: ``day.mcap: 3.9 MB, 1966 messages on 8 topics in 2 chunks (written by vpr-mcap)`` and
        ``9.1 s of log, 2014-12-09T13:21:02.000Z to 13:21:11.102Z``."""
        topics, chunks = len(self.channels), self.chunks
        start, end = iso_utc(self.start_ns), iso_utc(self.end_ns)
        if end[:11] == start[:11]:  # same day: the end's time only
            end = end[11:]
        return (f"{self.path}: {self.size_bytes / 1e6:.1f} MB, {self.messages} messages on {topics} "
                f"topic{'s' if topics != 1 else ''} in {chunks} chunk{'s' if chunks != 1 else ''}"
                + (f" (written by {self.library})" if self.library else "")
                + f"\n{self.duration_s:.1f} s of log, {start} to {end}")

    def channel_rows(self) -> list[tuple[str, str, str, str, str]]:
        """Per topic: topic, schema, messages, rate (Hz, 1 decimal; ``-`` for messages at one instant) and the
        span of its messages (s after the file's first message)."""
        return [(ch.topic, ch.schema, str(ch.messages), f"{ch.rate_hz:.1f}" if ch.rate_hz > 0 else "-",
                 f"{(ch.start_ns - self.start_ns) / 1e9:.1f}-{(ch.end_ns - self.start_ns) / 1e9:.1f}")
                for ch in self.channels]

    def metadata_lines(self) -> list[str]:
        """``metadata NAME: key=value, ...``; a value over :data:`METADATA_VALUE_CHARS` is shown by its length."""
        def shown(value: str) -> str:
            return value if len(value) <= METADATA_VALUE_CHARS else f"({len(value)} characters; --json shows it)"

        return [f"metadata {name}: " + ", ".join(f"{k}={shown(v)}" for k, v in data.items())
                for name, data in self.metadata.items()]


def _channel_time_ranges(path: Path, summary) -> dict[int, tuple[int, int]]:
    """First and last log time per channel from the MessageIndex records after each chunk (not decompressed).

    Each record is checked against what the (CRC-checked) summary says: its opcode, length, channel, the
    chunk's time range and uncompressed size, and in the end the message count per channel; a record that
    disagrees is named in an :class:`InputError` instead of being read as wrong times.
    """
    ranges: dict[int, tuple[int, int]] = {}
    counts: dict[int, int] = {}
    first = summary.statistics.message_start_time
    with open(path, "rb") as f:
        for i, chunk in enumerate(summary.chunk_indexes):
            where = chunk_label(i, len(summary.chunk_indexes), chunk.chunk_start_offset, chunk.message_start_time,
                                chunk.message_end_time, first)
            for channel_id, offset in chunk.message_index_offsets.items():
                f.seek(offset)
                head = f.read(1 + 8 + 2 + 4)
                if len(head) < 15:
                    raise InputError(path, f"message index at byte {offset} of {where} lies past the end of the file")
                opcode, length, cid, size = struct.unpack("<BQHI", head)
                if opcode != OP_MESSAGE_INDEX or cid != channel_id or size % 16 or length != 2 + 4 + size:
                    raise InputError(path, f"message index at byte {offset} of {where} is damaged")
                entries = np.frombuffer(f.read(size), dtype="<u8")
                if len(entries) * 8 != size:
                    raise InputError(path, f"message index at byte {offset} of {where} lies past the end of the file")
                times, offsets = entries.reshape(-1, 2).T
                if len(times) and (times.min() < chunk.message_start_time or times.max() > chunk.message_end_time
                                   or offsets.max() >= chunk.uncompressed_size):
                    raise InputError(path, f"message index at byte {offset} of {where} is damaged: entries outside "
                                           "the chunk")
                counts[cid] = counts.get(cid, 0) + len(times)
                if not len(times):
                    continue
                t_lo, t_hi = int(times.min()), int(times.max())
                lo, hi = ranges.get(cid, (t_lo, t_hi))
                ranges[cid] = (min(lo, t_lo), max(hi, t_hi))
    expected = summary.statistics.channel_message_counts  # every chunk is indexed here (messages_indexed)
    wrong = [getattr(summary.channels.get(c), "topic", f"channel {c}") for c in set(counts) | set(expected)
             if counts.get(c, 0) != expected.get(c, 0)]
    if wrong:
        raise InputError(path, "message indexes disagree with the statistics on the message count of "
                               f"{', '.join(wrong)}")
    return ranges


def _agrees(path: Path, summary, found: linear.Scan) -> None:
    """The statistics a file carries must describe the messages it holds (else it is damaged)."""
    stats = summary.statistics if summary is not None else None
    if stats is None:
        return
    wrong = [getattr(found.channels.get(c), "topic", f"channel {c}")
             for c in sorted(set(found.counts) | set(stats.channel_message_counts))
             if found.counts.get(c, 0) != stats.channel_message_counts.get(c, 0)]
    if wrong or stats.message_count != found.message_count:
        raise InputError(path, f"the statistics disagree with the messages in the file ({stats.message_count} counted, "
                               f"{found.message_count} found; on {', '.join(wrong) or 'no channel'})")


def describe(path: str | Path) -> FileInfo:
    """Channels, counts, rates, time range and metadata of ``path`` (from the summary where it can tell)."""
    path = Path(path)
    with open_reader(path) as reader:
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = metadata_records(reader)
        if summary is not None and summary.statistics is not None and linear.messages_indexed(summary):
            stats = summary.statistics
            ranges = _channel_time_ranges(path, summary)
            channels, schemas, counts = summary.channels, summary.schemas, stats.channel_message_counts
            totals = (stats.message_count, stats.chunk_count, stats.message_start_time, stats.message_end_time)
        else:
            found = linear.scan(path, verifying())
            _agrees(path, summary, found)
            ranges, channels, schemas, counts = found.ranges, found.channels, found.schemas, found.counts
            totals = (found.message_count, found.chunks, found.start_ns, found.end_ns)
    infos = []
    for channel_id, channel in sorted(channels.items(), key=lambda kv: (kv[1].topic, kv[0])):
        count = counts.get(channel_id, 0)
        schema = schemas.get(channel.schema_id)
        lo, hi = ranges.get(channel_id, totals[2:])
        rate = (count - 1) / ((hi - lo) / 1e9) if hi > lo and count > 1 else 0.0
        infos.append(ChannelInfo(channel.topic, schema.name if schema else "", channel.message_encoding, count, rate,
                                 lo, hi))
    return FileInfo(path=str(path), size_bytes=path.stat().st_size, library=header.library, profile=header.profile,
                    messages=totals[0], chunks=totals[1], start_ns=totals[2], end_ns=totals[3], channels=infos,
                    metadata=metadata)


@dataclass
class DriveInfo:
    """A drive (one file, or a rosbag2 folder's files): each file's :class:`FileInfo`, and the topic each role
    would take and why (``vpr-mcap info``)."""

    path: str
    files: list[FileInfo]
    roles: dict[str, dict[str, str]]  # role -> {"topic", "why"}
    transforms: list[str]

    def lines(self, table: Callable[[Sequence[str], list[tuple[str, ...]]], Any]) -> list[Any]:
        """What ``info`` prints: each file's headline, channel table and metadata, then the roles."""
        out: list[Any] = []
        for f in self.files:
            out += [f.headline(), table(("topic", "schema", "count", "Hz", "span (s)"), f.channel_rows()),
                    *f.metadata_lines()]
        out.append("roles (what annotate, submap and view would read; --topic ROLE=TOPIC chooses):")
        out += [f"  {role}: {choice['topic'] or '-'} ({choice['why']})" for role, choice in self.roles.items()]
        if self.transforms:
            out.append(f"  transforms: {', '.join(self.transforms)}")
        return out

    def to_dict(self) -> dict:
        first = self.files[0].to_dict() if len(self.files) == 1 else {"files": [f.to_dict() for f in self.files]}
        return {**first, "path": self.path, "roles": self.roles, "transforms": self.transforms}


def describe_drive(path: str | Path, topics: dict[str, str] | None = None) -> DriveInfo:
    """Every file of the drive at ``path`` (:func:`describe`), and its roles (an ambiguous one said, not refused)."""
    from vpr_mcap.io.sources.source import open_source

    source = open_source(path, topics, strict=False)
    files = [describe(f) for f in source.files.files]
    roles = {role.value: {"topic": c.topic or "", "why": c.why} for role, c in source.roles.choices.items()}
    transforms = [f"{t} (static)" if t in source.roles.static else t for t in source.roles.transforms]
    return DriveInfo(str(source.path), files, roles, transforms)
