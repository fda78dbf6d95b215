"""The project's outputs as ROS 2 messages, and back: what annotate writes into a ROS 2 log, what export, view and
score read from one.

| protobuf (``--annotation-encoding protobuf``) | ROS 2 (``ros2``) |
|---|---|
| ``foxglove.ImageAnnotations`` | ``foxglove_msgs/msg/ImageAnnotations`` |
| ``foxglove.CompressedImage`` | ``sensor_msgs/msg/CompressedImage`` (``timestamp`` -> ``header.stamp``) |
| ``foxglove.PointCloud`` (identity pose) | ``sensor_msgs/msg/PointCloud2`` (one row, the same fields and bytes) |
| ``vpr.PairFeatures`` | ``vpr_mcap_msgs/msg/PairFeatures`` (field for field, with ``StageFeatures``) |

The ``.msg`` definitions are package data (``vpr_mcap/io/sources/msg/<package>/msg/``): written from the published
field lists of ``sensor_msgs`` and Foxglove's ``foxglove_msgs``; ``vpr_mcap_msgs`` is a complete ROS 2 package
(``package.xml``, ``CMakeLists.txt``) that ``colcon build`` turns into the types ``ros2 bag play`` needs. A
schema text is the definition followed by every definition it uses, depth first, each after a line of 80 ``=``
and ``MSG: pkg/Name``, as rosbag2 writes them, so Foxglove, rosbags and mcap-ros2-support decode them.

A protobuf sub-message whose fields are all zero comes back absent (ROS has no presence): for what annotate writes
(timestamps, colours, positions that are set or not at all) the protobuf bytes round-trip unchanged.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import Message
from rosbags.interfaces import Nodetype
from rosbags.typesys import get_types_from_msg
from rosbags.typesys.store import Typestore

from vpr_mcap.errors import UnusableMessage
from vpr_mcap.io.codecs import pointcloud_dtype
from vpr_mcap.io.sources.clouds import POINTFIELD_TYPES
from vpr_mcap.io.sources.ros_types import decode_with, typestore_for
from vpr_mcap.messages import CompressedImage, ImageAnnotations, PackedElementField, PairFeatures, PointCloud

DEFINITIONS = Path(__file__).parent / "msg"  # <package>/msg/<Name>.msg
SEPARATOR = "=" * 80
TIME = "builtin_interfaces/msg/Time"

# protobuf full name -> ROS 2 type, and back
ROS2_TYPES = {
    "foxglove.ImageAnnotations": "foxglove_msgs/msg/ImageAnnotations",
    "foxglove.CompressedImage": "sensor_msgs/msg/CompressedImage",
    "foxglove.PointCloud": "sensor_msgs/msg/PointCloud2",
    "vpr.PairFeatures": "vpr_mcap_msgs/msg/PairFeatures",
}
PROTOBUF_TYPES = {ros: proto for proto, ros in ROS2_TYPES.items()}
_PROTOBUF_CLASSES: dict[str, type[Message]] = {"foxglove.ImageAnnotations": ImageAnnotations,
                                               "foxglove.CompressedImage": CompressedImage,
                                               "foxglove.PointCloud": PointCloud, "vpr.PairFeatures": PairFeatures}
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
               "int64", "uint64", "string", "wstring"}
_FIELD = re.compile(r"^\s*([A-Za-z][\w/]*)(?:<=\d+)?(?:\[[^\]]*\])?\s+([A-Za-z]\w*)\s*(?:#.*)?$")


def definition(ros_type: str) -> str:
    """The ``.msg`` text of a ROS 2 type the project ships (``foxglove_msgs/msg/Color``)."""
    package, _, name = ros_type.split("/")
    return (DEFINITIONS / package / "msg" / f"{name}.msg").read_text()


def _dependencies(ros_type: str) -> Iterator[str]:
    """The message types ``ros_type``'s fields use, in the order of its definition."""
    package = ros_type.split("/")[0]
    for line in definition(ros_type).splitlines():
        match = _FIELD.match(line)
        if match is None or match.group(1) in _PRIMITIVES:
            continue
        base = match.group(1)
        dep_package, _, dep_name = base.rpartition("/")
        yield f"{dep_package or package}/msg/{dep_name}"


def schema_text(ros_type: str) -> str:
    """The complete ``ros2msg`` schema of ``ros_type``: its definition, then each definition it uses (depth first,
    once each) after a separator line and ``MSG: pkg/Name``."""
    order: list[str] = []

    def visit(name: str) -> None:
        for dep in _dependencies(name):
            if dep not in order:
                order.append(dep)
                visit(dep)

    visit(ros_type)
    parts = [definition(ros_type)]
    for dep in order:
        package, _, name = dep.split("/")
        parts.append(f"{SEPARATOR}\nMSG: {package}/{name}\n{definition(dep)}")
    return "".join(parts)


@functools.cache
def _store() -> Typestore:
    """The type store of the project's ROS 2 outputs, made from the schema texts it writes."""
    types: dict[str, Any] = {}
    for ros_type in ROS2_TYPES.values():
        types.update(get_types_from_msg(schema_text(ros_type), ros_type))
    store = Typestore()
    store.register(types)
    return store


# -------------------------------------------------------------------------- protobuf <-> ROS, field by field


def _fields(store: Typestore, ros_type: str) -> list[tuple[str, Any]]:
    return store.fielddefs[ros_type][1]


def _to_ros(store: Typestore, ros_type: str, msg: Message) -> Any:
    """The rosbags message of ``ros_type`` holding protobuf ``msg``'s fields of the same names; a ValueError for a
    field set in ``msg`` that the ROS type has not (it would be lost)."""
    fields = _fields(store, ros_type)
    names = {name for name, _ in fields}
    lost = [f.name for f, _ in msg.ListFields() if f.name not in names]
    if lost:
        raise ValueError(f"{msg.DESCRIPTOR.full_name} sets {', '.join(lost)}, which {ros_type} has no field for")
    return store.types[ros_type](**{name: _value_to_ros(store, kind, getattr(msg, name)) for name, kind in fields})


def _value_to_ros(store: Typestore, kind: tuple[Any, Any], value: Any) -> Any:
    nodetype, desc = kind
    if nodetype == Nodetype.BASE:
        return value
    if nodetype == Nodetype.NAME:
        if desc == TIME:
            return store.types[TIME](sec=int(value.seconds), nanosec=int(value.nanos))
        return _to_ros(store, desc, value)
    inner, _count = desc
    if inner[0] == Nodetype.BASE:
        typ = inner[1][0]
        if typ == "uint8" and isinstance(value, bytes):
            return np.frombuffer(value, dtype=np.uint8)
        return list(value) if typ in ("string", "wstring") else np.array(list(value), dtype=_numpy_type(typ))
    return [_value_to_ros(store, inner, item) for item in value]


def _numpy_type(ros_base: str) -> np.dtype:
    return np.dtype({"bool": "bool", "byte": "uint8", "char": "uint8"}.get(ros_base, ros_base))


def _from_ros(store: Typestore, ros_type: str, obj: Any, msg: Message) -> None:
    """Fill protobuf ``msg`` from the rosbags message ``obj`` of ``ros_type`` (fields of the same names)."""
    for name, (nodetype, desc) in _fields(store, ros_type):
        value = getattr(obj, name)
        if nodetype == Nodetype.BASE:
            setattr(msg, name, value.item() if isinstance(value, np.generic) else value)
        elif nodetype == Nodetype.NAME:
            sub = type(getattr(msg, name))()
            if desc == TIME:
                sub.seconds, sub.nanos = int(value.sec), int(value.nanosec)
            else:
                _from_ros(store, desc, value, sub)
            if sub.ListFields():  # all zero: left absent (ROS has no presence)
                getattr(msg, name).CopyFrom(sub)
        else:
            (inner_type, inner_desc), _count = desc
            target = getattr(msg, name)
            if inner_type == Nodetype.BASE and inner_desc[0] == "uint8" and isinstance(target, bytes):
                setattr(msg, name, bytes(value))
            elif inner_type == Nodetype.BASE:
                target.extend(value.tolist() if isinstance(value, np.ndarray) else value)
            else:
                for item in value:
                    _from_ros(store, inner_desc, item, target.add())


# ------------------------------------------------------------------------------ the types that differ


def _header(store: Typestore, timestamp: Any, frame_id: str) -> Any:
    types = store.types
    return types["std_msgs/msg/Header"](stamp=types[TIME](sec=int(timestamp.seconds), nanosec=int(timestamp.nanos)),
                                        frame_id=frame_id)


def _compressed_image_to_ros(store: Typestore, msg: Any) -> Any:
    return store.types["sensor_msgs/msg/CompressedImage"](header=_header(store, msg.timestamp, msg.frame_id),
                                                          format=msg.format,
                                                          data=np.frombuffer(msg.data, dtype=np.uint8))


def _compressed_image_from_ros(obj: Any) -> CompressedImage:
    msg = CompressedImage(frame_id=obj.header.frame_id, format=obj.format, data=bytes(obj.data))
    msg.timestamp.seconds, msg.timestamp.nanos = int(obj.header.stamp.sec), int(obj.header.stamp.nanosec)
    return msg


# foxglove.PackedElementField type <-> sensor_msgs/PointField datatype (the integer types are numbered differently)
_ROS_DATATYPE = {PackedElementField.INT8: 1, PackedElementField.UINT8: 2, PackedElementField.INT16: 3,
                 PackedElementField.UINT16: 4, PackedElementField.INT32: 5, PackedElementField.UINT32: 6,
                 PackedElementField.FLOAT32: 7, PackedElementField.FLOAT64: 8}
_FOXGLOVE_TYPE = {ros: foxglove for foxglove, ros in _ROS_DATATYPE.items()}


def _moves_points(msg: Any) -> bool:
    """Whether a PointCloud's pose moves its points (absent, or position 0 and orientation w = 1: it does not)."""
    if not msg.HasField("pose"):
        return False
    p, q = msg.pose.position, msg.pose.orientation
    return (p.x, p.y, p.z, q.x, q.y, q.z, q.w) != (0, 0, 0, 0, 0, 0, 1)


def _point_cloud_to_ros(store: Typestore, msg: Any) -> Any:
    if _moves_points(msg):
        raise ValueError("a foxglove.PointCloud with a pose other than the identity has no PointCloud2 form "
                         "(PointCloud2 has no pose): write its points in its frame")
    pointcloud_dtype(msg)  # the layout fits together (an UnusableMessage otherwise)
    types = store.types
    point_field = types["sensor_msgs/msg/PointField"]
    fields: list[Any] = [point_field(name=f.name, offset=int(f.offset), datatype=_ROS_DATATYPE[f.type], count=1)
                         for f in msg.fields]
    width = len(msg.data) // msg.point_stride
    return types["sensor_msgs/msg/PointCloud2"](
        header=_header(store, msg.timestamp, msg.frame_id), height=1, width=width, fields=fields,
        is_bigendian=False, point_step=int(msg.point_stride), row_step=int(msg.point_stride) * width,
        data=np.frombuffer(msg.data, dtype=np.uint8), is_dense=False)


def _point_cloud_from_ros(obj: Any) -> PointCloud:
    """A PointCloud2 as a ``foxglove.PointCloud`` of the same fields (rows packed, identity pose written in full)."""
    if obj.is_bigendian:
        raise UnusableMessage("big-endian PointCloud2 has no foxglove.PointCloud form (its fields are little-endian)")
    unknown = [f"{f.name} (datatype {f.datatype}, count {f.count})" for f in obj.fields
               if f.datatype not in POINTFIELD_TYPES or int(f.count) > 1]
    if unknown:
        raise UnusableMessage(f"PointCloud2 fields without a foxglove.PointCloud form: {', '.join(unknown)}")
    width, height, step, row_step = int(obj.width), int(obj.height), int(obj.point_step), int(obj.row_step)
    if row_step < width * step or len(obj.data) != height * row_step:
        raise UnusableMessage(f"PointCloud2 of {height}x{width} points, point_step {step}, row_step {row_step} "
                              f"does not fit its {len(obj.data)} bytes")
    rows = np.asarray(obj.data, dtype=np.uint8).reshape(height, row_step)[:, :width * step] if height else \
        np.empty((0, 0), np.uint8)
    msg = PointCloud(frame_id=obj.header.frame_id, point_stride=step, data=rows.tobytes())
    msg.timestamp.seconds, msg.timestamp.nanos = int(obj.header.stamp.sec), int(obj.header.stamp.nanosec)
    msg.pose.position.SetInParent()
    msg.pose.orientation.w = 1.0
    for f in obj.fields:
        msg.fields.add(name=f.name, offset=int(f.offset), type=_FOXGLOVE_TYPE[int(f.datatype)])
    return msg


# ----------------------------------------------------------------------------------------- the interface


def to_ros2(message: Message) -> tuple[str, str, bytes]:
    """``(schema name, ros2msg schema text, CDR bytes)`` of a protobuf message annotate writes; a ValueError for a
    type (or content) without a ROS 2 form."""
    proto = message.DESCRIPTOR.full_name
    ros_type = ROS2_TYPES.get(proto)
    if ros_type is None:
        raise ValueError(f"{proto} has no ROS 2 form (these do: {', '.join(ROS2_TYPES)})")
    store = _store()
    if proto == "foxglove.CompressedImage":
        obj = _compressed_image_to_ros(store, message)
    elif proto == "foxglove.PointCloud":
        obj = _point_cloud_to_ros(store, message)
    else:
        obj = _to_ros(store, ros_type, message)
    return ros_type, schema_text(ros_type), bytes(store.serialize_cdr(obj, ros_type, little_endian=True))


def from_ros2(schema_name: str, data: bytes, schema_text: str | None = None) -> Message:
    """The protobuf message (the one :func:`to_ros2` was given) of a ROS 2 output message's CDR bytes, decoded with
    ``schema_text`` (the channel's, when given) or the project's own definitions; an UnusableMessage for bytes that
    do not decode, a ValueError for a type that is not one of the project's outputs."""
    proto = PROTOBUF_TYPES.get(schema_name)
    if proto is None:
        raise ValueError(f"{schema_name} is not one of vpr-mcap's ROS 2 outputs ({', '.join(PROTOBUF_TYPES)})")
    if schema_text is None:
        store, name = _store(), schema_name
    else:
        store, name = typestore_for(schema_name, schema_text.encode(), "ros2msg", 2)
    obj = decode_with(store, name, schema_name, data)
    if proto == "foxglove.CompressedImage":
        return _compressed_image_from_ros(obj)
    if proto == "foxglove.PointCloud":
        return _point_cloud_from_ros(obj)
    msg = _PROTOBUF_CLASSES[proto]()
    _from_ros(store, name, obj, msg)
    return msg

