"""One MCAP message as stored: what the reader yields and the writer copies byte for byte (a module of its own
below both, so neither imports the other)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from mcap.records import Schema

INT64_MAX = (1 << 63) - 1  # the latest log time (ns) the tools hold: numpy's, protobuf's and the Parquet int64


@dataclass
class RawMessage:
    """One message as stored: bytes plus what is needed to write it again unchanged."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    schema: Schema | None
    message_encoding: str
    channel_metadata: dict[str, str] = field(default_factory=dict)
    decoded: Any = None  # the decoded protobuf when asked for (``decode=True``), else None

    @property
    def time_problem(self) -> str | None:
        """Why this message's log time cannot be used (MCAP's times are unsigned 64-bit; the tools' are int64
        nanoseconds), or None: the reason its message is skipped, by every reader."""
        if self.log_time_ns > INT64_MAX:
            return f"log time {self.log_time_ns} ns is beyond the int64 nanoseconds (year 2262) a time can be here"
        return None
