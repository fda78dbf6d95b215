"""Read vpr-mcap files: decoded messages in log-time order, raw copies, metadata. All streaming.

Every open checks the file first (:mod:`vpr_mcap.io.integrity`: layout, data-section and summary CRCs,
once per file version) and every chunk's CRC as it is read, so a damaged file is refused with one
:class:`~vpr_mcap.errors.InputError` naming where, never read as wrong data.
Time windows are half-open, ``start_ns <= log_time < end_ns``, in nanoseconds.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import struct
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from google.protobuf.message import DecodeError
from mcap.exceptions import McapError
from mcap.reader import McapReader, SeekingReader
from mcap.records import Metadata
from mcap_protobuf.decoder import DecoderFactory

from vpr_mcap.errors import InputError, UnusableMessage
from vpr_mcap.io import linear
from vpr_mcap.io.integrity import check_file, chunk_label, describe_damage, verifying
from vpr_mcap.io.raw import RawMessage

if TYPE_CHECKING:
    from vpr_mcap.io.problems import MessageProblems
    from vpr_mcap.io.writer import McapWriter


# what a damaged file can make the mcap, zstd, lz4 and protobuf decoders raise
_DAMAGE = (McapError, ValueError, KeyError, IndexError, EOFError, struct.error, OverflowError, MemoryError, DecodeError)
try:  # zstandard and lz4 are optional for the mcap library
    from zstandard import ZstdError

    _DAMAGE += (ZstdError,)
except ImportError:  # pragma: no cover
    pass


class _SeekTracker:
    """A file wrapper that remembers where it was last sent: the chunk being read when decoding fails."""

    def __init__(self, stream) -> None:
        self._stream = stream
        self.last_seek = 0

    def seek(self, offset: int, whence: int = 0) -> int:
        pos = self._stream.seek(offset, whence)
        self.last_seek = pos
        return pos

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


class _Reader(SeekingReader):
    """The mcap seeking reader, reading from the start instead where the summary cannot index the file: no
    summary, no chunks or chunk indexes, channels or schemas not repeated, metadata not indexed
    (:mod:`vpr_mcap.io.linear`)."""

    def __init__(self, path: Path, stream, **options: Any) -> None:
        super().__init__(stream, **options)
        self._path = path

    def iter_messages(self, topics: Iterable[str] | str | None = None, start_time: int | None = None,
                      end_time: int | None = None, log_time_order: bool = True, reverse: bool = False, *,
                      starting_at: int | None = None, ending_before: int | None = None, **bounds: Any):
        if linear.indexed(self.get_summary()):
            return super().iter_messages(topics, start_time, end_time, log_time_order, reverse,
                                         starting_at=starting_at, ending_before=ending_before, **bounds)
        if reverse or bounds:
            raise NotImplementedError("reading a file without a chunk index: only forward, "
                                      "[starting_at, ending_before)")
        topics = [topics] if isinstance(topics, str) else topics
        start = starting_at if starting_at is not None else start_time
        end = ending_before if ending_before is not None else end_time
        return linear.iter_linear(self._path, self._stream, topics, start, end, self._validate_crcs)

    def iter_metadata(self):
        if linear.metadata_indexed(self.get_summary()):
            return super().iter_metadata()
        return (Metadata(name=name, metadata=data)
                for name, data in linear.scan(self._path, self._validate_crcs).metadata)


@contextlib.contextmanager
def open_reader(path: str | Path) -> Iterator[McapReader]:
    """An mcap reader with the protobuf decoder, on a file that passed :func:`~vpr_mcap.io.integrity.check_file`.

    Anything a damaged file makes the decoders raise in the block becomes one :class:`InputError` naming
    the chunk being read (its byte offset and log-time range). Chunk CRCs are checked unless
    :func:`~vpr_mcap.io.integrity.verification` turned them off.
    """
    path = Path(path)
    check_file(path)
    with open(path, "rb") as raw:
        stream = _SeekTracker(raw)
        reader = None
        try:
            reader = _Reader(path, stream, validate_crcs=verifying(), decoder_factories=[DecoderFactory()])
            yield reader
        except _DAMAGE as exc:
            raise InputError(path, _where_damaged(reader, stream.last_seek, exc)) from exc


def _where_damaged(reader: McapReader | None, last_seek: int, exc: BaseException) -> str:
    """``chunk 3 of 12 at byte N (log time ..) is damaged: CRC mismatch``, or the reason alone."""
    reason = describe_damage(exc)
    try:
        summary = reader.get_summary() if reader is not None else None
    except _DAMAGE:
        summary = None
    if summary is not None:
        first = summary.statistics.message_start_time if summary.statistics else None
        indexes = summary.chunk_indexes
        for i, ci in enumerate(indexes):
            if ci.chunk_start_offset <= last_seek < ci.chunk_start_offset + ci.chunk_length:
                where = chunk_label(i, len(indexes), ci.chunk_start_offset, ci.message_start_time,
                                    ci.message_end_time, first)
                return f"{where} is damaged: {reason}"
    return f"damaged near byte {last_seek}: {reason}"


class MessageDecoder:
    """Decodes raw messages of one file, one decoder per schema: protobuf ones as their classes, and the ROS 2 form
    of the project's own messages (``/vpr/*`` written into a ROS 2 log) as the same protobuf classes
    (:func:`vpr_mcap.io.sources.vpr_ros2.from_ros2`), so every reader of annotate's outputs reads both. A message
    whose bytes do not parse (in a file whose CRCs are sound: written that way) is a bad message, not a damaged
    file: with ``problems`` it is skipped there (:meth:`decode` returns None), else an :class:`InputError` names
    its topic and log time."""

    def __init__(self, path: str | Path, problems: MessageProblems | None = None) -> None:
        self.path, self.problems, self.factory = Path(path), problems, DecoderFactory()
        self.decoders: dict[int, Callable[[bytes], Any] | str] = {}  # schema id -> decoder, or why there is none

    def decode(self, raw: RawMessage) -> Any:
        if raw.schema is None:
            raise InputError(self.path, f"{raw.topic}: message has no schema to decode it with")
        if (late := raw.time_problem) is not None:
            return self._unusable(raw, late)
        decoder = self.decoders.get(raw.schema.id)
        if decoder is None:
            try:
                decoder = _project_ros2_decoder(raw) or self.factory.decoder_for(raw.message_encoding, raw.schema)
            except (McapError, DecodeError, TypeError, KeyError, ValueError) as exc:  # a schema that describes
                decoder = f"its schema {raw.schema.name!r} cannot decode it ({exc})"  # another type, or none
            if decoder is None:
                raise InputError(self.path, f"{raw.topic}: cannot decode {raw.message_encoding!r} messages")
            self.decoders[raw.schema.id] = decoder
        if isinstance(decoder, str):
            return self._unusable(raw, decoder)
        try:
            return decoder(raw.data)
        except (DecodeError, UnusableMessage) as exc:
            return self._unusable(raw, f"its {raw.schema.name} bytes do not parse ({exc})")

    def _unusable(self, raw: RawMessage, reason: str) -> None:
        """Skip the message through ``problems`` (None returned), or without them an :class:`InputError`."""
        if self.problems is None:
            raise InputError(self.path, f"{raw.topic} at {raw.log_time_ns} ns: {reason}")
        self.problems.skip(self.path, raw.topic, raw.log_time_ns, reason)

    __call__ = decode


def _project_ros2_decoder(raw: RawMessage) -> Callable[[bytes], Any] | None:
    """The decoder of a message the project wrote in its ROS 2 form (None for any other message)."""
    if raw.message_encoding != "cdr" or raw.schema is None:
        return None
    from vpr_mcap.io.sources.vpr_ros2 import PROTOBUF_TYPES, from_ros2

    if raw.schema.name not in PROTOBUF_TYPES:
        return None
    name, text = raw.schema.name, raw.schema.data.decode("utf-8", "replace")
    return lambda data: from_ros2(name, data, text)


def generic_decoder(raw: RawMessage) -> Callable[[bytes], Any] | None:
    """A decoder for ``raw``'s channel from the mcap library's decoders of any encoding installed (protobuf,
    ROS 2 CDR, ROS 1, JSON): what a topic no role takes is decoded with (None when none reads it)."""
    if raw.message_encoding == "json":
        return lambda data: json.loads(data)
    project = _project_ros2_decoder(raw)  # the /vpr/* outputs in ROS 2 as the protobuf classes every reader takes
    if project is not None:
        return project
    factories: list[Any] = [DecoderFactory()]
    for module in ("mcap_ros2.decoder", "mcap_ros1.decoder"):
        with contextlib.suppress(ImportError):
            factories.append(importlib.import_module(module).DecoderFactory())
    for factory in factories:
        decoder = factory.decoder_for(raw.message_encoding, raw.schema)
        if decoder is not None:
            return decoder
    return None


def iter_messages(
    path: str | Path,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    problems: MessageProblems | None = None,
    log_time_order: bool = True,
) -> Iterator[tuple[str, int, Any]]:
    """Yield ``(topic, log_time_ns, decoded protobuf)`` in log-time order (``log_time_order=False``: in the order
    recorded in the file), chunk by chunk. A message that does not decode is skipped through ``problems``
    (an :class:`InputError` without it; :class:`MessageDecoder`)."""
    decode = MessageDecoder(path, problems)
    for raw in iter_raw_messages(path, topics, start_ns, end_ns, log_time_order=log_time_order):
        decoded = decode(raw)
        if decoded is not None:
            yield raw.topic, raw.log_time_ns, decoded


def iter_raw_messages(
    path: str | Path,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    decode: bool = False,
    log_time_order: bool = True,
) -> Iterator[RawMessage]:
    """Yield every message as a :class:`RawMessage` in log-time order (decoded too if ``decode``;
    ``log_time_order=False``: in the order recorded in the file).

    Pass each to :meth:`McapWriter.write_raw` to copy it; e.g. annotate copies a drive this way and
    writes its own messages in between.
    """
    topics = list(topics) if topics is not None else None
    with open_reader(path) as reader:
        window = {"starting_at": start_ns, "ending_before": end_ns, "log_time_order": log_time_order}
        if decode:
            stream = reader.iter_decoded_messages(topics, **window)
        else:
            stream = ((*rec, None) for rec in reader.iter_messages(topics, **window))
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


def topic_message_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic from the summary statistics (no message is read), else from one pass over the file."""
    with open_reader(path) as reader:
        summary = reader.get_summary()
        if summary is not None and summary.statistics is not None and \
                len(summary.channels) == summary.statistics.channel_count:
            counts, channels = summary.statistics.channel_message_counts, summary.channels
        else:
            found = linear.scan(path, verifying())
            counts, channels = found.counts, found.channels
    out: dict[str, int] = {}
    for channel_id, channel in channels.items():
        out[channel.topic] = out.get(channel.topic, 0) + counts.get(channel_id, 0)
    return out


def require_topics(path: str | Path, topics: Iterable[str], purpose: str) -> None:
    """An :class:`InputError` naming the topics of ``topics`` that ``path`` has no message on."""
    topics, counts = list(topics), topic_message_counts(path)
    missing = [t for t in topics if not counts.get(t)]
    if missing:
        raise InputError(path, f"no {', '.join(missing)} messages ({purpose} needs {', '.join(topics)})")
