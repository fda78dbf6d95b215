"""Message times and frame names as every dialect stores them, read one way."""

from __future__ import annotations

from typing import Any


def stamp_ns(time: Any) -> int | None:
    """Nanoseconds of a message time: a ROS ``builtin_interfaces/Time`` (``sec``, ``nanosec``; ROS 1's ``time`` as
    rosbags decodes it) or a protobuf ``Timestamp`` (``seconds``, ``nanos``); None for a zero time (none set)."""
    if hasattr(time, "nanosec"):
        ns = int(time.sec) * 1_000_000_000 + int(time.nanosec)
    else:
        ns = int(time.seconds) * 1_000_000_000 + int(time.nanos)
    return ns or None


def ros_frame(frame_id: str) -> str:
    """A ROS frame name as tf2 uses it: without the leading ``/`` ROS 1's tf allowed (``/base_link``)."""
    return frame_id.lstrip("/")
