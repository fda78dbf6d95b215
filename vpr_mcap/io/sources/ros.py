"""ROS messages -> records, for ROS 1 and ROS 2 alike (their field names agree but for CameraInfo's ``K``/``k``),
and the dialect class both ROS dialects are (:mod:`vpr_mcap.io.sources.ros2`, :mod:`vpr_mcap.io.sources.ros1`).

Types are named as rosbags keys them (``sensor_msgs/msg/Image``; a ROS 1 schema's ``sensor_msgs/Image`` is the
same type). Frames lose the leading ``/`` ROS 1's tf allowed; ``header.stamp`` is the record's time (None when 0).
Poses: ``nav_msgs/Odometry`` places ``child_frame_id`` in ``header.frame_id``; ``PoseStamped`` and
``PoseWithCovarianceStamped`` place an unnamed child (""). A ``NavSatFix`` of status -1 (``STATUS_NO_FIX``) is not
ok; covariance type 0 (unknown), or an all-zero covariance, is no covariance. An ``Imu`` whose
``orientation_covariance[0]`` is -1 has no orientation. A ``CameraInfo`` of binned or region-of-interest images is
an UnusableMessage (not supported).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from vpr_mcap.errors import UnusableMessage
from vpr_mcap.io.codecs import QUATERNION_MIN_NORM, pose_from_msg, transform_from_msg
from vpr_mcap.io.sources import foxglove
from vpr_mcap.io.sources.base import ChannelType, Decoder, UnreadableSchema
from vpr_mcap.io.sources.calibration import calibration
from vpr_mcap.io.sources.clouds import finite_points, laser_scan_points, pointcloud2_xyz
from vpr_mcap.io.sources.records import Cloud, Image, Imu, Kind, Pose, Record, Transform, Transforms
from vpr_mcap.io.sources.ros_types import deserializer, ros_type_name
from vpr_mcap.io.sources.stamps import ros_frame, stamp_ns

STATUS_NO_FIX = -1  # sensor_msgs/NavSatStatus


def _header(msg: Any) -> tuple[int | None, str]:
    return stamp_ns(msg.header.stamp), ros_frame(msg.header.frame_id)


def _image(msg: Any) -> Image:
    stamp, frame = _header(msg)
    return Image(stamp, frame, False, msg.encoding, bytes(msg.data), int(msg.width), int(msg.height), int(msg.step),
                 bool(msg.is_bigendian))


def _compressed_image(msg: Any) -> Image:
    stamp, frame = _header(msg)
    return Image(stamp, frame, True, msg.format, bytes(msg.data))


def _either(msg: Any, ros2: str, ros1: str) -> Any:
    return getattr(msg, ros2) if hasattr(msg, ros2) else getattr(msg, ros1)


def _camera_info(msg: Any) -> Record:
    stamp, frame = _header(msg)
    if int(msg.binning_x) > 1 or int(msg.binning_y) > 1:
        raise UnusableMessage(f"calibration of binned images ({msg.binning_x}x{msg.binning_y}) is not supported")
    roi = msg.roi
    if int(roi.width) or int(roi.height) or int(roi.x_offset) or int(roi.y_offset):
        whole = (int(roi.x_offset), int(roi.y_offset), int(roi.width), int(roi.height)) == (0, 0, int(msg.width),
                                                                                              int(msg.height))
        if not whole:
            raise UnusableMessage(f"calibration of a region of interest ({roi.width}x{roi.height} at "
                                  f"{roi.x_offset},{roi.y_offset}) is not supported")
    return calibration(stamp, frame, msg.width, msg.height, _either(msg, "k", "K"), _either(msg, "d", "D"),
                       msg.distortion_model, _either(msg, "r", "R"), _either(msg, "p", "P"))


def _point_cloud2(msg: Any) -> Cloud:
    stamp, frame = _header(msg)
    xyz = pointcloud2_xyz(msg.fields, msg.width, msg.height, msg.point_step, msg.row_step, msg.data,
                          bool(msg.is_bigendian))
    points, dropped = finite_points(xyz)
    return Cloud(stamp, frame, points, dropped)


def _laser_scan(msg: Any) -> Cloud:
    stamp, frame = _header(msg)
    points, dropped = laser_scan_points(msg)
    return Cloud(stamp, frame, points, dropped)


def _nav_sat_fix(msg: Any) -> Record:
    stamp, frame = _header(msg)
    return foxglove.fix_record(stamp, frame, msg.latitude, msg.longitude, msg.altitude,
                               int(msg.status.status) != STATUS_NO_FIX, msg.position_covariance,
                               msg.position_covariance_type)


def _vector(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


def _imu(msg: Any) -> Imu:
    stamp, frame = _header(msg)
    q = np.array([msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w], dtype=float)
    has_orientation = float(msg.orientation_covariance[0]) != -1 and np.isfinite(q).all() and \
        np.linalg.norm(q) >= QUATERNION_MIN_NORM
    return Imu(stamp, frame, q if has_orientation else None, _vector(msg.angular_velocity),
               _vector(msg.linear_acceleration))


def _odometry(msg: Any) -> Pose:
    stamp, frame = _header(msg)
    return Pose(stamp, frame, ros_frame(msg.child_frame_id), pose_from_msg(msg.pose.pose))


def _pose_stamped(msg: Any) -> Pose:
    stamp, frame = _header(msg)
    return Pose(stamp, frame, "", pose_from_msg(msg.pose))


def _pose_with_covariance_stamped(msg: Any) -> Pose:
    stamp, frame = _header(msg)
    return Pose(stamp, frame, "", pose_from_msg(msg.pose.pose))


def _transform(msg: Any) -> Transform:
    stamp, parent = _header(msg)
    child = ros_frame(msg.child_frame_id)
    try:
        T = transform_from_msg(msg.transform)
    except UnusableMessage as exc:
        raise UnusableMessage(f"transform {parent!r} -> {child!r}: {exc}") from None
    return Transform(stamp, parent, child, T)


def _transform_stamped(msg: Any) -> Transforms:
    return Transforms((_transform(msg),))


def _tf_message(msg: Any) -> Transforms:
    return Transforms(tuple(_transform(t) for t in msg.transforms))


# rosbags type name -> (kind, builder)
BUILDERS: dict[str, tuple[Kind, Callable[[Any], Record]]] = {
    "sensor_msgs/msg/Image": (Kind.IMAGE, _image),
    "sensor_msgs/msg/CompressedImage": (Kind.IMAGE, _compressed_image),
    "sensor_msgs/msg/CameraInfo": (Kind.CALIBRATION, _camera_info),
    "sensor_msgs/msg/PointCloud2": (Kind.CLOUD, _point_cloud2),
    "sensor_msgs/msg/LaserScan": (Kind.CLOUD, _laser_scan),
    "sensor_msgs/msg/NavSatFix": (Kind.FIX, _nav_sat_fix),
    "sensor_msgs/msg/Imu": (Kind.IMU, _imu),
    "nav_msgs/msg/Odometry": (Kind.POSE, _odometry),
    "geometry_msgs/msg/PoseStamped": (Kind.POSE, _pose_stamped),
    "geometry_msgs/msg/PoseWithCovarianceStamped": (Kind.POSE, _pose_with_covariance_stamped),
    "geometry_msgs/msg/TransformStamped": (Kind.TRANSFORMS, _transform_stamped),
    "tf2_msgs/msg/TFMessage": (Kind.TRANSFORMS, _tf_message),
    "tf/msg/tfMessage": (Kind.TRANSFORMS, _tf_message),
    # Foxglove's own schemas as ROS messages (foxglove_msgs): the Foxglove builders read them
    **{f"foxglove_msgs/msg/{name}": entry for name, entry in foxglove.BUILDERS.items()},
}


class RosDialect:
    """A ROS dialect: the channel's message and schema encodings, and which serialization its bytes are in."""

    name: ClassVar[str]
    message_encoding: ClassVar[str]
    schema_encodings: ClassVar[tuple[str, ...]]
    ros_version: ClassVar[int]

    def reads(self, channel: ChannelType) -> bool:
        return channel.message_encoding == self.message_encoding and channel.schema_encoding in self.schema_encodings

    def kind_of(self, channel: ChannelType) -> Kind | None:
        entry = BUILDERS.get(ros_type_name(channel.schema_name))
        return entry[0] if entry else None

    def decoder(self, channel: ChannelType) -> Decoder:
        """Made once per channel from its own schema text (:func:`~vpr_mcap.io.sources.ros_types.deserializer`)."""
        entry = BUILDERS.get(ros_type_name(channel.schema_name))
        if entry is None:
            raise UnreadableSchema(f"{channel.schema_name} is not a type a role takes")
        build = entry[1]
        parse = deserializer(channel.schema_name, channel.schema_data, channel.schema_encoding, self.ros_version)
        name = channel.schema_name

        def decode(data: bytes) -> Record:
            msg = parse(data)
            try:
                return build(msg)
            except AttributeError as exc:  # a custom definition of the type without a field the record needs
                raise UnusableMessage(f"its {name} definition has no field {exc.name!r}") from None

        return decode
