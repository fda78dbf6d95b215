"""LiDAR messages of every layout -> finite x, y, z (vpr_mcap/io/sources/clouds.py), from bytes rosbags wrote.

Known points are packed into realistic layouts (Ouster's 48-byte points, Velodyne's packed 22, float64, organised
clouds with padded rows, big-endian; tests/ros_bags.py), serialized by rosbags and decoded by the ``ros2`` dialect.
"""

from __future__ import annotations

import numpy as np
import pytest
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan

from tests.ros_bags import (
    DOUBLES,
    FLOAT32,
    INT16,
    OUSTER,
    ROS2,
    VELODYNE,
    XYZ,
    Field,
    bag_bytes,
    laser_scan2,
    pack_points,
    pointcloud2,
)
from vpr_mcap.errors import UnusableMessage
from vpr_mcap.geometry.se3 import transform_points
from vpr_mcap.io.codecs import pointcloud_from_array, pose_to_msg
from vpr_mcap.io.sources.base import ChannelType
from vpr_mcap.io.sources.clouds import foxglove_cloud_points, foxglove_laser_scan_points, pointcloud2_xyz
from vpr_mcap.io.sources.records import Cloud
from vpr_mcap.io.sources.ros2 import Ros2

RNG = np.random.default_rng(3)
POINTS = RNG.uniform(-50, 50, (20, 3))


def _decode(msg, msgtype: str = "sensor_msgs/msg/PointCloud2") -> Cloud:
    channel = ChannelType("cdr", msgtype, "ros2msg", ROS2.generate_msgdef(msgtype, ros_version=2)[0].encode())
    record = Ros2().decoder(channel)(bag_bytes(msg, msgtype))
    assert isinstance(record, Cloud)
    return record


def _cloud(layout, xyz=POINTS, width=None, row_step=None, big_endian=False) -> Cloud:
    fields, step = layout
    width = width or len(xyz)
    data, height, row_step = pack_points(xyz, fields, step, width, row_step, big_endian)
    return _decode(pointcloud2(7, "lidar", fields, step, width, height, row_step, data, big_endian))


def _as_stored(layout, xyz=POINTS) -> np.ndarray:
    x_type = next(f.datatype for f in layout[0] if f.name == "x")
    return xyz.astype(np.float32).astype(float) if x_type == FLOAT32 else xyz


@pytest.mark.parametrize("layout", [OUSTER, VELODYNE, DOUBLES, XYZ], ids=["ouster", "velodyne", "float64", "xyz"])
@pytest.mark.parametrize("big_endian", [False, True])
def test_layouts_give_the_packed_points(layout, big_endian):
    cloud = _cloud(layout, big_endian=big_endian)
    assert cloud.frame_id == "lidar" and cloud.stamp_ns == 7 and cloud.dropped == 0
    assert cloud.points.dtype == np.float64
    np.testing.assert_array_equal(cloud.points, _as_stored(layout))


def test_an_organised_cloud_with_padded_rows_reads_row_by_row():
    fields, step = OUSTER
    cloud = _cloud(OUSTER, width=5, row_step=5 * step + 7)  # 4 rows of 5, 7 bytes of padding after each
    np.testing.assert_array_equal(cloud.points, _as_stored(OUSTER))


def test_integer_coordinates_are_read_as_numbers():
    layout = ((Field("x", 0, INT16), Field("y", 2, INT16), Field("z", 4, INT16)), 6)
    xyz = RNG.integers(-3000, 3000, (10, 3)).astype(float)
    np.testing.assert_array_equal(_cloud(layout, xyz).points, xyz)


def test_non_finite_points_are_dropped_and_counted():
    xyz = POINTS.copy()
    xyz[[2, 5]] = np.nan
    xyz[9, 1] = np.inf
    cloud = _cloud(OUSTER, xyz, width=5)
    assert cloud.dropped == 3
    keep = np.ones(len(xyz), bool)
    keep[[2, 5, 9]] = False
    np.testing.assert_array_equal(cloud.points, _as_stored(OUSTER, xyz[keep]))


def test_a_cloud_of_no_finite_point_is_unusable():
    with pytest.raises(UnusableMessage, match="none of its 20 points is finite"):
        _cloud(XYZ, np.full((20, 3), np.nan))


def test_an_empty_cloud_is_an_empty_record():
    fields, step = XYZ
    cloud = _decode(pointcloud2(7, "lidar", fields, step, 0, 1, 0, b""))
    assert cloud.points.shape == (0, 3) and cloud.dropped == 0


def _xyz(fields, width, height, point_step, row_step, size):
    return pointcloud2_xyz([Field(*f) for f in fields], width, height, point_step, row_step, bytes(size), False)


XYZ_FIELDS = [("x", 0, FLOAT32), ("y", 4, FLOAT32), ("z", 8, FLOAT32)]


@pytest.mark.parametrize(("args", "why"), [
    ((XYZ_FIELDS, 10, 1, 10, 100, 100), "point_step 10 is shorter than its fields, which end at byte 12"),
    ((XYZ_FIELDS + [("intensity", 12, FLOAT32)], 10, 1, 12, 120, 120), "point_step 12 is shorter than its fields, "
                                                                        "which end at byte 16"),
    ((XYZ_FIELDS, 10, 2, 12, 100, 200), "row_step 100 is shorter than its 10 points of point_step 12"),
    ((XYZ_FIELDS, 10, 2, 12, 120, 239), "needs 240 bytes, has 239"),
    ((XYZ_FIELDS, 10, 2, 12, 120, 241), "needs 240 bytes, has 241"),
    ((XYZ_FIELDS, 2**32 - 1, 2**32 - 1, 12, 12 * (2**32 - 1), 64),
     f"needs {(2**32 - 1) * 12 * (2**32 - 1)} bytes, has 64"),
    ((XYZ_FIELDS[:2], 10, 1, 12, 120, 120), "lacks z field"),
    (([("a", 0, FLOAT32)], 10, 1, 12, 120, 120), "lacks x/y/z fields"),
    ((XYZ_FIELDS[:2] + [("z", 8, 9)], 10, 1, 12, 120, 120), r"unknown datatype: z \(datatype 9\)"),
])
def test_layouts_that_disagree_with_the_data_are_unusable_in_one_line(args, why):
    with pytest.raises(UnusableMessage, match=why) as info:
        _xyz(*args)
    assert "\n" not in str(info.value)


def test_a_laser_scan_is_points_in_its_plane_within_its_range():
    ranges = [1.0, 2.0, np.nan, 0.05, 30.0, np.inf, 4.0]  # 0.05 below range_min, 30 above range_max
    cloud = _decode(laser_scan2(11, "laser", -0.5, 0.25, ranges, 0.1, 20.0), "sensor_msgs/msg/LaserScan")
    keep = [0, 1, 6]
    angles = -0.5 + 0.25 * np.array(keep)
    r = np.array(ranges, dtype=np.float32)[keep].astype(float)
    expected = np.column_stack([r * np.cos(angles), r * np.sin(angles), np.zeros(3)])
    np.testing.assert_allclose(cloud.points, expected, atol=1e-6)
    assert cloud.dropped == 4 and cloud.frame_id == "laser"


def test_a_foxglove_laser_scan_spans_start_to_end_angle_and_applies_its_pose():
    T = np.eye(4)
    T[:3, 3] = (1.0, 2.0, 3.0)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    msg = LaserScan(frame_id="laser", start_angle=0.0, end_angle=np.pi / 2, ranges=[2.0, float("nan"), 0.0, 1.0],
                    pose=pose_to_msg(T))
    points, dropped = foxglove_laser_scan_points(msg)
    expected = transform_points(T, np.array([[2.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    np.testing.assert_allclose(points, expected, atol=1e-12)
    assert dropped == 2  # the NaN and the zero range (no return)


def test_a_foxglove_point_cloud_applies_its_pose_and_drops_non_finite_points():
    xyz = POINTS.copy()
    xyz[3] = np.nan
    msg = pointcloud_from_array(xyz, ["x", "y", "z"], 5, "lidar")
    T = np.eye(4)
    T[:3, 3] = (10.0, -4.0, 0.5)
    msg.pose.CopyFrom(pose_to_msg(T))
    points, dropped = foxglove_cloud_points(msg)
    keep = np.isfinite(xyz).all(axis=1)
    np.testing.assert_allclose(points, xyz[keep].astype(np.float32).astype(float) + T[:3, 3], atol=1e-12)
    assert dropped == 1
