"""The topics of a drive with their types: from each file's summary (no chunk read), else one pass over it.

Each topic gets its :class:`~vpr_mcap.io.sources.base.ChannelType`, the dialect that reads it, the
:class:`~vpr_mcap.io.sources.records.Kind` of record it decodes to (the roles it can take), its message count and
whether it is latched (``/tf_static``, or a ROS 2 channel offered with transient-local durability). A topic whose
channels carry two different types (across the files of a split bag, or within one file) cannot be read as one:
it keeps every type, and the role finder refuses it with one line.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Schema

from vpr_mcap import registry
from vpr_mcap.io import linear
from vpr_mcap.io.integrity import verifying
from vpr_mcap.io.reader import open_reader
from vpr_mcap.io.sources.base import ChannelType, Dialect
from vpr_mcap.io.sources.records import Kind

STATIC_TOPIC = "tf_static"  # the last level of a latched transforms topic (``/tf_static``)


@functools.cache
def dialects() -> tuple[Dialect, ...]:
    """One instance of every installed dialect plugin (``vpr_mcap.dialects``), by name."""
    return tuple(registry.load("dialect", name)() for name in registry.names("dialect"))


def dialect_of(channel: ChannelType) -> Dialect | None:
    """The installed dialect that reads ``channel`` (None: no dialect knows its encodings)."""
    return next((d for d in dialects() if d.reads(channel)), None)


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a drive: its type(s) (one, unless the topic is broken), the dialect and kind of its first type,
    how many messages it has, and whether it is latched."""

    name: str
    types: tuple[ChannelType, ...]
    messages: int
    dialect: str = ""
    kind: Kind | None = None
    static: bool = False

    @property
    def type(self) -> ChannelType:
        return self.types[0]

    @property
    def type_name(self) -> str:
        return self.types[0].schema_name

    @property
    def mixed(self) -> bool:
        """Whether channels of two different types share the topic."""
        return len(self.types) > 1


def channel_type(channel: Channel, schema: Schema | None) -> ChannelType:
    """The type of one MCAP channel (a channel without a schema: empty schema fields)."""
    if schema is None:
        return ChannelType(channel.message_encoding, "", "", b"")
    return ChannelType(channel.message_encoding, schema.name, schema.encoding, bytes(schema.data))


def _latched(channel: Channel) -> bool:
    """``/tf_static``, or a ROS 2 channel recorded with transient-local durability (rosbag2 writes the offered
    QoS profiles into the channel's metadata: ``durability: 1`` or ``transient_local``)."""
    if channel.topic.rstrip("/").rsplit("/", 1)[-1] == STATIC_TOPIC:
        return True
    qos = channel.metadata.get("offered_qos_profiles", "")
    return "durability: 1" in qos or "transient_local" in qos


def _file_channels(path: Path) -> tuple[dict[int, Channel], dict[int, Schema], dict[int, int]]:
    """Channels, schemas and message counts per channel of one file (summary, else one linear scan)."""
    with open_reader(path) as reader:  # a damaged file (found by the scan too) is one InputError naming where
        summary = reader.get_summary()
        if summary is not None and summary.statistics is not None and linear.indexed(summary):
            return summary.channels, summary.schemas, dict(summary.statistics.channel_message_counts)
        found = linear.scan(path, verifying())
        return found.channels, found.schemas, dict(found.counts)


def catalog(files: Iterable[Path]) -> dict[str, TopicInfo]:
    """Every topic of the drive made of ``files``, by name."""
    types: dict[str, list[ChannelType]] = {}
    counts: dict[str, int] = {}
    latched: dict[str, bool] = {}
    for path in files:
        channels, schemas, per_channel = _file_channels(Path(path))
        for cid, channel in channels.items():
            kind = channel_type(channel, schemas.get(channel.schema_id))
            seen = types.setdefault(channel.topic, [])
            if kind not in seen:
                seen.append(kind)
            counts[channel.topic] = counts.get(channel.topic, 0) + per_channel.get(cid, 0)
            latched[channel.topic] = latched.get(channel.topic, False) or _latched(channel)
    out = {}
    for topic, found in sorted(types.items()):
        dialect = dialect_of(found[0])
        out[topic] = TopicInfo(topic, tuple(found), counts.get(topic, 0), dialect.name if dialect else "",
                               dialect.kind_of(found[0]) if dialect else None, latched[topic])
    return out
