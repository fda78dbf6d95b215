"""One MCAP message as stored: what the reader yields and the writer copies byte for byte (a module of its own
below both, so neither imports the other)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from mcap.records import Schema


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
