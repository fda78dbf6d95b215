"""Every dialect x kind: one log per dialect written by an independent library (tests/ros_bags.py), each topic's
messages decoded by its dialect into the records the test knows (the same image, calibration, cloud, pose,
transforms and fix in every dialect)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from scipy.spatial.transform import Rotation

from tests.ros_bags import (
    T1,
    T2,
    XYZ,
    Msg,
    b64,
    camera_info2,
    channel_messages,
    compressed_image2,
    foxglove_ros2_definition,
    image2,
    imu2,
    json_time,
    laser_scan2,
    matrix,
    nav_sat_fix2,
    odometry2,
    pack_points,
    pointcloud2,
    pose2,
    quaternion_xyzw,
    tf_message2,
    transform_stamped2,
    write_foxglove_json,
    write_foxglove_protobuf,
    write_ros1_mcap,
    write_ros2_bag,
    write_ros2_mcap,
)
from vpr_mcap import registry
from vpr_mcap.io.sources.base import ChannelType, Dialect
from vpr_mcap.io.sources.calibration import intrinsics
from vpr_mcap.io.sources.foxglove import FoxgloveJson, FoxgloveProtobuf
from vpr_mcap.io.sources.images import rgb_pixels
from vpr_mcap.io.sources.records import Calibration, Cloud, Fix, Image, Imu, Kind, Pose, Record, Transforms
from vpr_mcap.io.sources.ros1 import Ros1
from vpr_mcap.io.sources.ros2 import Ros2

STAMP = 1_700_000_000_123_456_789
SEC, NSEC = divmod(STAMP, 1_000_000_000)
Q = Rotation.from_euler("xyz", [0.1, -0.2, 0.3]).as_quat()
T = matrix((1.5, -2.25, 3.0), Q)
T_CHILD = matrix((0.2, 0.0, 1.1), Rotation.from_euler("z", 0.5).as_quat())
RGB = np.random.default_rng(5).integers(0, 256, (4, 6, 3), dtype=np.uint8)
PNG = cv2.imencode(".png", RGB[:, :, ::-1])[1].tobytes()
K = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
D = [0.1, -0.05, 0.001, 0.002, 0.0]
CLOUD = np.random.default_rng(6).uniform(-20, 20, (5, 3)).astype(np.float32)
RANGES = [1.0, 2.0, 3.0]  # at 0, 0.5, 1.0 rad
SCAN = np.array([[r * np.cos(a), r * np.sin(a), 0.0] for r, a in zip(RANGES, (0.0, 0.5, 1.0), strict=True)])
LAT, LON, ALT = 51.7529, -1.2615, 60.3
COVARIANCE = np.diag([1.0, 2.0, 3.0])
DIAGONAL_KNOWN = 2


def _image(record: Record) -> None:
    assert isinstance(record, Image) and record.stamp_ns == STAMP and record.frame_id == "cam_optical"
    np.testing.assert_array_equal(rgb_pixels(record), RGB)


def _calibration(record: Record) -> None:
    assert isinstance(record, Calibration) and record.stamp_ns == STAMP and record.frame_id == "cam_optical"
    K_, w, h = intrinsics(record)
    np.testing.assert_array_equal(K_, K)
    assert (w, h, record.distortion_model) == (640, 480, "plumb_bob") and record.distorted
    np.testing.assert_array_equal(record.D, D)
    np.testing.assert_array_equal(record.R, np.eye(3))
    np.testing.assert_array_equal(record.P[:, :3], K)


def _cloud(record: Record) -> None:
    assert isinstance(record, Cloud) and record.stamp_ns == STAMP and record.frame_id == "lidar"
    np.testing.assert_array_equal(record.points, CLOUD.astype(float))
    assert record.dropped == 0


def _scan(record: Record) -> None:
    assert isinstance(record, Cloud) and record.frame_id == "laser"
    np.testing.assert_allclose(record.points, SCAN, atol=1e-12)


def _pose(child: str) -> Callable[[Record], None]:
    def check(record: Record) -> None:
        assert isinstance(record, Pose) and record.stamp_ns == STAMP
        assert (record.frame_id, record.child_frame_id) == ("map", child)
        np.testing.assert_allclose(record.T, T, atol=1e-12)

    return check


def _transforms(n: int) -> Callable[[Record], None]:
    def check(record: Record) -> None:
        assert isinstance(record, Transforms) and len(record.transforms) == n
        first = record.transforms[0]
        assert (first.parent, first.child, first.stamp_ns) == ("map", "base_link", STAMP)
        np.testing.assert_allclose(first.T, T, atol=1e-12)
        if n > 1:
            assert (record.transforms[1].parent, record.transforms[1].child) == ("base_link", "lidar")
            np.testing.assert_allclose(record.transforms[1].T, T_CHILD, atol=1e-12)

    return check


def _fix(ok: bool = True, covariance: np.ndarray | None = COVARIANCE) -> Callable[[Record], None]:
    def check(record: Record) -> None:
        assert isinstance(record, Fix) and record.stamp_ns == STAMP and record.frame_id == "gps"
        assert (record.latitude, record.longitude, record.altitude, record.ok) == (LAT, LON, ALT, ok)
        if covariance is None:
            assert record.covariance is None
        else:
            np.testing.assert_array_equal(record.covariance, covariance)

    return check


def _imu(has_orientation: bool) -> Callable[[Record], None]:
    def check(record: Record) -> None:
        assert isinstance(record, Imu) and record.stamp_ns == STAMP and record.frame_id == "imu"
        if has_orientation:
            np.testing.assert_array_equal(record.orientation, Q)
        else:
            assert record.orientation is None
        np.testing.assert_array_equal(record.angular_velocity, [0.1, 0.2, 0.3])
        np.testing.assert_array_equal(record.linear_acceleration, [0.0, 0.5, 9.81])

    return check


# topic -> (kind, check): what every dialect's log holds on that topic
CHECKS: dict[str, tuple[Kind, Callable[[Record], None]]] = {
    "/image_raw": (Kind.IMAGE, _image),
    "/image_compressed": (Kind.IMAGE, _image),
    "/camera_info": (Kind.CALIBRATION, _calibration),
    "/points": (Kind.CLOUD, _cloud),
    "/scan": (Kind.CLOUD, _scan),
    "/odom": (Kind.POSE, _pose("base_link")),
    "/pose": (Kind.POSE, _pose("")),
    "/pose_covariance": (Kind.POSE, _pose("")),
    "/poses": (Kind.POSE, _pose("")),
    "/tf": (Kind.TRANSFORMS, _transforms(2)),
    "/tf_one": (Kind.TRANSFORMS, _transforms(1)),
    "/tf_old": (Kind.TRANSFORMS, _transforms(2)),
    "/fix": (Kind.FIX, _fix()),
    "/fix_none": (Kind.FIX, _fix(ok=False, covariance=None)),
    "/fix_unknown": (Kind.FIX, _fix(covariance=None)),
    "/fix_zero": (Kind.FIX, _fix(covariance=None)),  # "approximated" but all zero: no variance known
    "/imu": (Kind.IMU, _imu(True)),
    "/imu_no_orientation": (Kind.IMU, _imu(False)),
}
DIALECTS: list[Dialect] = [FoxgloveProtobuf(), FoxgloveJson(), Ros2(), Ros1()]


def _check_log(path: Path, dialect: Dialect, topics: set[str]) -> None:
    found = channel_messages(path)
    assert set(found) == topics
    for topic, (channel, messages) in found.items():
        readers = [d.name for d in DIALECTS if d.reads(channel)]
        assert readers == [dialect.name], (topic, readers)
        kind, check = CHECKS[topic]
        assert dialect.kind_of(channel) == kind, topic
        decode = dialect.decoder(channel)
        for _log_time, data in messages:
            check(decode(data))


# ------------------------------------------------------------------------------------------------ ROS 2


def _ros2_messages() -> list[Msg]:
    cloud, height, row_step = pack_points(CLOUD.astype(float), XYZ[0], XYZ[1], len(CLOUD))
    tfs = tf_message2(STAMP, [("map", "base_link", T), ("base_link", "lidar", T_CHILD)])
    pose_cov = T2["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=odometry2(STAMP, "map", "", T).header,
        pose=T2["geometry_msgs/msg/PoseWithCovariance"](pose=pose2(T), covariance=np.zeros(36)))
    return [
        Msg("/image_raw", "sensor_msgs/msg/Image", STAMP,
            image2(STAMP, "cam_optical", "rgb8", 6, 4, RGB.tobytes(), 18)),
        Msg("/image_compressed", "sensor_msgs/msg/CompressedImage", STAMP,
            compressed_image2(STAMP, "cam_optical", "rgb8; png compressed bgr8", PNG)),
        Msg("/camera_info", "sensor_msgs/msg/CameraInfo", STAMP, camera_info2(STAMP, "cam_optical", 640, 480, K, D)),
        Msg("/points", "sensor_msgs/msg/PointCloud2", STAMP,
            pointcloud2(STAMP, "lidar", XYZ[0], XYZ[1], len(CLOUD), height, row_step, cloud)),
        Msg("/scan", "sensor_msgs/msg/LaserScan", STAMP, laser_scan2(STAMP, "laser", 0.0, 0.5, RANGES, 0.1, 10.0)),
        Msg("/odom", "nav_msgs/msg/Odometry", STAMP, odometry2(STAMP, "map", "base_link", T)),
        Msg("/pose", "geometry_msgs/msg/PoseStamped", STAMP,
            T2["geometry_msgs/msg/PoseStamped"](header=pose_cov.header, pose=pose2(T))),
        Msg("/pose_covariance", "geometry_msgs/msg/PoseWithCovarianceStamped", STAMP, pose_cov),
        Msg("/tf", "tf2_msgs/msg/TFMessage", STAMP, tfs),
        Msg("/tf_one", "geometry_msgs/msg/TransformStamped", STAMP, transform_stamped2(STAMP, "map", "base_link", T)),
        Msg("/fix", "sensor_msgs/msg/NavSatFix", STAMP,
            nav_sat_fix2(STAMP, "gps", LAT, LON, ALT, 0, COVARIANCE.ravel(), DIAGONAL_KNOWN)),
        Msg("/fix_none", "sensor_msgs/msg/NavSatFix", STAMP, nav_sat_fix2(STAMP, "gps", LAT, LON, ALT, -1)),
        Msg("/fix_unknown", "sensor_msgs/msg/NavSatFix", STAMP, nav_sat_fix2(STAMP, "gps", LAT, LON, ALT, 0)),
        Msg("/fix_zero", "sensor_msgs/msg/NavSatFix", STAMP,
            nav_sat_fix2(STAMP, "gps", LAT, LON, ALT, 0, covariance_type=1)),
        Msg("/imu", "sensor_msgs/msg/Imu", STAMP, imu2(STAMP, "imu", Q, (0.1, 0.2, 0.3), (0.0, 0.5, 9.81))),
        Msg("/imu_no_orientation", "sensor_msgs/msg/Imu", STAMP,
            imu2(STAMP, "imu", (0, 0, 0, 0), (0.1, 0.2, 0.3), (0.0, 0.5, 9.81), has_orientation=False)),
    ]


@pytest.mark.parametrize("compressed", [False, True])
def test_ros2_bag_of_every_type(tmp_path, compressed):
    messages = _ros2_messages()
    mcap = write_ros2_bag(tmp_path / "bag", messages, compressed=compressed)
    assert (tmp_path / "bag" / "metadata.yaml").is_file()
    _check_log(mcap, Ros2(), {m.topic for m in messages})


def _ros2_time(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _pose_dict(T_: np.ndarray) -> dict:
    """A pose as a dict (mcap-ros2-support's message form, and Foxglove's JSON)."""
    q = quaternion_xyzw(T_)
    return {"position": dict(zip("xyz", T_[:3, 3], strict=True)), "orientation": dict(zip("xyzw", q, strict=True))}


def _frame_transform_dict(parent: str, child: str, T_: np.ndarray, time: dict[str, int]) -> dict:
    pose = _pose_dict(T_)
    return {"timestamp": time, "parent_frame_id": parent, "child_frame_id": child,
            "translation": pose["position"], "rotation": pose["orientation"]}


def _foxglove_dicts(t: dict[str, int], blob: Callable[[bytes], Any], upper: bool) -> list[Msg]:
    """The Foxglove schemas' messages as dicts (type names without package): as mcap-ros2-support writes
    ``foxglove_msgs`` (``blob`` bytes as they are, times sec/nanosec, calibration ``k d r p``) or as Foxglove JSON
    (``blob`` base64, times sec/nsec, ``K D R P``: ``upper``)."""
    P = np.zeros((3, 4))
    P[:, :3] = K
    matrices = {"D": D, "K": K.ravel().tolist(), "R": np.eye(3).ravel().tolist(), "P": P.ravel().tolist()}
    identity = _pose_dict(np.eye(4))
    return [
        Msg("/image_raw", "RawImage", STAMP, {"timestamp": t, "frame_id": "cam_optical", "width": 6, "height": 4,
                                               "encoding": "rgb8", "step": 18, "data": blob(RGB.tobytes())}),
        Msg("/image_compressed", "CompressedImage", STAMP, {"timestamp": t, "frame_id": "cam_optical",
                                                             "data": blob(PNG), "format": "png"}),
        Msg("/camera_info", "CameraCalibration", STAMP,
            {"timestamp": t, "frame_id": "cam_optical", "width": 640, "height": 480, "distortion_model": "plumb_bob",
             **{(k if upper else k.lower()): v for k, v in matrices.items()}}),
        Msg("/points", "PointCloud", STAMP,
            {"timestamp": t, "frame_id": "lidar", "pose": identity, "point_stride": 12,
             "fields": [{"name": a, "offset": 4 * i, "type": 7} for i, a in enumerate("xyz")],
             "data": blob(CLOUD.astype("<f4").tobytes())}),
        Msg("/scan", "LaserScan", STAMP, {"timestamp": t, "frame_id": "laser", "pose": identity, "start_angle": 0.0,
                                          "end_angle": 1.0, "ranges": RANGES, "intensities": []}),
        Msg("/pose", "PoseInFrame", STAMP, {"timestamp": t, "frame_id": "map", "pose": _pose_dict(T)}),
        Msg("/poses", "PosesInFrame", STAMP, {"timestamp": t, "frame_id": "map",
                                              "poses": [_pose_dict(T), _pose_dict(T_CHILD)]}),
        Msg("/tf_one", "FrameTransform", STAMP, _frame_transform_dict("map", "base_link", T, t)),
        Msg("/tf", "FrameTransforms", STAMP, {"transforms": [_frame_transform_dict("map", "base_link", T, t),
                                                             _frame_transform_dict("base_link", "lidar", T_CHILD, t)]}),
        Msg("/fix", "LocationFix", STAMP, {"timestamp": t, "frame_id": "gps", "latitude": LAT, "longitude": LON,
                                           "altitude": ALT, "position_covariance": COVARIANCE.ravel().tolist(),
                                           "position_covariance_type": DIAGONAL_KNOWN}),
        Msg("/fix_unknown", "LocationFix", STAMP, {"timestamp": t, "frame_id": "gps", "latitude": LAT,
                                                   "longitude": LON, "altitude": ALT,
                                                   "position_covariance": [0.0] * 9, "position_covariance_type": 0}),
    ]


def test_foxglove_msgs_as_ros2_messages(tmp_path):
    """foxglove_msgs/msg/* written by mcap-ros2-support (dicts, definitions generated by rosbags)."""
    messages = [Msg(m.topic, f"foxglove_msgs/msg/{m.msgtype}", m.log_ns, m.msg)
                for m in _foxglove_dicts(_ros2_time(STAMP), bytes, upper=False)]
    definitions = {m.msgtype: foxglove_ros2_definition(m.msgtype.rsplit("/", 1)[1]) for m in messages}
    path = write_ros2_mcap(tmp_path / "foxglove_ros2.mcap", messages, definitions)
    _check_log(path, Ros2(), {m.topic for m in messages})


# ------------------------------------------------------------------------------------------------ ROS 1


def _ros1_header(frame: str):
    return T1["std_msgs/msg/Header"](seq=3, stamp=T1["builtin_interfaces/msg/Time"](sec=SEC, nanosec=NSEC),
                                     frame_id=frame)


def _ros1_messages() -> list[Msg]:
    v3, quat = T1["geometry_msgs/msg/Vector3"], T1["geometry_msgs/msg/Quaternion"]
    P = np.zeros((3, 4))
    P[:, :3] = K
    roi = T1["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    cloud, height, row_step = pack_points(CLOUD.astype(float), XYZ[0], XYZ[1], len(CLOUD))
    tfs = [transform_stamped2(STAMP, "/map", "/base_link", T, T1, _ros1_header("/map")),
           transform_stamped2(STAMP, "base_link", "lidar", T_CHILD, T1, _ros1_header("base_link"))]
    zeros9, zeros36 = np.zeros(9), np.zeros(36)
    status = T1["sensor_msgs/msg/NavSatStatus"]

    def fix(status_: int, covariance: np.ndarray, kind: int):
        return T1["sensor_msgs/msg/NavSatFix"](header=_ros1_header("gps"), status=status(status=status_, service=1),
                                               latitude=LAT, longitude=LON, altitude=ALT,
                                               position_covariance=covariance, position_covariance_type=kind)

    def imu(orientation_covariance0: float, q):
        cov = zeros9.copy()
        cov[0] = orientation_covariance0
        return T1["sensor_msgs/msg/Imu"](header=_ros1_header("imu"), orientation=quat(x=q[0], y=q[1], z=q[2], w=q[3]),
                                         orientation_covariance=cov, angular_velocity=v3(x=0.1, y=0.2, z=0.3),
                                         angular_velocity_covariance=zeros9,
                                         linear_acceleration=v3(x=0.0, y=0.5, z=9.81),
                                         linear_acceleration_covariance=zeros9)

    twist = T1["geometry_msgs/msg/TwistWithCovariance"](
        twist=T1["geometry_msgs/msg/Twist"](linear=v3(x=0.0, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.0)),
        covariance=zeros36)
    pose_cov = T1["geometry_msgs/msg/PoseWithCovariance"](pose=pose2(T, T1), covariance=zeros36)
    return [
        Msg("/image_raw", "sensor_msgs/msg/Image", STAMP,
            T1["sensor_msgs/msg/Image"](header=_ros1_header("/cam_optical"), height=4, width=6, encoding="rgb8",
                                        is_bigendian=0, step=18, data=np.frombuffer(RGB.tobytes(), np.uint8))),
        Msg("/image_compressed", "sensor_msgs/msg/CompressedImage", STAMP,
            T1["sensor_msgs/msg/CompressedImage"](header=_ros1_header("cam_optical"), format="png",
                                                  data=np.frombuffer(PNG, np.uint8))),
        Msg("/camera_info", "sensor_msgs/msg/CameraInfo", STAMP,
            T1["sensor_msgs/msg/CameraInfo"](header=_ros1_header("cam_optical"), height=480, width=640,
                                             distortion_model="plumb_bob", D=np.array(D), K=K.ravel(),
                                             R=np.eye(3).ravel(), P=P.ravel(), binning_x=0, binning_y=0, roi=roi)),
        Msg("/points", "sensor_msgs/msg/PointCloud2", STAMP,
            pointcloud2(STAMP, "lidar", XYZ[0], XYZ[1], len(CLOUD), height, row_step, cloud, types=T1,
                        header=_ros1_header("lidar"))),
        Msg("/scan", "sensor_msgs/msg/LaserScan", STAMP,
            T1["sensor_msgs/msg/LaserScan"](header=_ros1_header("laser"), angle_min=0.0, angle_max=1.0,
                                            angle_increment=0.5, time_increment=0.0, scan_time=0.1, range_min=0.1,
                                            range_max=10.0, ranges=np.array(RANGES, np.float32),
                                            intensities=np.zeros(3, np.float32))),
        Msg("/odom", "nav_msgs/msg/Odometry", STAMP,
            T1["nav_msgs/msg/Odometry"](header=_ros1_header("map"), child_frame_id="/base_link", pose=pose_cov,
                                        twist=twist)),
        Msg("/pose", "geometry_msgs/msg/PoseStamped", STAMP,
            T1["geometry_msgs/msg/PoseStamped"](header=_ros1_header("map"), pose=pose2(T, T1))),
        Msg("/pose_covariance", "geometry_msgs/msg/PoseWithCovarianceStamped", STAMP,
            T1["geometry_msgs/msg/PoseWithCovarianceStamped"](header=_ros1_header("map"), pose=pose_cov)),
        Msg("/tf", "tf2_msgs/msg/TFMessage", STAMP, T1["tf2_msgs/msg/TFMessage"](transforms=tfs)),
        Msg("/tf_old", "tf/msg/tfMessage", STAMP, T1["tf/msg/tfMessage"](transforms=tfs)),
        Msg("/tf_one", "geometry_msgs/msg/TransformStamped", STAMP, tfs[0]),
        Msg("/fix", "sensor_msgs/msg/NavSatFix", STAMP, fix(0, COVARIANCE.ravel(), DIAGONAL_KNOWN)),
        Msg("/fix_none", "sensor_msgs/msg/NavSatFix", STAMP, fix(-1, zeros9, 0)),
        Msg("/fix_unknown", "sensor_msgs/msg/NavSatFix", STAMP, fix(0, zeros9, 0)),
        Msg("/imu", "sensor_msgs/msg/Imu", STAMP, imu(0.01, Q)),
        Msg("/imu_no_orientation", "sensor_msgs/msg/Imu", STAMP, imu(-1.0, (0, 0, 0, 1))),
    ]


def test_ros1_log_of_every_type(tmp_path):
    """What ``mcap convert`` makes of a ROS 1 bag (mcap-ros1-support's writer): ROS 1 names, ``ros1msg`` schemas,
    upper-case CameraInfo matrices, tf's leading slashes."""
    messages = _ros1_messages()
    path = write_ros1_mcap(tmp_path / "ros1.mcap", messages)
    found = channel_messages(path)
    assert found["/image_raw"][0].schema_name == "sensor_msgs/Image"
    assert found["/tf_old"][0].schema_name == "tf/tfMessage"
    _check_log(path, Ros1(), {m.topic for m in messages})


# -------------------------------------------------------------------------------------- Foxglove schemas


def _protobuf_pose(msg, T_: np.ndarray) -> None:
    q = quaternion_xyzw(T_)
    msg.position.x, msg.position.y, msg.position.z = T_[:3, 3]
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = q


def _protobuf_transform(parent: str, child: str, T_: np.ndarray) -> FrameTransform:
    msg = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    msg.timestamp.FromNanoseconds(STAMP)
    q = quaternion_xyzw(T_)
    msg.translation.x, msg.translation.y, msg.translation.z = T_[:3, 3]
    msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = q
    return msg


def _stamped(msg):
    msg.timestamp.FromNanoseconds(STAMP)
    return msg


def _protobuf_messages() -> list[Msg]:
    P = np.zeros((3, 4))
    P[:, :3] = K
    cloud = _stamped(PointCloud(frame_id="lidar", point_stride=12, data=CLOUD.astype("<f4").tobytes()))
    for i, axis in enumerate("xyz"):
        cloud.fields.add(name=axis, offset=4 * i, type=PackedElementField.FLOAT32)
    scan = _stamped(LaserScan(frame_id="laser", start_angle=0.0, end_angle=1.0, ranges=RANGES))
    pose = _stamped(PoseInFrame(frame_id="map"))
    _protobuf_pose(pose.pose, T)
    poses = _stamped(PosesInFrame(frame_id="map"))
    _protobuf_pose(poses.poses.add(), T)
    _protobuf_pose(poses.poses.add(), T_CHILD)
    return [
        Msg("/image_raw", "", STAMP, _stamped(RawImage(frame_id="cam_optical", width=6, height=4, encoding="rgb8",
                                                       step=18, data=RGB.tobytes()))),
        Msg("/image_compressed", "", STAMP, _stamped(CompressedImage(frame_id="cam_optical", data=PNG, format="png"))),
        Msg("/camera_info", "", STAMP, _stamped(CameraCalibration(
            frame_id="cam_optical", width=640, height=480, distortion_model="plumb_bob", D=D, K=K.ravel(),
            R=np.eye(3).ravel(), P=P.ravel()))),
        Msg("/points", "", STAMP, cloud),
        Msg("/scan", "", STAMP, scan),
        Msg("/pose", "", STAMP, pose),
        Msg("/poses", "", STAMP, poses),
        Msg("/tf_one", "", STAMP, _protobuf_transform("map", "base_link", T)),
        Msg("/tf", "", STAMP, FrameTransforms(transforms=[_protobuf_transform("map", "base_link", T),
                                                          _protobuf_transform("base_link", "lidar", T_CHILD)])),
        Msg("/fix", "", STAMP, _stamped(LocationFix(frame_id="gps", latitude=LAT, longitude=LON, altitude=ALT,
                                                    position_covariance=COVARIANCE.ravel(),
                                                    position_covariance_type=DIAGONAL_KNOWN))),
        Msg("/fix_unknown", "", STAMP, _stamped(LocationFix(frame_id="gps", latitude=LAT, longitude=LON,
                                                            altitude=ALT, position_covariance=[0.0] * 9))),
    ]


def test_foxglove_protobuf_log_of_every_type(tmp_path):
    """Foxglove-SDK style protobuf messages (mcap-protobuf-support's writer), including the types the project does
    not write itself (RawImage, LaserScan, PosesInFrame, FrameTransforms)."""
    messages = _protobuf_messages()
    path = write_foxglove_protobuf(tmp_path / "foxglove.mcap", messages)
    _check_log(path, FoxgloveProtobuf(), {m.topic for m in messages})


def test_foxglove_json_log_of_every_type(tmp_path):
    """Foxglove's JSON schemas: times {sec, nsec}, bytes base64, enums by number (and by name), a field a newer
    schema added ignored."""
    messages = [Msg(m.topic, f"foxglove.{m.msgtype}", m.log_ns, m.msg)
                for m in _foxglove_dicts(json_time(STAMP), b64, upper=True)]
    by_topic = {m.topic: m.msg for m in messages}
    by_topic["/points"]["fields"][1]["type"] = "FLOAT32"
    by_topic["/fix"]["a_field_of_a_newer_schema"] = 1
    del by_topic["/fix_unknown"]["position_covariance"]
    path = write_foxglove_json(tmp_path / "foxglove_json.mcap", messages)
    _check_log(path, FoxgloveJson(), {m.topic for m in messages})


def test_the_dialects_are_registered_plugins():
    assert registry.names("dialect") == ["foxglove-json", "foxglove-protobuf", "ros1", "ros2"]
    for name in registry.names("dialect"):
        dialect = registry.build("dialect", name)
        assert dialect.name == name


def test_types_no_role_takes_have_no_kind():
    for dialect, channel in [
            (Ros2(), ChannelType("cdr", "std_msgs/msg/String", "ros2msg", b"string data\n")),
            (Ros1(), ChannelType("ros1", "rosgraph_msgs/Log", "ros1msg", b"")),
            (FoxgloveProtobuf(), ChannelType("protobuf", "foxglove.ImageAnnotations", "protobuf", b"")),
            (FoxgloveJson(), ChannelType("json", "foxglove.SceneUpdate", "jsonschema", b"{}"))]:
        assert dialect.reads(channel) and dialect.kind_of(channel) is None
