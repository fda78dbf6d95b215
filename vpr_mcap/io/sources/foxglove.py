"""The Foxglove schemas in protobuf (what vpr-mcap's own files hold) decoded to records. (The lead's first cut:
the types vpr-mcap writes.)"""

from __future__ import annotations

from typing import Any

import numpy as np
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from vpr_mcap.errors import UnusableMessage
from vpr_mcap.geometry.se3 import transform_points
from vpr_mcap.io.codecs import array_from_pointcloud, pose_from_msg, transform_from_msg
from vpr_mcap.io.sources.base import ChannelType, Decoder, UnreadableSchema
from vpr_mcap.io.sources.records import Calibration, Cloud, Fix, Image, Kind, Pose, Record, Transform, Transforms

KINDS = {"foxglove.CompressedImage": Kind.IMAGE, "foxglove.CameraCalibration": Kind.CALIBRATION,
         "foxglove.PointCloud": Kind.CLOUD, "foxglove.PoseInFrame": Kind.POSE, "foxglove.FrameTransform":
         Kind.TRANSFORMS, "foxglove.LocationFix": Kind.FIX}


def _stamp(msg: Any) -> int | None:
    ns = msg.timestamp.ToNanoseconds() if msg.HasField("timestamp") else 0
    return int(ns) or None


def _record(name: str, msg: Any) -> Record:
    stamp = _stamp(msg)
    if name == "foxglove.CompressedImage":
        return Image(stamp, msg.frame_id, True, msg.format, bytes(msg.data))
    if name == "foxglove.CameraCalibration":
        return Calibration(stamp, msg.frame_id, int(msg.width), int(msg.height), np.array(msg.K, dtype=float).reshape(
            -1, 3) if len(msg.K) == 9 else np.array(msg.K, dtype=float), np.array(msg.D, dtype=float),
            msg.distortion_model)
    if name == "foxglove.PointCloud":
        values, names = array_from_pointcloud(msg)
        try:
            xyz = values[:, [names.index("x"), names.index("y"), names.index("z")]].astype(float)
        except ValueError:
            raise UnusableMessage(f"point cloud in frame {msg.frame_id!r} lacks x/y/z fields (has {names})") from None
        finite = np.isfinite(xyz).all(axis=1)
        if len(xyz) and not finite.any():
            raise UnusableMessage(f"none of its {len(xyz)} points is finite")
        xyz = xyz[finite]
        if msg.HasField("pose"):
            xyz = transform_points(pose_from_msg(msg.pose), xyz)
        return Cloud(stamp, msg.frame_id, xyz, int((~finite).sum()))
    if name == "foxglove.PoseInFrame":
        return Pose(stamp, msg.frame_id, "", pose_from_msg(msg.pose))
    if name == "foxglove.FrameTransform":
        return Transforms((Transform(stamp, msg.parent_frame_id, msg.child_frame_id, transform_from_msg(msg)),))
    if name == "foxglove.LocationFix":
        return Fix(stamp, msg.frame_id, msg.latitude, msg.longitude, msg.altitude)
    raise UnusableMessage(f"{name} is no type a role takes")


class FoxgloveProtobuf:
    """``protobuf`` messages of Foxglove's schemas, their descriptors embedded in the file."""

    name = "foxglove-protobuf"

    def reads(self, channel: ChannelType) -> bool:
        return channel.message_encoding == "protobuf" and channel.schema_encoding == "protobuf"

    def kind_of(self, channel: ChannelType) -> Kind | None:
        return KINDS.get(channel.schema_name)

    def decoder(self, channel: ChannelType) -> Decoder:
        from google.protobuf.message import DecodeError

        schema = Schema(id=1, name=channel.schema_name, encoding=channel.schema_encoding, data=channel.schema_data)
        try:
            parse = DecoderFactory().decoder_for(channel.message_encoding, schema)
        except Exception as exc:  # a descriptor set that does not parse or lacks the type
            raise UnreadableSchema(str(exc)) from None
        if parse is None:
            raise UnreadableSchema(f"no decoder for {channel.schema_name}")
        name = channel.schema_name

        def decode(data: bytes) -> Record:
            try:
                msg = parse(data)
            except DecodeError as exc:
                raise UnusableMessage(f"its {name} bytes do not parse ({exc})") from None
            return _record(name, msg)

        return decode
