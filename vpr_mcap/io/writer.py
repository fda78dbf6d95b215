"""Write vpr-mcap files: the project's messages (Foxglove protobuf with embedded descriptors, or their ROS 2 form
for a ROS 2 log), copies of other files' messages byte for byte, zstd chunks, full summary.

The file appears at its target path only when the ``with`` block ends without an error (see
:mod:`vpr_mcap.io.atomic`), so an interrupted conversion never leaves a half-written MCAP behind.
"""

from __future__ import annotations

import contextlib
import functools
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as _Mcap
from mcap_protobuf.schema import build_file_descriptor_set

from vpr_mcap.io.atomic import atomic_path
from vpr_mcap.io.raw import RawMessage

PROFILE = ""  # Foxglove's protobuf convention has no registered MCAP profile
ENCODINGS = ("protobuf", "ros2")  # what the project's own messages are written as
SCHEMA_ROS2, MESSAGE_CDR = "ros2msg", "cdr"


@functools.cache
def _schema_bytes(text: str) -> bytes:
    """A schema text's bytes, one object per text (a schema registered once is found by its bytes)."""
    return text.encode()
LIBRARY = "vpr-mcap"
DEFAULT_CHUNK_SIZE = 4 * 1024 * 1024


@dataclass(frozen=True)
class Encoded:
    """One of the project's messages ready to write: its schema (name, encoding, definition), its message encoding
    and bytes (:meth:`McapWriter.encode`)."""

    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    data: bytes


class McapWriter:
    """Context manager writing one MCAP file atomically (chunk + data CRCs, statistics, indexes).

    ``write`` takes the project's protobuf messages (schema registered on first use, one per type), written as
    protobuf or, with ``encoding="ros2"``, as their ROS 2 form (:mod:`vpr_mcap.io.sources.vpr_ros2`: CDR with
    ``ros2msg`` schemas); ``write_raw`` copies a message read from another file byte for byte, schema and channel
    metadata included.
    """

    def __init__(
        self,
        path: str | Path,
        profile: str = PROFILE,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        crcs: bool = True,
        encoding: str = "protobuf",
    ) -> None:
        if encoding not in ENCODINGS:
            raise ValueError(f"unknown message encoding {encoding!r} (encodings: {', '.join(ENCODINGS)})")
        self.encoding = encoding
        self.path = Path(path)
        self._crcs = crcs  # chunk, data-section and summary CRCs (what readers verify; off only to measure them)
        self._profile = profile
        self._chunk_size = chunk_size
        self._compression = CompressionType[compression.upper()]
        self._stack: contextlib.ExitStack | None = None
        self._mcap: _Mcap | None = None
        self._schema_ids: dict[tuple[str, str, bytes], int] = {}  # (name, encoding, data) -> id
        self._descriptors: dict[str, bytes] = {}  # protobuf full name -> FileDescriptorSet bytes
        self._known: dict[tuple[str, type], int] = {}  # (topic, protobuf class) -> channel id: the hot path
        self._encoded: dict[tuple[str, str], int] = {}  # (topic, schema name) -> channel id of encoded messages
        self._channels: dict[str, tuple[int, int]] = {}  # topic -> (channel id, schema id)
        self._copied: dict[tuple[str, int], int] = {}  # (topic, schema id) -> channel id: a copy's further channels
        self.message_count = 0

    def __enter__(self) -> McapWriter:
        self._stack = contextlib.ExitStack()
        try:
            tmp = self._stack.enter_context(atomic_path(self.path))
            stream = self._stack.enter_context(open(tmp, "wb"))
            self._mcap = _Mcap(
                stream,
                chunk_size=self._chunk_size,
                compression=self._compression,
                enable_crcs=self._crcs,
                enable_data_crcs=self._crcs,
            )
            self._mcap.start(profile=self._profile, library=LIBRARY)
        except BaseException:  # an interrupt before `with` holds us: nobody would call __exit__
            self._stack.__exit__(*sys.exc_info())
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        assert self._stack is not None
        if exc_type is None:
            try:
                self._writer.finish()  # the last chunk and the summary: a full disk shows here
            except BaseException:
                self._mcap = None
                if not self._stack.__exit__(*sys.exc_info()):  # the partial removed, the error named
                    raise
                return False
        self._mcap = None
        # closes the stream, then renames it into place (no error) or deletes it (error)
        return bool(self._stack.__exit__(exc_type, exc, tb))

    @property
    def _writer(self) -> _Mcap:
        if self._mcap is None:
            raise RuntimeError("McapWriter is used outside its `with` block")
        return self._mcap

    def write(self, topic: str, message: Any, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Write a protobuf ``message`` on ``topic`` at ``log_time_ns`` (publish time defaults to it), in the
        writer's encoding."""
        if self.encoding == "protobuf":
            self.write_serialized(topic, type(message), message.SerializeToString(), log_time_ns, publish_time_ns)
        else:
            self.write_encoded(topic, self.encode(message), log_time_ns, publish_time_ns)

    def encode(self, message: Any) -> Encoded | tuple[type, bytes]:
        """``message`` as it will be written: ``(protobuf class, bytes)`` for protobuf (the schema is the class's),
        else :class:`Encoded` (what a processor's message is held as until its time comes)."""
        if self.encoding == "protobuf":
            return type(message), message.SerializeToString()
        from vpr_mcap.io.sources.vpr_ros2 import to_ros2

        schema_name, schema_text, data = to_ros2(message)
        return Encoded(schema_name, SCHEMA_ROS2, _schema_bytes(schema_text), MESSAGE_CDR, data)

    def write_encoded(self, topic: str, encoded: Encoded | tuple[type, bytes], log_time_ns: int,
                      publish_time_ns: int | None = None) -> None:
        """Write what :meth:`encode` made."""
        if isinstance(encoded, tuple):
            self.write_serialized(topic, encoded[0], encoded[1], log_time_ns, publish_time_ns)
            return
        key = (topic, encoded.schema_name)
        channel_id = self._encoded.get(key)
        if channel_id is None:
            schema_id = self._schema(encoded.schema_name, encoded.schema_encoding, encoded.schema_data)
            channel_id = self._encoded[key] = self._channel(topic, schema_id, encoded.message_encoding, {},
                                                            encoded.schema_name)
        self._add(channel_id, log_time_ns, publish_time_ns, encoded.data, 0)

    def write_serialized(self, topic: str, message_type: type, data: bytes, log_time_ns: int,
                         publish_time_ns: int | None = None) -> None:
        """Write the bytes of a ``message_type`` protobuf (what :meth:`write` writes of a message of it)."""
        channel_id = self._known.get((topic, message_type))
        if channel_id is None:
            channel_id = self._known[(topic, message_type)] = self._protobuf_channel(topic, message_type)
        self._add(channel_id, log_time_ns, publish_time_ns, data, 0)

    def _protobuf_channel(self, topic: str, message_type: type) -> int:
        """Channel of ``topic``, registering it and the message type's schema (descriptors embedded) first."""
        type_name = message_type.DESCRIPTOR.full_name
        data = self._descriptors.get(type_name)
        if data is None:
            data = self._descriptors[type_name] = build_file_descriptor_set(message_type).SerializeToString()
        schema_id = self._schema(type_name, SchemaEncoding.Protobuf, data)
        return self._channel(topic, schema_id, MessageEncoding.Protobuf, {}, type_name)

    def write_raw(self, raw: RawMessage) -> None:
        """Copy a message read by :func:`vpr_mcap.io.reader.iter_raw_messages` unchanged."""
        schema_id = 0
        if raw.schema is not None:
            schema_id = self._schema(raw.schema.name, raw.schema.encoding, raw.schema.data)
        name = raw.schema.name if raw.schema is not None else ""
        known = self._channels.get(raw.topic)
        if known is not None and known[1] != schema_id:  # the input has a second channel on the topic: copied too
            channel_id = self._copied.get((raw.topic, schema_id))
            if channel_id is None:
                channel_id = self._copied[(raw.topic, schema_id)] = self._writer.register_channel(
                    raw.topic, raw.message_encoding, schema_id, dict(raw.channel_metadata))
        else:
            channel_id = self._channel(raw.topic, schema_id, raw.message_encoding, raw.channel_metadata, name)
        self._add(channel_id, raw.log_time_ns, raw.publish_time_ns, raw.data, raw.sequence)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a Metadata record (string keys and values only, as MCAP requires)."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        """Id of this schema, registered once however many topics or copies use it."""
        key = (name, encoding, data)
        schema_id = self._schema_ids.get(key)
        if schema_id is None:
            schema_id = self._schema_ids[key] = self._writer.register_schema(name, encoding, data)
        return schema_id

    def _channel(self, topic: str, schema_id: int, encoding: str, metadata: dict[str, str], type_name: str) -> int:
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != schema_id:
                raise ValueError(f"topic {topic!r} already carries another schema, cannot write a {type_name}")
            return known[0]
        channel_id = self._writer.register_channel(topic, encoding, schema_id, dict(metadata))
        self._channels[topic] = (channel_id, schema_id)
        return channel_id

    def _add(self, channel_id: int, log_time: int, publish_time: int | None, data: bytes, sequence: int) -> None:
        log_time = int(log_time)
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time,
            data=data,
            publish_time=log_time if publish_time is None else int(publish_time),
            sequence=sequence,
        )
        self.message_count += 1
