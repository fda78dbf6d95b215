"""The ``ros2`` dialect: CDR messages with ``ros2msg`` (or ``ros2idl``) schemas, as rosbag2 records them in MCAP.

Reads ``sensor_msgs/msg/`` Image, CompressedImage, CameraInfo, PointCloud2, LaserScan, NavSatFix, Imu;
``nav_msgs/msg/Odometry``; ``geometry_msgs/msg/`` PoseStamped, PoseWithCovarianceStamped, TransformStamped;
``tf2_msgs/msg/TFMessage``; and ``foxglove_msgs/msg/`` CompressedImage, RawImage, CameraCalibration, PointCloud,
LaserScan, PoseInFrame, PosesInFrame, FrameTransform(s), LocationFix (:mod:`vpr_mcap.io.sources.ros`).
"""

from __future__ import annotations

from vpr_mcap.io.sources.ros import RosDialect


class Ros2(RosDialect):
    """ROS 2 bags (rosbag2's MCAP storage, or any CDR + ros2msg log)."""

    name = "ros2"
    message_encoding = "cdr"
    schema_encodings = ("ros2msg", "ros2idl")
    ros_version = 2
