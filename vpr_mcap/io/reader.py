"""Read vpr-mcap files: decoded messages in log-time order, raw copies, metadata. All streaming.

Time windows are half-open, ``start_ns <= log_time < end_ns``, in nanoseconds.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mcap.exceptions import McapError
from mcap.reader import McapReader, make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from vpr_mcap.errors import InputError

if TYPE_CHECKING:
    from vpr_mcap.io.writer import McapWriter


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


@contextlib.contextmanager
def open_reader(path: str | Path, validate_crcs: bool = False) -> Iterator[McapReader]:
    """An mcap reader with the protobuf decoder; a missing or non-MCAP file is an ``InputError``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such MCAP file")
    with open(path, "rb") as stream:
        try:
            yield make_reader(stream, validate_crcs=validate_crcs, decoder_factories=[DecoderFactory()])
        except (McapError, EOFError) as exc:
            raise InputError(path, f"not a readable MCAP file ({type(exc).__name__}: {exc})") from exc


def iter_messages(
    path: str | Path,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    validate_crcs: bool = False,
) -> Iterator[tuple[str, int, Any]]:
    """Yield ``(topic, log_time_ns, decoded protobuf)`` in log-time order, chunk by chunk."""
    topics = list(topics) if topics is not None else None
    with open_reader(path, validate_crcs) as reader:
        for _schema, channel, message, decoded in reader.iter_decoded_messages(
            topics, starting_at=start_ns, ending_before=end_ns, log_time_order=True
        ):
            yield channel.topic, message.log_time, decoded


def iter_raw_messages(
    path: str | Path,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    decode: bool = False,
    validate_crcs: bool = False,
) -> Iterator[RawMessage]:
    """Yield every message as a :class:`RawMessage` in log-time order (decoded too if ``decode``).

    Pass each to :meth:`McapWriter.write_raw` to copy it; e.g. annotate copies a drive this way and
    writes its own messages in between.
    """
    topics = list(topics) if topics is not None else None
    with open_reader(path, validate_crcs) as reader:
        if decode:
            stream = reader.iter_decoded_messages(topics, starting_at=start_ns, ending_before=end_ns)
        else:
            stream = ((*rec, None) for rec in reader.iter_messages(topics, starting_at=start_ns, ending_before=end_ns))
        for schema, channel, message, decoded in stream:
            yield RawMessage(
                topic=channel.topic,
                log_time_ns=message.log_time,
                publish_time_ns=message.publish_time,
                sequence=message.sequence,
                data=message.data,
                schema=schema,
                message_encoding=channel.message_encoding,
                channel_metadata=dict(channel.metadata),
                decoded=decoded,
            )


def copy_messages(
    src: str | Path,
    writer: McapWriter,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    metadata: bool = True,
) -> int:
    """Copy messages (and, if ``metadata``, all Metadata records) of ``src`` into ``writer``; returns the count."""
    if metadata:
        copy_metadata(src, writer)
    count = 0
    for raw in iter_raw_messages(src, topics, start_ns, end_ns):
        writer.write_raw(raw)
        count += 1
    return count


def metadata_records(reader: McapReader) -> dict[str, dict[str, str]]:
    """All Metadata records of an open reader by name (a later record of the same name wins)."""
    return {record.name: dict(record.metadata) for record in reader.iter_metadata()}


def list_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """All Metadata records of a file by name (a later record of the same name wins)."""
    with open_reader(path) as reader:
        return metadata_records(reader)


def read_metadata(path: str | Path, name: str) -> dict[str, str]:
    """The Metadata record ``name``; an ``InputError`` when the file has none of that name."""
    records = list_metadata(path)
    if name not in records:
        raise InputError(path, f"no metadata record {name!r} (found: {', '.join(sorted(records)) or 'none'})")
    return records[name]


def copy_metadata(src: str | Path, writer: McapWriter, skip: Iterable[str] = ()) -> None:
    """Write every Metadata record of ``src`` (except the names in ``skip``) into ``writer``."""
    skip = set(skip)
    for name, data in list_metadata(src).items():
        if name not in skip:
            writer.add_metadata(name, data)
