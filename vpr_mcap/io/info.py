"""What is in an MCAP file, from its summary and message indexes (no chunk is decompressed)."""

from __future__ import annotations

import struct
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from vpr_mcap.errors import InputError
from vpr_mcap.io.reader import metadata_records, open_reader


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


def _channel_time_ranges(path: Path, chunk_indexes) -> dict[int, tuple[int, int]]:
    """First and last log time per channel from the MessageIndex records after each chunk (not decompressed)."""
    ranges: dict[int, tuple[int, int]] = {}
    with open(path, "rb") as f:
        for chunk in chunk_indexes:
            for channel_id, offset in chunk.message_index_offsets.items():
                f.seek(offset + 9)  # opcode (1) + record length (8)
                cid, size = struct.unpack("<HI", f.read(6))
                times = np.frombuffer(f.read(size), dtype="<u8").reshape(-1, 2)[:, 0]
                if cid != channel_id or not len(times):
                    continue
                t_lo, t_hi = int(times.min()), int(times.max())
                lo, hi = ranges.get(cid, (t_lo, t_hi))
                ranges[cid] = (min(lo, t_lo), max(hi, t_hi))
    return ranges


def describe(path: str | Path) -> FileInfo:
    """Channels, counts, rates, time range and metadata of ``path``; needs the summary section."""
    path = Path(path)
    with open_reader(path) as reader:
        header = reader.get_header()
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise InputError(path, "no summary/statistics section (file not finished, or written without one)")
        metadata = metadata_records(reader)
    stats = summary.statistics
    ranges = _channel_time_ranges(path, summary.chunk_indexes)
    channels = []
    for channel_id, channel in sorted(summary.channels.items(), key=lambda kv: kv[1].topic):
        count = stats.channel_message_counts.get(channel_id, 0)
        schema = summary.schemas.get(channel.schema_id)
        lo, hi = ranges.get(channel_id, (stats.message_start_time, stats.message_end_time))
        rate = (count - 1) / ((hi - lo) / 1e9) if hi > lo and count > 1 else 0.0
        schema_name = schema.name if schema else ""
        channels.append(ChannelInfo(channel.topic, schema_name, channel.message_encoding, count, rate, lo, hi))
    return FileInfo(
        path=str(path),
        size_bytes=path.stat().st_size,
        library=header.library,
        profile=header.profile,
        messages=stats.message_count,
        chunks=stats.chunk_count,
        start_ns=stats.message_start_time,
        end_ns=stats.message_end_time,
        channels=channels,
        metadata=metadata,
    )
