"""The ``ros1`` dialect: ROS 1 messages with ``ros1msg`` schemas, as ``mcap convert`` writes a ROS 1 bag.

The types of :mod:`vpr_mcap.io.sources.ros` under their ROS 1 names (``sensor_msgs/Image``, ...,
``tf2_msgs/TFMessage``, ``tf/tfMessage``); frame names lose the leading ``/`` ROS 1's tf allowed.
"""

from __future__ import annotations

from vpr_mcap.io.sources.ros import RosDialect


class Ros1(RosDialect):
    """ROS 1 bags converted to MCAP (``ros1`` messages, ``ros1msg`` schemas)."""

    name = "ros1"
    message_encoding = "ros1"
    schema_encodings = ("ros1msg",)
    ros_version = 1
