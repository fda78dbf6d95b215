"""The dialect interface: which channels a dialect reads, what kind of record each type is, and its decoder.

A dialect is a plugin of the ``vpr_mcap.dialects`` entry-point group (:mod:`vpr_mcap.registry`): a class with a
``name`` and the three methods of :class:`Dialect`. The reader asks every installed dialect whether it reads a
channel (by the channel's message encoding and its schema's encoding), asks that one the channel's
:class:`~vpr_mcap.io.sources.records.Kind` (by the schema's type name: the role a topic can have), and builds the
channel's decoder once. A decoder turns one message's bytes into one record, or raises
:class:`~vpr_mcap.errors.UnusableMessage` saying why it cannot (the message is then skipped with a warning naming
its topic and log time, an error under ``--strict``); it never allocates much more than the message's own size.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from vpr_mcap.io.sources.records import Kind, Record

# one message's bytes -> its record (an UnusableMessage when it cannot be used)
Decoder = Callable[[bytes], Record]


@dataclass(frozen=True)
class ChannelType:
    """What a channel's messages are: the MCAP channel's ``message_encoding`` (``cdr``, ``ros1``, ``protobuf``,
    ``json``) and its schema's ``name``, ``encoding`` (``ros2msg``, ``ros2idl``, ``ros1msg``, ``protobuf``,
    ``jsonschema``) and ``data`` (the definition text or descriptor set)."""

    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes


class UnreadableSchema(ValueError):
    """A channel's schema does not parse or does not describe the type it names: none of its messages can be
    decoded (the reader says so once, naming the topic)."""


class Dialect(Protocol):
    """One log dialect (``foxglove-protobuf``, ``ros2``, ``ros1``, ``foxglove-json``)."""

    name: str

    def reads(self, channel: ChannelType) -> bool:
        """Whether ``channel``'s encodings are this dialect's (whatever its type)."""
        ...

    def kind_of(self, channel: ChannelType) -> Kind | None:
        """The kind of record ``channel``'s type decodes to, or None for a type no role takes."""
        ...

    def decoder(self, channel: ChannelType) -> Decoder:
        """The decoder of ``channel``'s messages (built once per channel); an :class:`UnreadableSchema` when its
        schema does not parse."""
        ...
