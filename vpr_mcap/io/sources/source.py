"""One drive opened for reading, whatever wrote it: its files, topics, roles, and a decoder per channel type.

:func:`open_source` resolves what the user named (an ``.mcap`` file or a rosbag2 folder, :mod:`vpr_mcap.io.bag`),
reads each file's summary once (:mod:`~vpr_mcap.io.sources.catalog`), finds the role of each topic
(:mod:`~vpr_mcap.io.sources.roles`) and then streams messages: raw (to copy them byte for byte) or decoded, each
role topic's message into its typed record (:mod:`~vpr_mcap.io.sources.records`) by its dialect's decoder, any
other topic by the mcap library's decoders. A message that cannot be decoded is skipped through the run's
:class:`~vpr_mcap.io.problems.MessageProblems` (a warning naming topic and log time; an error under ``--strict``).
"""

from __future__ import annotations

import dataclasses
import functools
import heapq
import logging
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vpr_mcap.errors import InputError, UnusableMessage
from vpr_mcap.io import index
from vpr_mcap.io.bag import LogFiles, log_files
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.raw import RawMessage
from vpr_mcap.io.reader import iter_raw_messages, list_metadata, open_reader
from vpr_mcap.io.sources.base import ChannelType, Decoder, UnreadableSchema
from vpr_mcap.io.sources.catalog import TopicInfo, catalog, dialect_of
from vpr_mcap.io.sources.images import is_depth_encoding
from vpr_mcap.io.sources.records import Image, Kind, Record, Transforms
from vpr_mcap.io.sources.roles import NATIVE_TOPICS, AmbiguousRole, Roles, choose_roles
from vpr_mcap.text import NOTICE

log = logging.getLogger(__name__)
MESSAGE_MAX_BYTES = 1 << 30  # a rosbag2 message compressed on its own decompresses to at most this


def _stamped(record: Record, log_time_ns: int) -> Record:
    """The record with its time: its own stamp, or the log time where the message carries none."""
    if isinstance(record, Transforms):
        if all(tf.stamp_ns is not None for tf in record.transforms):
            return record
        return Transforms(tuple(tf if tf.stamp_ns is not None else dataclasses.replace(tf, stamp_ns=int(log_time_ns))
                                for tf in record.transforms))
    if record.stamp_ns is None:
        return dataclasses.replace(record, stamp_ns=int(log_time_ns))
    return record


@dataclass(eq=False)  # one drive opened is one object: hashed by identity
class LogSource:
    """A drive: :attr:`files`, its :attr:`topics` (types, kinds, counts) and :attr:`roles`."""

    files: LogFiles
    topics: dict[str, TopicInfo]
    roles: Roles
    _decoders: dict[ChannelType, Decoder | str] = field(default_factory=dict, repr=False)
    _generic: dict[ChannelType, Any] = field(default_factory=dict, repr=False)
    # the decoder of each schema object the reader yields (one per file and schema: the hot path keys by identity,
    # the schema held so that its id is not reused)
    _by_schema: dict[tuple[str, int], tuple[Any, Decoder | str]] = field(default_factory=dict, repr=False)

    @property
    def path(self) -> Path:
        """What names the drive: the bag folder, or the one file."""
        return self.files.path

    @property
    def name(self) -> str:
        return self.files.name

    def __str__(self) -> str:
        return str(self.path)

    # ------------------------------------------------------------------ what is in it

    def message_counts(self) -> dict[str, int]:
        return {t.name: t.messages for t in self.topics.values()}

    def metadata(self) -> dict[str, dict[str, str]]:
        """Every Metadata record of every file (a later file's record of the same name wins)."""
        out: dict[str, dict[str, str]] = {}
        for f in self.files.files:
            out.update(list_metadata(f))
        return out

    def time_range(self) -> tuple[int, int]:
        """First and last log time of the drive (its files' statistics; (0, 0) where they have none)."""
        ranges = []
        for f in self.files.files:
            with open_reader(f) as reader:
                summary = reader.get_summary()
            stats = summary.statistics if summary is not None else None
            if stats is not None and stats.message_count:
                ranges.append((stats.message_start_time, stats.message_end_time))
        return (min(r[0] for r in ranges), max(r[1] for r in ranges)) if ranges else (0, 0)

    def log_times(self, topic: str) -> np.ndarray:
        """Sorted log times of every message on ``topic``, from the message indexes."""
        parts = [index.topic_log_times(f, topic) for f in self.files.files]
        return np.sort(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)

    @functools.cached_property
    def content_id(self) -> str:
        """Names the drive's content, not its path (a copy or move keeps it): :attr:`LogFiles.content_id`."""
        return self.files.content_id

    def kind(self, topic: str) -> Kind | None:
        found = self.topics.get(topic)
        return found.kind if found is not None else None

    # ------------------------------------------------------------------ reading

    def raw_messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                     end_ns: int | None = None, log_time_order: bool = True) -> Iterator[RawMessage]:
        """Every message (of ``topics``) as stored, in log-time order across the drive's files (file by file in
        recording order with ``log_time_order=False``)."""
        topics = list(topics) if topics is not None else None
        streams = [iter_raw_messages(f, topics, start_ns, end_ns, log_time_order=log_time_order)
                   for f in self.files.files]
        if len(streams) == 1:
            return streams[0]
        if not log_time_order:
            return (raw for stream in streams for raw in stream)
        return heapq.merge(*streams, key=lambda raw: raw.log_time_ns)

    def _payload(self, raw: RawMessage) -> bytes:
        """The message's bytes, decompressed where rosbag2 compressed each message on its own."""
        if self.files.message_compression != "zstd":
            return raw.data
        import zstandard

        try:
            return zstandard.ZstdDecompressor().decompress(raw.data, max_output_size=MESSAGE_MAX_BYTES)
        except zstandard.ZstdError as exc:
            raise UnusableMessage(f"its zstd-compressed bytes do not decompress ({exc})") from None

    def _decoder(self, raw: RawMessage) -> Decoder:
        key = (raw.message_encoding, id(raw.schema))
        held = self._by_schema.get(key)
        if held is None:
            held = self._by_schema[key] = (raw.schema, self._decoder_of(raw))
        found = held[1]
        if isinstance(found, str):
            raise UnusableMessage(found)
        return found

    def _decoder_of(self, raw: RawMessage) -> Decoder | str:
        """The decoder of ``raw``'s channel type, or why there is none (built once per type)."""
        kind = ChannelType(raw.message_encoding, raw.schema.name if raw.schema else "",
                           raw.schema.encoding if raw.schema else "", bytes(raw.schema.data) if raw.schema else b"")
        found = self._decoders.get(kind)
        if found is None:
            dialect = dialect_of(kind)
            if dialect is None:
                found = f"no installed dialect reads {kind.message_encoding!r} messages of schema {kind.schema_name!r}"
            else:
                try:
                    found = dialect.decoder(kind)
                except UnreadableSchema as exc:
                    found = f"its {kind.schema_name} schema does not parse ({exc})"
            self._decoders[kind] = found
        return found

    def record(self, raw: RawMessage) -> Record:
        """The typed record of one message of a role topic (an :class:`UnusableMessage` saying why not)."""
        return _stamped(self._decoder(raw)(self._payload(raw)), raw.log_time_ns)

    def decode(self, raw: RawMessage, problems: MessageProblems | None = None) -> Any:
        """A message of a topic of a kind a role takes as its record, of any other topic as the mcap library's
        decoders give it (a protobuf message, a ROS message object); None when it cannot be used (reported
        through ``problems``: without them an :class:`InputError`)."""
        try:
            if (late := raw.time_problem) is not None:
                raise UnusableMessage(late)
            if self.kind(raw.topic) is not None:
                return self.record(raw)
            return self._generic_decode(raw)
        except UnusableMessage as exc:
            if problems is None:
                raise InputError(self.path, f"{raw.topic} at {raw.log_time_ns} ns: {exc}") from None
            problems.skip(self.path, raw.topic, raw.log_time_ns, str(exc))
            return None

    def _generic_decode(self, raw: RawMessage) -> Any:
        from vpr_mcap.io.reader import generic_decoder

        key = ChannelType(raw.message_encoding, raw.schema.name if raw.schema else "",
                          raw.schema.encoding if raw.schema else "", bytes(raw.schema.data) if raw.schema else b"")
        decoder = self._generic.get(key)
        if decoder is None:
            decoder = self._generic[key] = generic_decoder(raw)
        if decoder is None:
            raise UnusableMessage(f"cannot decode {raw.message_encoding!r} messages")
        try:
            return decoder(self._payload(raw))
        except Exception as exc:  # each library's own error for bytes that do not parse
            raise UnusableMessage(f"its {raw.schema.name if raw.schema else ''} bytes do not parse "
                                  f"({type(exc).__name__}: {exc})") from None

    def records(self, topics: Iterable[str] | None = None, problems: MessageProblems | None = None,
                log_time_order: bool = True) -> Iterator[tuple[str, int, Any]]:
        """``(topic, log_time_ns, decoded)`` of every usable message of ``topics`` (default: the roles')."""
        wanted = list(topics) if topics is not None else self.roles.topics
        for raw in self.raw_messages(wanted, log_time_order=log_time_order):
            decoded = self.decode(raw, problems)
            if decoded is not None:
                yield raw.topic, raw.log_time_ns, decoded

    # ------------------------------------------------------------------ images

    def is_depth(self, topic: str) -> bool:
        """Whether the first message of an image topic holds depth values, not a camera's image."""
        for raw in self.raw_messages([topic]):
            try:
                record = self.record(raw)
            except UnusableMessage:
                return False
            return isinstance(record, Image) and not record.compressed and is_depth_encoding(record.encoding)
        return False


def open_source(path: str | Path | LogFiles, topics: Mapping[str, str] | None = None,
                strict: bool = True) -> LogSource:
    """The drive at ``path`` with its roles found (``topics``: the user's by role name); an :class:`InputError`
    naming the drive when a role is ambiguous (``strict`` false: left without a topic), a named topic is wrong,
    or a file cannot be read."""
    files = path if isinstance(path, LogFiles) else log_files(path)
    info = catalog(files.files)
    source = LogSource(files, info, Roles({}, (), frozenset()))
    try:
        source.roles = choose_roles(info, topics, source.is_depth, strict)
    except (AmbiguousRole, ValueError) as exc:
        raise InputError(files.path, str(exc)) from None
    return source


def announce_roles(source: LogSource) -> None:
    """Say which topic each role took, one notice line per drive (every run shows it, not only with -v), where
    that is news: a drive whose roles are all on vpr-mcap's own topics (a converted drive) is logged at -v."""
    chosen = ", ".join(f"{role} {c.topic}" for role, c in source.roles.choices.items() if c.topic is not None)
    native = all(c.topic in (None, NATIVE_TOPICS.get(role)) for role, c in source.roles.choices.items())
    log.log(logging.INFO if native else NOTICE, "%s: %s", source.path, chosen or "no topic of any role")
