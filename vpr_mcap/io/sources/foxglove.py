"""Foxglove schemas -> records: the ``foxglove-protobuf`` dialect (the project's own files and any Foxglove-SDK log)
and ``foxglove-json`` (the same schemas as JSON messages with ``jsonschema`` schemas).

The builders read a Foxglove message however it was decoded: a protobuf object, or a ROS ``foxglove_msgs``
message decoded by rosbags (:mod:`vpr_mcap.io.sources.ros`), whose times are ``sec``/``nanosec`` and whose
calibration matrices are ``k``, ``d``, ``r``, ``p``. A vpr-mcap file reads through exactly the functions it always
did (:mod:`vpr_mcap.io.codecs`), so its numbers do not change. A JSON message is parsed into the protobuf class of its
schema (times ``{"sec", "nsec"}``, bytes base64, enums by number or name, as Foxglove's JSON schemas define them) and
read by the same builders.
"""

from __future__ import annotations

import base64
import binascii
import json
from collections.abc import Callable
from importlib import import_module
from typing import Any

import numpy as np
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import DecodeError, Message
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from vpr_mcap.errors import UnusableMessage
from vpr_mcap.io.codecs import pose_from_msg, transform_from_msg
from vpr_mcap.io.sources.base import ChannelType, Decoder, UnreadableSchema
from vpr_mcap.io.sources.calibration import calibration
from vpr_mcap.io.sources.clouds import foxglove_cloud_points, foxglove_laser_scan_points
from vpr_mcap.io.sources.records import Cloud, Fix, Image, Kind, Pose, Record, Transform, Transforms
from vpr_mcap.io.sources.stamps import stamp_ns
from vpr_mcap.text import one_line

PREFIX = "foxglove."  # the protobuf package (and JSON schema title prefix) of Foxglove's schemas


def _compressed_image(msg: Any) -> Image:
    return Image(stamp_ns(msg.timestamp), msg.frame_id, True, msg.format, bytes(msg.data))


def _raw_image(msg: Any) -> Image:
    return Image(stamp_ns(msg.timestamp), msg.frame_id, False, msg.encoding, bytes(msg.data), int(msg.width),
                 int(msg.height), int(msg.step))


def _matrix_field(msg: Any, name: str) -> Any:
    """A calibration matrix: ``K`` in the protobuf and JSON schemas, ``k`` in the ROS ``foxglove_msgs`` ones."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.lower())


def _calibration(msg: Any) -> Record:
    return calibration(stamp_ns(msg.timestamp), msg.frame_id, msg.width, msg.height, _matrix_field(msg, "K"),
                       _matrix_field(msg, "D"), msg.distortion_model, _matrix_field(msg, "R"),
                       _matrix_field(msg, "P"))


def _point_cloud(msg: Any) -> Cloud:
    points, dropped = foxglove_cloud_points(msg)
    return Cloud(stamp_ns(msg.timestamp), msg.frame_id, points, dropped)


def _laser_scan(msg: Any) -> Cloud:
    points, dropped = foxglove_laser_scan_points(msg)
    return Cloud(stamp_ns(msg.timestamp), msg.frame_id, points, dropped)


def _pose_in_frame(msg: Any) -> Pose:
    return Pose(stamp_ns(msg.timestamp), msg.frame_id, "", pose_from_msg(msg.pose))


def _poses_in_frame(msg: Any) -> Pose:
    if not len(msg.poses):
        raise UnusableMessage("PosesInFrame holds no pose")
    return Pose(stamp_ns(msg.timestamp), msg.frame_id, "", pose_from_msg(msg.poses[0]))


def _transform(msg: Any) -> Transform:
    try:
        T = transform_from_msg(msg)
    except UnusableMessage as exc:
        raise UnusableMessage(f"transform {msg.parent_frame_id!r} -> {msg.child_frame_id!r}: {exc}") from None
    return Transform(stamp_ns(msg.timestamp), msg.parent_frame_id, msg.child_frame_id, T)


def _frame_transform(msg: Any) -> Transforms:
    return Transforms((_transform(msg),))


def _frame_transforms(msg: Any) -> Transforms:
    return Transforms(tuple(_transform(t) for t in msg.transforms))


UNKNOWN_COVARIANCE = 0  # foxglove.LocationFix.PositionCovarianceType.UNKNOWN (and NavSatFix's COVARIANCE_TYPE_UNKNOWN)


def fix_record(stamp: int | None, frame_id: str, latitude: float, longitude: float, altitude: float, ok: bool,
               covariance: Any, covariance_type: int) -> Fix:
    """A fix record; the ENU covariance (3, 3) only when its type is known and it holds a variance (all zero, as
    many drivers and the project's converter write, says nothing); non-finite latitude or longitude in a message
    that says it has a fix is an UnusableMessage."""
    if ok and not np.isfinite([latitude, longitude]).all():
        raise UnusableMessage(f"fix at latitude {latitude:g}, longitude {longitude:g} is not finite")
    values = np.array(covariance, dtype=float).ravel()
    known = int(covariance_type) != UNKNOWN_COVARIANCE and values.size == 9 and bool(np.any(values != 0))
    return Fix(stamp, frame_id, float(latitude), float(longitude), float(altitude), ok,
               values.reshape(3, 3) if known else None)


def _location_fix(msg: Any) -> Fix:
    # Foxglove has no "no fix" status: a fix of UNKNOWN covariance is still a fix (the project's degraded INS rows)
    return fix_record(stamp_ns(msg.timestamp), msg.frame_id, msg.latitude, msg.longitude, msg.altitude, True,
                      msg.position_covariance, msg.position_covariance_type)


# type name without its package -> (kind, builder): what the Foxglove schemas decode to, in every encoding
BUILDERS: dict[str, tuple[Kind, Callable[[Any], Record]]] = {
    "CompressedImage": (Kind.IMAGE, _compressed_image),
    "RawImage": (Kind.IMAGE, _raw_image),
    "CameraCalibration": (Kind.CALIBRATION, _calibration),
    "PointCloud": (Kind.CLOUD, _point_cloud),
    "LaserScan": (Kind.CLOUD, _laser_scan),
    "PoseInFrame": (Kind.POSE, _pose_in_frame),
    "PosesInFrame": (Kind.POSE, _poses_in_frame),
    "FrameTransform": (Kind.TRANSFORMS, _frame_transform),
    "FrameTransforms": (Kind.TRANSFORMS, _frame_transforms),
    "LocationFix": (Kind.FIX, _location_fix),
}


def _entry(schema_name: str) -> tuple[Kind, Callable[[Any], Record]] | None:
    return BUILDERS.get(schema_name[len(PREFIX):]) if schema_name.startswith(PREFIX) else None


def foxglove_kind(schema_name: str) -> Kind | None:
    """The kind of record a Foxglove schema (``foxglove.PointCloud``) decodes to; None for one no role takes."""
    entry = _entry(schema_name)
    return entry[0] if entry else None


def _builder(channel: ChannelType) -> Callable[[Any], Record]:
    entry = _entry(channel.schema_name)
    if entry is None:
        raise UnreadableSchema(f"{channel.schema_name} is not a type a role takes "
                               f"({', '.join(PREFIX + name for name in BUILDERS)})")
    return entry[1]


class FoxgloveProtobuf:
    """Foxglove schemas in protobuf, decoded with the descriptors the file embeds (mcap_protobuf)."""

    name = "foxglove-protobuf"

    def reads(self, channel: ChannelType) -> bool:
        return channel.message_encoding == "protobuf" and channel.schema_encoding == "protobuf"

    def kind_of(self, channel: ChannelType) -> Kind | None:
        return foxglove_kind(channel.schema_name)

    def decoder(self, channel: ChannelType) -> Decoder:
        build = _builder(channel)
        schema = Schema(id=1, name=channel.schema_name, encoding="protobuf", data=channel.schema_data)
        try:
            parse = DecoderFactory().decoder_for("protobuf", schema)
        except Exception as exc:  # a foreign descriptor set can fail in the protobuf runtime in many ways
            raise UnreadableSchema(f"its {channel.schema_name} descriptors do not load "
                                   f"({type(exc).__name__}: {one_line(exc)})") from None
        if parse is None:  # pragma: no cover - reads() checked both encodings
            raise UnreadableSchema(f"no protobuf decoder for {channel.schema_name}")
        name = channel.schema_name

        def decode(data: bytes) -> Record:
            try:
                msg = parse(data)
            except DecodeError as exc:  # the reader's wording (io/reader.py MessageDecoder) for the same failure
                raise UnusableMessage(f"its {name} bytes do not parse ({exc})") from None
            return build(msg)

        return decode


class FoxgloveJson:
    """Foxglove schemas as JSON messages (``json`` encoding, ``jsonschema`` schemas)."""

    name = "foxglove-json"

    def reads(self, channel: ChannelType) -> bool:
        return channel.message_encoding == "json" and channel.schema_encoding == "jsonschema"

    def kind_of(self, channel: ChannelType) -> Kind | None:
        return foxglove_kind(channel.schema_name)

    def decoder(self, channel: ChannelType) -> Decoder:
        build = _builder(channel)
        try:
            json.loads(channel.schema_data or b"{}")
        except (ValueError, UnicodeDecodeError) as exc:
            raise UnreadableSchema(f"its {channel.schema_name} JSON schema does not parse ({one_line(exc)})") from None
        cls = _protobuf_class(channel.schema_name)
        name = channel.schema_name

        def decode(data: bytes) -> Record:
            try:
                obj = json.loads(data)
            except (ValueError, UnicodeDecodeError) as exc:
                raise UnusableMessage(f"its {name} JSON does not parse ({one_line(exc)})") from None
            msg = cls()
            message_from_json(obj, msg)
            return build(msg)

        return decode


def _protobuf_class(schema_name: str) -> type[Message]:
    short = schema_name[len(PREFIX):]
    return getattr(import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short)


_TIME_TYPES = ("google.protobuf.Timestamp", "google.protobuf.Duration")


def message_from_json(obj: Any, msg: Message) -> None:
    """Fill protobuf ``msg`` from a Foxglove JSON object (times ``{"sec", "nsec"}``, bytes base64, enums by number
    or name; fields its schema does not have are ignored, as a newer schema's would be); an UnusableMessage saying
    which field does not fit."""
    if not isinstance(obj, dict):
        raise UnusableMessage(f"JSON {type(obj).__name__} where a {msg.DESCRIPTOR.name} object belongs")
    for field in msg.DESCRIPTOR.fields:
        if field.name not in obj:
            continue
        try:
            _set_field(msg, field, obj[field.name])
        except UnusableMessage:
            raise
        except (TypeError, ValueError, KeyError, AttributeError, OverflowError, binascii.Error) as exc:
            raise UnusableMessage(f"JSON field {msg.DESCRIPTOR.name}.{field.name} does not fit its type "
                                  f"({one_line(exc)})") from None


def _set_field(msg: Message, field: Any, value: Any) -> None:  # field: a protobuf FieldDescriptor
    target = getattr(msg, field.name)
    if field.message_type is not None:
        if field.is_repeated:
            for item in value:
                _set_message(target.add(), field, item)
        else:
            target.SetInParent()
            _set_message(target, field, value)
    elif field.type == FieldDescriptor.TYPE_BYTES:
        setattr(msg, field.name, base64.b64decode(value, validate=True))
    elif field.enum_type is not None:
        if field.is_repeated:
            target.extend(_enum_number(field, v) for v in value)
        else:
            setattr(msg, field.name, _enum_number(field, value))
    elif field.is_repeated:
        target.extend(value)
    else:
        setattr(msg, field.name, value)


def _set_message(target: Message, field: Any, value: Any) -> None:
    assert field.message_type is not None
    if field.message_type.full_name in _TIME_TYPES:
        target.seconds, target.nanos = int(value.get("sec", 0)), int(value.get("nsec", 0))  # pyright: ignore[reportAttributeAccessIssue]
    else:
        message_from_json(value, target)


def _enum_number(field: Any, value: Any) -> int:
    assert field.enum_type is not None
    if isinstance(value, str):
        return field.enum_type.values_by_name[value].number
    return int(value)
