"""ROS message definitions as a channel's schema holds them -> a rosbags type store that decodes its messages.

A ROS 2 (``ros2msg``) or ROS 1 (``ros1msg``) schema is the message's ``.msg`` text followed by every definition it
uses, each after a line of ``=`` and ``MSG: pkg/Name`` (``ros2idl``: ``IDL: pkg/msg/Name`` sections). Each channel
gets a type store of its own, made from its own text, so a custom or newer definition of a type decodes as written
(two channels may define one name differently). A dependency the text leaves out (ROS 1's ``time``, a writer that
drops ``builtin_interfaces``) is taken from rosbags' bundled definitions of the distribution.

Decoded with rosbags (Apache-2.0): measured faster than mcap-ros2-support's dynamic decoder on the messages the
project reads (docs/benchmarks.md, "Decoding ROS messages"), and one library for ROS 1, ROS 2 and IDL.
"""

from __future__ import annotations

import functools
import re
import struct
from collections.abc import Callable, Iterator
from typing import Any

from rosbags.interfaces import Nodetype
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.msg import normalize_msgtype
from rosbags.typesys.store import Typestore

from vpr_mcap.errors import UnusableMessage
from vpr_mcap.io.sources.base import UnreadableSchema
from vpr_mcap.text import one_line

SEPARATOR = "=" * 80  # what rosbags' parser expects between definitions; writers differ in the count
_SEPARATOR_LINE = re.compile(r"^={3,}[ \t]*$", re.MULTILINE)
# rosidl's IDL starts with #include lines, which rosbags' IDL grammar has no rule for; the types they name are in
# the schema's other sections (or rosbags' bundled ones)
_PREPROCESSOR_LINE = re.compile(r"^[ \t]*#.*$", re.MULTILINE)
# what a damaged or truncated message can make a generated deserializer raise besides SerdeError
_BAD_BYTES = (SerdeError, struct.error, IndexError, KeyError, TypeError, ValueError, OverflowError, UnicodeDecodeError)


def ros_type_name(schema_name: str) -> str:
    """A ROS type's name as rosbags keys it, ROS 1 or 2 alike: ``sensor_msgs/Image`` -> ``sensor_msgs/msg/Image``."""
    return normalize_msgtype(schema_name.strip())


@functools.cache
def _bundled(ros_version: int) -> Typestore:
    return get_typestore(Stores.ROS1_NOETIC if ros_version == 1 else Stores.LATEST)


def _parse(schema_name: str, text: str, encoding: str) -> dict[str, Any]:
    text = _SEPARATOR_LINE.sub(SEPARATOR, text.replace("\r\n", "\n"))
    if encoding != "ros2idl":
        return dict(get_types_from_msg(text, schema_name))
    types: dict[str, Any] = {}
    text = _PREPROCESSOR_LINE.sub("", text)
    if text.lstrip().startswith(SEPARATOR):
        for section in text.split(SEPARATOR + "\n")[1:]:
            header, _, idl = section.partition("\n")
            if not header.startswith("IDL: "):
                raise TypesysError(f"IDL section starts with {header!r}, not 'IDL: pkg/msg/Name'")
            types.update(get_types_from_idl(idl))
    else:
        types.update(get_types_from_idl(text))
    return types


def _referenced(fields: list[tuple[str, Any]]) -> Iterator[str]:
    for _name, (nodetype, desc) in fields:
        while nodetype in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            nodetype, desc = desc[0]
        if nodetype == Nodetype.NAME:
            yield desc


def typestore_for(schema_name: str, schema_data: bytes, encoding: str, ros_version: int) -> tuple[Typestore, str]:
    """A type store of the channel's own definitions (missing dependencies from rosbags' bundled ones) and the
    type's name in it; an :class:`UnreadableSchema` saying why when the text does not parse or lacks a type."""
    name = ros_type_name(schema_name)
    try:
        text = schema_data.decode("utf-8")
        types = _parse(schema_name.strip(), text, encoding)
    except (UnicodeDecodeError, TypesysError, ValueError, IndexError) as exc:
        raise UnreadableSchema(f"its {schema_name} definition does not parse ({one_line(exc)[:300]})") from None
    if name not in types:
        raise UnreadableSchema(f"its schema does not define {schema_name} (defines {', '.join(sorted(types))})")
    bundled, todo, seen = _bundled(ros_version), [name], set()
    while todo:
        current = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        if current not in types:
            if current not in bundled.fielddefs:
                raise UnreadableSchema(f"its {schema_name} definition uses {current} without defining it")
            types[current] = bundled.fielddefs[current]
        todo.extend(_referenced(types[current][1]))
    store = Typestore()
    try:
        store.register({k: types[k] for k in seen})
        store.get_msgdef(name)  # generates the (de)serializers now: a definition they cannot handle fails here
    except (TypesysError, KeyError, ValueError, SyntaxError) as exc:
        raise UnreadableSchema(f"its {schema_name} definition cannot be used ({one_line(exc)[:300]})") from None
    return store, name


def deserializer(schema_name: str, schema_data: bytes, encoding: str, ros_version: int) -> Callable[[bytes], Any]:
    """``bytes -> rosbags message`` for a channel's schema (CDR for ROS 2, ROS 1 serialization for ROS 1); a message
    whose bytes do not decode is an UnusableMessage, one line."""
    store, name = typestore_for(schema_name, schema_data, encoding, ros_version)
    return functools.partial(decode_with, store, name, schema_name, ros_version=ros_version)


def decode_with(store: Typestore, name: str, schema_name: str, data: bytes, ros_version: int = 2) -> Any:
    """One message's bytes decoded as ``name`` of ``store``; an UnusableMessage, one line, when they do not."""
    view = memoryview(data)  # rosbags slices its input: of a memoryview without copying, its arrays view the bytes
    try:
        if ros_version == 1:
            return store.deserialize_ros1(view, name)
        return store.deserialize_cdr(view, name)
    except _BAD_BYTES as exc:
        what = "ROS 1" if ros_version == 1 else "CDR"
        raise UnusableMessage(f"its {what} bytes do not decode as {schema_name} ({one_line(exc)[:200]})") from None
