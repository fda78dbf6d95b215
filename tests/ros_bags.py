"""ROS 2, ROS 1 and Foxglove logs written by libraries nobody here wrote, for the source-layer tests.

Every file is written by an independent library: ROS 2 bags by rosbags' rosbag2 ``Writer`` (MCAP storage, the
types of rosbags' bundled ROS 2 definitions) or by mcap-ros2-support's ``Writer`` (a definition text given here:
``foxglove_msgs``, custom types), ROS 1 logs by mcap-ros1-support's ``Writer`` (what ``mcap convert`` makes of a
ROS 1 bag), Foxglove JSON by the plain mcap ``Writer`` and Foxglove protobuf by mcap-protobuf-support's. Nothing
here calls the project's readers or writers: :func:`ros2_bag_from_native` reads the project's drive with the mcap
library and mcap_protobuf's decoder.

The pixel packers (Bayer mosaics, packed YUV 4:2:2) follow ROS's definitions (``sensor_msgs/image_encodings.hpp``:
``uyvy``/``yuv422`` bytes U Y0 V Y1, ``yuyv``/``yuv422_yuy2`` bytes Y0 U Y1 V; Bayer named by the 2x2 tile's
top-left pixels), written here from those definitions, not with OpenCV.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_protobuf.writer import Writer as ProtobufWriter
from mcap_ros1._vendor.genpy import dynamic as genpy_dynamic
from mcap_ros1.writer import Writer as Ros1Writer
from mcap_ros2.writer import Writer as Ros2Writer
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.spatial.transform import Rotation

from vpr_mcap.io.sources.base import ChannelType

ROS2 = get_typestore(Stores.ROS2_HUMBLE)  # rosbags' bundled ROS 2 definitions: what the bags' schemas hold
ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n", "tf2_msgs/msg/TFMessage"))
ROS1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n", "tf/msg/tfMessage"))
T2, T1 = ROS2.types, ROS1.types

# ------------------------------------------------------------------------------------ ROS 2 message builders


def time2(ns: int) -> Any:
    return T2["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header2(ns: int, frame: str) -> Any:
    return T2["std_msgs/msg/Header"](stamp=time2(ns), frame_id=frame)


def quaternion_xyzw(T: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(T[:3, :3]).as_quat()


def matrix(t: Sequence[float], q_xyzw: Sequence[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q_xyzw).as_matrix()
    T[:3, 3] = t
    return T


def pose2(T: np.ndarray, types: dict = T2) -> Any:
    q = quaternion_xyzw(T)
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))


def transform_stamped2(ns: int, parent: str, child: str, T: np.ndarray, types: dict = T2,
                       header: Any = None) -> Any:
    q = quaternion_xyzw(T)
    return types["geometry_msgs/msg/TransformStamped"](
        header=header if header is not None else header2(ns, parent), child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            rotation=types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))


def tf_message2(ns: int, edges: Iterable[tuple[str, str, np.ndarray]]) -> Any:
    return T2["tf2_msgs/msg/TFMessage"](transforms=[transform_stamped2(ns, p, c, T) for p, c, T in edges])


def odometry2(ns: int, frame: str, child: str, T: np.ndarray) -> Any:
    cov = np.zeros(36)
    twist = T2["geometry_msgs/msg/Twist"](linear=T2["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                          angular=T2["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0))
    return T2["nav_msgs/msg/Odometry"](
        header=header2(ns, frame), child_frame_id=child,
        pose=T2["geometry_msgs/msg/PoseWithCovariance"](pose=pose2(T), covariance=cov),
        twist=T2["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov))


def image2(ns: int, frame: str, encoding: str, width: int, height: int, data: bytes, step: int,
           big_endian: bool = False) -> Any:
    return T2["sensor_msgs/msg/Image"](header=header2(ns, frame), height=height, width=width, encoding=encoding,
                                       is_bigendian=int(big_endian), step=step,
                                       data=np.frombuffer(data, dtype=np.uint8))


def compressed_image2(ns: int, frame: str, fmt: str, data: bytes) -> Any:
    return T2["sensor_msgs/msg/CompressedImage"](header=header2(ns, frame), format=fmt,
                                                 data=np.frombuffer(data, dtype=np.uint8))


def camera_info2(ns: int, frame: str, width: int, height: int, K: np.ndarray, D: Sequence[float] = (0.0,) * 5,
                 model: str = "plumb_bob", binning: int = 0) -> Any:
    P = np.zeros((3, 4))
    P[:, :3] = K
    roi = T2["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return T2["sensor_msgs/msg/CameraInfo"](header=header2(ns, frame), height=height, width=width,
                                            distortion_model=model, d=np.asarray(D, dtype=float),
                                            k=np.asarray(K, dtype=float).ravel(), r=np.eye(3).ravel(),
                                            p=P.ravel(), binning_x=binning, binning_y=binning, roi=roi)


@dataclass(frozen=True)
class Field:
    """One PointField of a cloud layout: name, byte offset, ROS datatype, count."""

    name: str
    offset: int
    datatype: int
    count: int = 1


# sensor_msgs/PointField datatypes
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
_NUMPY = {INT8: "i1", UINT8: "u1", INT16: "i2", UINT16: "u2", INT32: "i4", UINT32: "u4", FLOAT32: "f4", FLOAT64: "f8"}

# realistic layouts: Ouster OS-1 (x y z pad intensity t reflectivity ring ambient, 48-byte points), Velodyne
# (x y z intensity ring time, packed in 22 bytes), a float64 cloud and a plain x y z
OUSTER = (Field("x", 0, FLOAT32), Field("y", 4, FLOAT32), Field("z", 8, FLOAT32), Field("intensity", 16, FLOAT32),
          Field("t", 20, UINT32), Field("reflectivity", 24, UINT16), Field("ring", 26, UINT16),
          Field("ambient", 28, UINT16)), 48
VELODYNE = (Field("x", 0, FLOAT32), Field("y", 4, FLOAT32), Field("z", 8, FLOAT32), Field("intensity", 12, FLOAT32),
            Field("ring", 16, UINT16), Field("time", 18, FLOAT32)), 22
DOUBLES = (Field("z", 16, FLOAT64), Field("x", 0, FLOAT64), Field("y", 8, FLOAT64)), 24
XYZ = (Field("x", 0, FLOAT32), Field("y", 4, FLOAT32), Field("z", 8, FLOAT32)), 12


def pack_points(xyz: np.ndarray, fields: Sequence[Field], point_step: int, width: int, row_step: int | None = None,
                big_endian: bool = False, fill: int = 0xA5) -> tuple[bytes, int, int]:
    """(data, height, row_step) of (N, 3) ``xyz`` (N = height * width, row-major) in ``fields`` at ``point_step``,
    rows ``row_step`` bytes (default: packed); padding bytes are ``fill``; other fields hold their point index."""
    height = len(xyz) // width
    row_step = row_step or width * point_step
    buf = np.full(height * row_step, fill, dtype=np.uint8)
    order = ">" if big_endian else "<"
    axes = {"x": 0, "y": 1, "z": 2}
    for i, point in enumerate(xyz):
        row, col = divmod(i, width)
        base = row * row_step + col * point_step
        for f in fields:
            dtype = np.dtype(order + _NUMPY[f.datatype])
            value = point[axes[f.name]] if f.name in axes else i
            buf[base + f.offset: base + f.offset + dtype.itemsize] = np.frombuffer(
                np.array([value], dtype=dtype).tobytes(), dtype=np.uint8)
    return buf.tobytes(), height, row_step


def pointcloud2(ns: int, frame: str, fields: Sequence[Field], point_step: int, width: int, height: int,
                row_step: int, data: bytes, big_endian: bool = False, types: dict = T2, header: Any = None) -> Any:
    return types["sensor_msgs/msg/PointCloud2"](
        header=header if header is not None else header2(ns, frame), height=height, width=width,
        fields=[types["sensor_msgs/msg/PointField"](name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
                for f in fields],
        is_bigendian=big_endian, point_step=point_step, row_step=row_step, data=np.frombuffer(data, np.uint8),
        is_dense=False)


def laser_scan2(ns: int, frame: str, angle_min: float, increment: float, ranges: Sequence[float],
                range_min: float, range_max: float) -> Any:
    r = np.asarray(ranges, dtype=np.float32)
    return T2["sensor_msgs/msg/LaserScan"](header=header2(ns, frame), angle_min=angle_min,
                                           angle_max=angle_min + increment * (len(r) - 1), angle_increment=increment,
                                           time_increment=0.0, scan_time=0.1, range_min=range_min,
                                           range_max=range_max, ranges=r, intensities=np.zeros(len(r), np.float32))


def nav_sat_fix2(ns: int, frame: str, lat: float, lon: float, alt: float, status: int = 0,
                 covariance: Sequence[float] = (0.0,) * 9, covariance_type: int = 0) -> Any:
    return T2["sensor_msgs/msg/NavSatFix"](header=header2(ns, frame),
                                           status=T2["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
                                           latitude=lat, longitude=lon, altitude=alt,
                                           position_covariance=np.asarray(covariance, dtype=float),
                                           position_covariance_type=covariance_type)


def imu2(ns: int, frame: str, q_xyzw: Sequence[float], gyro: Sequence[float], accel: Sequence[float],
         has_orientation: bool = True) -> Any:
    v3 = T2["geometry_msgs/msg/Vector3"]
    cov = np.zeros(9)
    orientation_cov = cov.copy()
    if not has_orientation:
        orientation_cov[0] = -1.0
    return T2["sensor_msgs/msg/Imu"](
        header=header2(ns, frame),
        orientation=T2["geometry_msgs/msg/Quaternion"](x=q_xyzw[0], y=q_xyzw[1], z=q_xyzw[2], w=q_xyzw[3]),
        orientation_covariance=orientation_cov, angular_velocity=v3(x=gyro[0], y=gyro[1], z=gyro[2]),
        angular_velocity_covariance=cov, linear_acceleration=v3(x=accel[0], y=accel[1], z=accel[2]),
        linear_acceleration_covariance=cov)


# --------------------------------------------------------------------------------------- pixel packers


def mosaic(rgb: np.ndarray, pattern: str) -> np.ndarray:
    """A Bayer mosaic of RGB pixels: ``pattern`` (``rggb``, ...) names the 2x2 tile row by row from the top-left."""
    out = np.empty(rgb.shape[:2], dtype=rgb.dtype)
    channel = {"r": 0, "g": 1, "b": 2}
    for dy in (0, 1):
        for dx in (0, 1):
            out[dy::2, dx::2] = rgb[dy::2, dx::2, channel[pattern[2 * dy + dx]]]
    return out


def pack_yuv422(y: np.ndarray, u: np.ndarray, v: np.ndarray, order: str) -> np.ndarray:
    """(H, W*2) bytes of 4:2:2 YUV: ``y`` (H, W), ``u`` and ``v`` (H, W/2), in ``uyvy`` (U Y0 V Y1) or ``yuyv``
    (Y0 U Y1 V) byte order."""
    h, w = y.shape
    out = np.empty((h, w * 2), dtype=np.uint8)
    if order == "uyvy":
        out[:, 0::4], out[:, 1::4], out[:, 2::4], out[:, 3::4] = u, y[:, 0::2], v, y[:, 1::2]
    else:
        out[:, 0::4], out[:, 1::4], out[:, 2::4], out[:, 3::4] = y[:, 0::2], u, y[:, 1::2], v
    return out


def padded_rows(rows: np.ndarray, step: int, fill: int = 0xEE) -> bytes:
    """(H, n) row bytes, each padded to ``step`` bytes with ``fill``."""
    h, n = rows.shape
    out = np.full((h, step), fill, dtype=np.uint8)
    out[:, :n] = rows
    return out.tobytes()


# ------------------------------------------------------------------------------------------------- writers


@dataclass(frozen=True)
class Msg:
    """One message to write: topic, type, log time and the message (a rosbags object, a dict or a protobuf)."""

    topic: str
    msgtype: str
    log_ns: int
    msg: Any


def write_ros2_bag(folder: Path, messages: Sequence[Msg], compressed: bool = False) -> Path:
    """A rosbag2 folder (metadata.yaml and one MCAP file) written by rosbags' Writer; returns the MCAP file."""
    writer = Rosbag2Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP)
    if compressed:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    connections: dict[str, Any] = {}
    with writer:
        for m in messages:
            if m.topic not in connections:
                connections[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=ROS2)
            writer.write(connections[m.topic], m.log_ns, bytes(ROS2.serialize_cdr(m.msg, m.msgtype)))
    (mcap,) = folder.glob("*.mcap")
    return mcap


def write_ros2_mcap(path: Path, messages: Sequence[Msg], definitions: dict[str, str]) -> Path:
    """An MCAP of CDR messages written by mcap-ros2-support from dicts, with ``definitions`` (type -> full
    ``ros2msg`` text) as the schemas."""
    with open(path, "wb") as f:
        writer = Ros2Writer(f)
        schemas = {name: writer.register_msgdef(name, text) for name, text in definitions.items()}
        for m in messages:
            writer.write_message(m.topic, schemas[m.msgtype], m.msg, log_time=m.log_ns, publish_time=m.log_ns)
        writer.finish()
    return path


def ros1_definition(msgtype: str) -> str:
    """rosbags' ROS 1 text of ``msgtype`` (``sensor_msgs/msg/Image``) with its dependencies, as a ROS 1 bag has it."""
    return ROS1.generate_msgdef(msgtype, ros_version=1)[0]


def write_ros1_mcap(path: Path, messages: Sequence[Msg]) -> Path:
    """A ROS 1 MCAP (``ros1`` messages, ``ros1msg`` schemas) written by mcap-ros1-support: each rosbags ROS 1 message
    is serialized, read into the genpy class mcap-ros1-support generates from its definition, and written by it."""
    classes: dict[str, Any] = {}
    with open(path, "wb") as f:
        writer = Ros1Writer(f)
        for m in messages:
            ros1_name = m.msgtype.replace("/msg/", "/")
            if ros1_name not in classes:
                classes[ros1_name] = genpy_dynamic.generate_dynamic(ros1_name, ros1_definition(m.msgtype))[ros1_name]
            genpy_msg = classes[ros1_name]()
            genpy_msg.deserialize(bytes(ROS1.serialize_ros1(m.msg, m.msgtype)))
            writer.write_message(m.topic, genpy_msg, log_time=m.log_ns, publish_time=m.log_ns)
        writer.finish()
    return path


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def json_time(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def write_foxglove_json(path: Path, messages: Sequence[Msg]) -> Path:
    """An MCAP of Foxglove JSON messages (``json``, ``jsonschema``) written by the plain mcap Writer; the schema is
    a minimal JSON schema of the type's title (the readers decode by the schema's name)."""
    with open(path, "wb") as f:
        writer = McapWriter(f)
        writer.start(profile="", library="tests/ros_bags.py")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for m in messages:
            if m.msgtype not in schemas:
                schema = json.dumps({"title": m.msgtype, "type": "object"}).encode()
                schemas[m.msgtype] = writer.register_schema(m.msgtype, "jsonschema", schema)
            if m.topic not in channels:
                channels[m.topic] = writer.register_channel(m.topic, "json", schemas[m.msgtype])
            writer.add_message(channels[m.topic], log_time=m.log_ns, data=json.dumps(m.msg).encode(),
                               publish_time=m.log_ns)
        writer.finish()
    return path


def write_foxglove_protobuf(path: Path, messages: Sequence[Msg]) -> Path:
    """An MCAP of Foxglove protobuf messages written by mcap-protobuf-support's Writer (descriptors embedded)."""
    with open(path, "wb") as f:
        writer = ProtobufWriter(f)
        for m in messages:
            writer.write_message(m.topic, m.msg, log_time=m.log_ns, publish_time=m.log_ns)
        writer.finish()
    return path


def channel_messages(path: Path) -> dict[str, tuple[ChannelType, list[tuple[int, bytes]]]]:
    """Topic -> (its ChannelType, [(log time, bytes)]) of an MCAP file, read with the mcap library."""
    out: dict[str, tuple[ChannelType, list[tuple[int, bytes]]]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert schema is not None
            if channel.topic not in out:
                out[channel.topic] = (ChannelType(channel.message_encoding, schema.name, schema.encoding,
                                                  schema.data), [])
            out[channel.topic][1].append((message.log_time, message.data))
    return out


# --------------------------------------------------------------------------- a native drive as a ROS 2 bag

# Conversion matrices (4x4 homogeneous; each maps points of its right-hand frame into its left-hand frame):
#
# ENU_NED: a frame with RobotCar's world axes (x north, y east, z down) -> the same origin with ROS's REP-103
#   axes (x east, y north, z up):  [[0, 1, 0], [1, 0, 0], [0, 0, -1]]. Used for map (NED in the native file)
#   -> map (ENU in the bag) and world (UTM NED) -> utm (UTM ENU): T_utm_map = ENU_NED T_world_map ENU_NED^-1.
# VEHICLE_BASE_LINK: the pose of REP-103 base_link (x forward, y left, z up) in RobotCar's vehicle frame
#   (x forward, y right, z down): diag(1, -1, -1).
# LINK_OPTICAL: the pose of a camera's REP-103 optical frame (z forward, x right, y down) in its body frame
#   (x forward, y left, z up): columns are the optical axes in the body frame,
#   [[0, 0, 1], [-1, 0, 0], [0, -1, 0]].
# The native camera image frame is optical already (docs/channels.md: T_vehicle_image = T_vehicle_camera
# G_camera_image), so T_base_link_optical = VEHICLE_BASE_LINK^-1 T_vehicle_camera G_camera_image, and the camera's
# body frame <camera>_link = T_base_link_optical LINK_OPTICAL^-1. LiDARs keep their own frames (points unchanged):
# T_base_link_lidar = VEHICLE_BASE_LINK^-1 T_vehicle_lidar. A pose: T_map_base_link(t) = ENU_NED T_map_vehicle(t)
# VEHICLE_BASE_LINK.


def _homogeneous(R: Sequence[Sequence[float]]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T


ENU_NED = _homogeneous([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
VEHICLE_BASE_LINK = _homogeneous([[1, 0, 0], [0, -1, 0], [0, 0, -1]])
LINK_OPTICAL = _homogeneous([[0, 0, 1], [-1, 0, 0], [0, -1, 0]])
# the native topics and frames (docs/channels.md), and what the bag calls them
NATIVE_IMAGE, NATIVE_INFO, NATIVE_POSE, NATIVE_FIX = ("/stereo/centre/image", "/stereo/centre/camera_info",
                                                      "/ins/pose", "/ins/fix")
NATIVE_CLOUDS = {"/lms_front/points": "/lms/points", "/ldmrs/points": "/ldmrs/points"}
CAMERA_LINK, CAMERA_OPTICAL = "stereo_centre_link", "stereo_centre_optical_frame"
IMAGE_TOPIC = {"raw": "/camera/image_raw", "compressed": "/camera/image_raw/compressed"}
INFO_TOPIC, FIX_TOPIC, ODOM_TOPIC = "/camera/camera_info", "/gps/fix", "/odom"
ODOM_DRIFT_M_PER_S, ODOM_DRIFT_RAD_PER_S = 0.05, 0.002  # the moving odom frame: map -> odom drifts this fast


@dataclass(frozen=True)
class NativeDrive:
    """What :func:`read_native` found in a project drive: static transforms, pose samples, and the raw messages."""

    static: dict[tuple[str, str], np.ndarray]  # (parent, child) -> T
    poses: list[tuple[int, np.ndarray]]  # (log time, T_map_vehicle)
    messages: list[tuple[str, int, Any]]  # (topic, log time, decoded protobuf), file order


def read_native(path: Path) -> NativeDrive:
    """A project drive read with the mcap library and mcap_protobuf's decoder (not the project's reader)."""
    static: dict[tuple[str, str], np.ndarray] = {}
    poses, messages = [], []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory()])
        for _schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=True):
            messages.append((channel.topic, message.log_time, msg))
            if channel.topic == "/tf_static":
                t, q = msg.translation, msg.rotation
                static[(msg.parent_frame_id, msg.child_frame_id)] = matrix((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))
            elif channel.topic == NATIVE_POSE:
                p, q = msg.pose.position, msg.pose.orientation
                poses.append((message.log_time, matrix((p.x, p.y, p.z), (q.x, q.y, q.z, q.w))))
    return NativeDrive(static, poses, messages)


def native_camera(drive: NativeDrive) -> tuple[str, np.ndarray]:
    """The native camera frame and T_vehicle_image (its optical image frame in the vehicle frame)."""
    image = next(msg.frame_id for topic, _, msg in drive.messages if topic == NATIVE_IMAGE)
    (camera, _), G = next((k, T) for k, T in drive.static.items() if k[1] == image)
    return image, drive.static[("vehicle", camera)] @ G


def odom_drift(t_ns: int, t0_ns: int) -> np.ndarray:
    """T_map_odom of the moving odom frame: a slow translation and yaw from the first pose on."""
    s = (t_ns - t0_ns) / 1e9
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", ODOM_DRIFT_RAD_PER_S * s).as_matrix()
    T[:3, 3] = (ODOM_DRIFT_M_PER_S * s, -0.5 * ODOM_DRIFT_M_PER_S * s, 0.0)
    return T


def ros2_bag_from_native(native_mcap: Path, out_folder: Path, image: str = "raw", pose: str = "odom",
                         odom: str = "static", raw_encoding: str = "rgb8", cloud: str = "packed",
                         latency_ns: int = 0) -> Path:
    """A rosbag2 folder (rosbags' Writer, MCAP storage) of a drive the project wrote, with ROS conventions; returns
    the folder. Every message keeps its native log time as its ``header.stamp``; its log time is that plus
    ``latency_ns`` (a recorder receives a message after it was stamped).

    - ``/camera/image_raw`` ``sensor_msgs/Image`` (``image="raw"``: the native JPEG/PNG decoded by OpenCV, in
      ``raw_encoding`` rgb8 or bgr8) or ``/camera/image_raw/compressed`` ``sensor_msgs/CompressedImage``
      (``"compressed"``: the native bytes, format ``"rgb8; jpeg compressed bgr8"``), in ``stereo_centre_optical_frame``;
    - ``/camera/camera_info`` ``CameraInfo`` (the native K, D zero, plumb_bob) in the same frame;
    - ``/lms/points``, ``/ldmrs/points`` ``PointCloud2`` in the LiDARs' own frames (``cloud="packed"``: the native
      fields and bytes; ``"ouster"``: x, y, z in the 48-byte Ouster layout);
    - ``/gps/fix`` ``NavSatFix`` (status 0, the native covariance type: APPROXIMATED, UNKNOWN for a degraded fix);
    - the pose: ``pose="odom"``: ``/odom`` ``nav_msgs/Odometry`` map -> base_link; ``pose="tf"``: ``/tf`` with
      map -> odom -> base_link, odom static (``odom="static"``, identity on /tf_static) or moving (``"moving"``:
      :func:`odom_drift`, both edges on /tf at each pose time); ``pose="both"``: ``/odom`` and ``/tf`` (two topics
      that can place the camera, as many robots record); ``pose="none"``: no pose at all (the fixes only);
    - ``/tf_static``: base_link -> stereo_centre_link -> stereo_centre_optical_frame, base_link -> each LiDAR, and
      ``utm -> map`` carrying the native world -> map offset in ENU, so two drives' bags compare in ``utm``.

    The conversion matrices are those above (ENU_NED, VEHICLE_BASE_LINK, LINK_OPTICAL).
    """
    drive = read_native(native_mcap)
    base_of_vehicle = np.linalg.inv(VEHICLE_BASE_LINK)
    _image_frame, T_vehicle_image = native_camera(drive)
    T_base_optical = base_of_vehicle @ T_vehicle_image
    T_base_camera_link = T_base_optical @ np.linalg.inv(LINK_OPTICAL)
    t0 = drive.messages[0][1]
    lidars = {msg.frame_id for topic, _, msg in drive.messages if topic in NATIVE_CLOUDS}
    static_edges = [("base_link", CAMERA_LINK, T_base_camera_link), (CAMERA_LINK, CAMERA_OPTICAL, LINK_OPTICAL),
                    *(("base_link", lidar, base_of_vehicle @ drive.static[("vehicle", lidar)]) for lidar in
                      sorted(lidars))]
    if ("world", "map") in drive.static:
        static_edges.append(("utm", "map", ENU_NED @ drive.static[("world", "map")] @ np.linalg.inv(ENU_NED)))
    if pose in ("tf", "both") and odom == "static":
        static_edges.append(("map", "odom", np.eye(4)))
    out: list[Msg] = [Msg("/tf_static", "tf2_msgs/msg/TFMessage", t0, tf_message2(t0, static_edges))]
    for topic, t, msg in drive.messages:
        if topic == NATIVE_POSE:
            p, q = msg.pose.position, msg.pose.orientation
            T_map_base = ENU_NED @ matrix((p.x, p.y, p.z), (q.x, q.y, q.z, q.w)) @ VEHICLE_BASE_LINK
            out += _pose_messages(t, t0, T_map_base, pose, odom)
        elif topic == NATIVE_IMAGE:
            out.append(_image_message(t, msg, image, raw_encoding))
        elif topic == NATIVE_INFO:
            K = np.asarray(msg.K, dtype=float).reshape(3, 3)
            out.append(Msg(INFO_TOPIC, "sensor_msgs/msg/CameraInfo", t,
                           camera_info2(t, CAMERA_OPTICAL, msg.width, msg.height, K)))
        elif topic in NATIVE_CLOUDS:
            out.append(Msg(NATIVE_CLOUDS[topic], "sensor_msgs/msg/PointCloud2", t, _cloud_message(t, msg, cloud)))
        elif topic == NATIVE_FIX:
            out.append(Msg(FIX_TOPIC, "sensor_msgs/msg/NavSatFix", t,
                           nav_sat_fix2(t, "gps", msg.latitude, msg.longitude, msg.altitude, 0,
                                        list(msg.position_covariance), int(msg.position_covariance_type))))
    write_ros2_bag(out_folder, [Msg(m.topic, m.msgtype, m.log_ns + latency_ns, m.msg) for m in out])
    return out_folder


def _pose_messages(t: int, t0: int, T_map_base: np.ndarray, pose: str, odom: str) -> list[Msg]:
    out = []
    if pose in ("odom", "both"):
        out.append(Msg(ODOM_TOPIC, "nav_msgs/msg/Odometry", t, odometry2(t, "map", "base_link", T_map_base)))
    if pose in ("tf", "both") and odom == "static":
        out.append(Msg("/tf", "tf2_msgs/msg/TFMessage", t, tf_message2(t, [("odom", "base_link", T_map_base)])))
    elif pose in ("tf", "both"):
        T_map_odom = odom_drift(t, t0)
        out += [Msg("/tf", "tf2_msgs/msg/TFMessage", t, tf_message2(t, [("map", "odom", T_map_odom)])),
                Msg("/tf", "tf2_msgs/msg/TFMessage", t,
                    tf_message2(t, [("odom", "base_link", np.linalg.inv(T_map_odom) @ T_map_base)]))]
    return out


def _image_message(t: int, msg: Any, image: str, raw_encoding: str) -> Msg:
    if image == "compressed":
        fmt = f"rgb8; {'png' if msg.format == 'png' else 'jpeg'} compressed bgr8"
        return Msg(IMAGE_TOPIC["compressed"], "sensor_msgs/msg/CompressedImage", t,
                   compressed_image2(t, CAMERA_OPTICAL, fmt, msg.data))
    bgr = cv2.imdecode(np.frombuffer(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
    pixels = bgr[:, :, ::-1] if raw_encoding == "rgb8" else bgr
    h, w = pixels.shape[:2]
    return Msg(IMAGE_TOPIC["raw"], "sensor_msgs/msg/Image", t,
               image2(t, CAMERA_OPTICAL, raw_encoding, w, h, np.ascontiguousarray(pixels).tobytes(), w * 3))


_FOXGLOVE_TO_ROS_DATATYPE = {1: UINT8, 2: INT8, 3: UINT16, 4: INT16, 5: UINT32, 6: INT32, 7: FLOAT32, 8: FLOAT64}


def _cloud_message(t: int, msg: Any, cloud: str) -> Any:
    n = len(msg.data) // msg.point_stride
    if cloud == "packed":
        fields = [Field(f.name, f.offset, _FOXGLOVE_TO_ROS_DATATYPE[f.type]) for f in msg.fields]
        return pointcloud2(t, msg.frame_id, fields, msg.point_stride, n, 1, len(msg.data), msg.data)
    records = np.frombuffer(msg.data, dtype=np.dtype({"names": ["x", "y", "z"], "formats": ["<f4"] * 3,
                                                      "offsets": [0, 4, 8], "itemsize": msg.point_stride}))
    xyz = np.column_stack([records["x"], records["y"], records["z"]]).astype(np.float32)
    fields, step = OUSTER
    data, height, row_step = pack_points(xyz, fields, step, n)
    return pointcloud2(t, msg.frame_id, fields, step, n, height, row_step, data)


def read_ros2_bag(folder: Path) -> list[tuple[str, int, Any]]:
    """(topic, log time, rosbags message) of every message of a rosbag2 folder, read with rosbags' AnyReader."""
    from rosbags.highlevel import AnyReader

    out = []
    with AnyReader([folder]) as reader:
        for connection, t, raw in reader.messages():
            out.append((connection.topic, t, reader.deserialize(raw, connection.msgtype)))
    return out


def bag_bytes(msg: Any, msgtype: str) -> bytes:
    """CDR bytes of a rosbags ROS 2 message (what a bag holds for it)."""
    return bytes(ROS2.serialize_cdr(msg, msgtype))


def ros1_bytes(msg: Any, msgtype: str) -> bytes:
    """ROS 1 bytes of a rosbags ROS 1 message, through mcap-ros1-support's genpy classes (what its Writer writes)."""
    ros1_name = msgtype.replace("/msg/", "/")
    cls = genpy_dynamic.generate_dynamic(ros1_name, ros1_definition(msgtype))[ros1_name]
    genpy_msg = cls()
    genpy_msg.deserialize(bytes(ROS1.serialize_ros1(msg, msgtype)))
    buffer = BytesIO()
    genpy_msg.serialize(buffer)
    return buffer.getvalue()


# ------------------------------------------------------------- Foxglove's schemas as ROS 2 messages (foxglove_msgs)

# written from Foxglove's published field lists (foxglove/schemas, ros_foxglove_msgs/ros2), for the fixtures only
_FOXGLOVE_MSGS = {
    "CompressedImage": "builtin_interfaces/Time timestamp\nstring frame_id\nuint8[] data\nstring format\n",
    "RawImage": "builtin_interfaces/Time timestamp\nstring frame_id\nuint32 width\nuint32 height\nstring encoding\n"
                "uint32 step\nuint8[] data\n",
    "CameraCalibration": "builtin_interfaces/Time timestamp\nstring frame_id\nuint32 width\nuint32 height\n"
                         "string distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\n",
    "PackedElementField": "uint8 UNKNOWN=0\nuint8 UINT8=1\nuint8 INT8=2\nuint8 UINT16=3\nuint8 INT16=4\n"
                          "uint8 UINT32=5\nuint8 INT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n"
                          "string name\nuint32 offset\nuint8 type\n",
    "PointCloud": "builtin_interfaces/Time timestamp\nstring frame_id\ngeometry_msgs/Pose pose\nuint32 point_stride\n"
                  "foxglove_msgs/PackedElementField[] fields\nuint8[] data\n",
    "LaserScan": "builtin_interfaces/Time timestamp\nstring frame_id\ngeometry_msgs/Pose pose\nfloat64 start_angle\n"
                 "float64 end_angle\nfloat64[] ranges\nfloat64[] intensities\n",
    "PoseInFrame": "builtin_interfaces/Time timestamp\nstring frame_id\ngeometry_msgs/Pose pose\n",
    "PosesInFrame": "builtin_interfaces/Time timestamp\nstring frame_id\ngeometry_msgs/Pose[] poses\n",
    "FrameTransform": "builtin_interfaces/Time timestamp\nstring parent_frame_id\nstring child_frame_id\n"
                      "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
    "FrameTransforms": "foxglove_msgs/FrameTransform[] transforms\n",
    "LocationFix": "builtin_interfaces/Time timestamp\nstring frame_id\nfloat64 latitude\nfloat64 longitude\n"
                   "float64 altitude\nfloat64[9] position_covariance\nuint8 UNKNOWN=0\nuint8 APPROXIMATED=1\n"
                   "uint8 DIAGONAL_KNOWN=2\nuint8 KNOWN=3\nuint8 position_covariance_type\n",
}
FOXGLOVE2 = get_typestore(Stores.ROS2_HUMBLE)
for _name, _text in _FOXGLOVE_MSGS.items():
    FOXGLOVE2.register(get_types_from_msg(_text, f"foxglove_msgs/msg/{_name}"))


def foxglove_ros2_definition(name: str) -> str:
    """The full ``ros2msg`` text of ``foxglove_msgs/msg/<name>`` with its dependencies, as rosbags generates it."""
    return FOXGLOVE2.generate_msgdef(f"foxglove_msgs/msg/{name}", ros_version=2)[0]
