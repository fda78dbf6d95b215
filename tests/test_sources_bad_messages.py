"""Bad messages and bad schemas in every dialect: one line saying what is wrong, never a traceback, and memory
bounded by the message, not by what it declares (checked in a process whose address space is capped)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from tests.ros_bags import (
    ROS1,
    ROS2,
    XYZ,
    bag_bytes,
    camera_info2,
    image2,
    pack_points,
    pointcloud2,
    tf_message2,
)
from vpr_mcap.errors import UnusableMessage
from vpr_mcap.io.sources.base import ChannelType, UnreadableSchema
from vpr_mcap.io.sources.foxglove import FoxgloveJson, FoxgloveProtobuf
from vpr_mcap.io.sources.records import Calibration
from vpr_mcap.io.sources.ros1 import Ros1
from vpr_mcap.io.sources.ros2 import Ros2

ROOT = Path(__file__).resolve().parents[1]


def _channel(msgtype: str, text: str | None = None) -> ChannelType:
    text = text if text is not None else ROS2.generate_msgdef(msgtype, ros_version=2)[0]
    return ChannelType("cdr", msgtype, "ros2msg", text.encode())


def _one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text and text
    return text


def _cloud_bytes() -> bytes:
    data, height, row_step = pack_points(np.ones((4, 3)), XYZ[0], XYZ[1], 4)
    return bag_bytes(pointcloud2(1, "lidar", XYZ[0], XYZ[1], 4, height, row_step, data), "sensor_msgs/msg/PointCloud2")


MESSAGES = {
    "sensor_msgs/msg/Image": lambda: bag_bytes(image2(1, "c", "rgb8", 2, 2, bytes(12), 6), "sensor_msgs/msg/Image"),
    "sensor_msgs/msg/PointCloud2": _cloud_bytes,
    "tf2_msgs/msg/TFMessage": lambda: bag_bytes(tf_message2(1, [("map", "base_link", np.eye(4))]),
                                                "tf2_msgs/msg/TFMessage"),
    "sensor_msgs/msg/CameraInfo": lambda: bag_bytes(camera_info2(1, "c", 64, 48, np.array(
        [[50.0, 0, 32], [0, 50, 24], [0, 0, 1]])), "sensor_msgs/msg/CameraInfo"),
}


@pytest.mark.parametrize("msgtype", MESSAGES)
@pytest.mark.parametrize("keep", [0, 3, 0.5, -1])
def test_truncated_cdr_is_an_unusable_message(msgtype, keep):
    data = MESSAGES[msgtype]()
    cut = data[:int(len(data) * keep)] if isinstance(keep, float) else data[:keep] if keep >= 0 else data[:-5]
    decode = Ros2().decoder(_channel(msgtype))
    decode(data)  # the whole message decodes
    with pytest.raises(UnusableMessage, match=f"its CDR bytes do not decode as {msgtype}") as info:
        decode(cut)
    _one_line(info)


def test_ros1_bytes_that_do_not_fit_are_an_unusable_message():
    text = ROS1.generate_msgdef("geometry_msgs/msg/PoseStamped")[0]
    channel = ChannelType("ros1", "geometry_msgs/PoseStamped", "ros1msg", text.encode())
    with pytest.raises(UnusableMessage, match="its ROS 1 bytes do not decode as geometry_msgs/PoseStamped") as info:
        Ros1().decoder(channel)(b"\x01\x02\x03")
    _one_line(info)


@pytest.mark.parametrize(("dialect", "channel", "why"), [
    (Ros2(), _channel("sensor_msgs/msg/Image", "uint32 height\n%%% ][ not a field\n"), "does not parse"),
    (Ros2(), _channel("sensor_msgs/msg/Image", "uint32 height\n"), None),  # parses: a (strange) custom Image
    (Ros2(), ChannelType("cdr", "sensor_msgs/msg/Image", "ros2msg", b"\xff\xfe bytes"), "does not parse"),
    (Ros2(), _channel("sensor_msgs/msg/Imu", "my_msgs/Unknown reading\n"), "uses my_msgs/msg/Unknown without "
                                                                             "defining it"),
    (Ros2(), ChannelType("cdr", "sensor_msgs/msg/Image", "ros2idl", b"module sensor_msgs { garbage"),
     "does not parse"),
    (Ros1(), ChannelType("ros1", "sensor_msgs/Image", "ros1msg", b"Header header\n=== oops\nMSG: x"),
     "does not parse"),
    (FoxgloveProtobuf(), ChannelType("protobuf", "foxglove.PointCloud", "protobuf", b"not a descriptor set"),
     "descriptors do not load"),
    (FoxgloveProtobuf(), ChannelType("protobuf", "foxglove.Grid", "protobuf", b""), "not a type a role takes"),
    (FoxgloveJson(), ChannelType("json", "foxglove.PointCloud", "jsonschema", b"{not json"),
     "JSON schema does not parse"),
])
def test_a_schema_that_cannot_be_used_is_unreadable_in_one_line(dialect, channel, why):
    if why is None:
        dialect.decoder(channel)  # builds: what it decodes is checked per message
        return
    with pytest.raises(UnreadableSchema, match=why) as info:
        dialect.decoder(channel)
    _one_line(info)


def test_a_custom_definition_without_a_needed_field_makes_each_message_unusable():
    channel = _channel("sensor_msgs/msg/Image", "std_msgs/Header header\nuint32 height\n" + "=" * 80 +
                       "\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n")
    data = bytes(ROS2.serialize_cdr(ROS2.types["std_msgs/msg/Header"](
        stamp=ROS2.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="c"), "std_msgs/msg/Header"))
    data += b"\0" * (-(len(data) - 4) % 4) + (7).to_bytes(4, "little")
    with pytest.raises(UnusableMessage, match="definition has no field 'encoding'") as info:
        Ros2().decoder(channel)(data)
    _one_line(info)


def test_a_newer_definition_with_more_fields_still_decodes():
    """A CameraInfo definition with a field appended (as a later distribution might) and a writer that left
    builtin_interfaces out of the schema (taken from rosbags' bundled definitions)."""
    text = ROS2.generate_msgdef("sensor_msgs/msg/CameraInfo", ros_version=2)[0]
    head, _, rest = text.partition("=" * 80)
    newer = head + "float64 exposure_s\n" + "=" * 80 + rest
    newer = newer.replace("=" * 80 + "\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n", "")
    assert "MSG: builtin_interfaces/Time" not in newer
    data = MESSAGES["sensor_msgs/msg/CameraInfo"]()
    data += b"\0" * (-(len(data) - 4) % 8) + np.float64(0.01).tobytes()  # CDR aligns after the 4-byte header
    record = Ros2().decoder(_channel("sensor_msgs/msg/CameraInfo", newer))(data)
    assert isinstance(record, Calibration) and record.width == 64 and record.K[0, 0] == 50.0


# what rosbag2 writes for a type whose definition is IDL (rosidl's generated .idl, #include lines and all)
POSE_STAMPED_IDL = """================================================================================
IDL: geometry_msgs/msg/PoseStamped
// generated from rosidl_adapter/resource/msg.idl.em
// with input from geometry_msgs/msg/PoseStamped.msg

#include "geometry_msgs/msg/Pose.idl"
#include "std_msgs/msg/Header.idl"

module geometry_msgs {
  module msg {
    @verbatim (language="comment", text=
      "A Pose with reference coordinate frame and timestamp")
    struct PoseStamped {
      std_msgs::msg::Header header;

      geometry_msgs::msg::Pose pose;
    };
  };
};
"""


def _pose_stamped_bytes() -> bytes:
    T = ROS2.types
    return bag_bytes(T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=3, nanosec=0), frame_id="map"),
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=1.0, y=0.0, z=0.0),
                                         orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))),
        "geometry_msgs/msg/PoseStamped")


def test_an_idl_schema_decodes():
    channel = ChannelType("cdr", "geometry_msgs/msg/PoseStamped", "ros2idl", POSE_STAMPED_IDL.encode())
    record = Ros2().decoder(channel)(_pose_stamped_bytes())
    assert (record.frame_id, record.stamp_ns, record.T[0, 3]) == ("map", 3_000_000_000, 1.0)


def test_separator_lines_of_any_length_are_separators():
    text = ROS2.generate_msgdef("geometry_msgs/msg/PoseStamped", ros_version=2)[0].replace("=" * 80, "=" * 12)
    assert Ros2().decoder(_channel("geometry_msgs/msg/PoseStamped", text))(_pose_stamped_bytes()).T[0, 3] == 1.0


def test_a_zero_quaternion_pose_is_unusable():
    tf = tf_message2(1, [("map", "base_link", np.eye(4))])
    tf.transforms[0].transform.rotation.w = 0.0
    with pytest.raises(UnusableMessage, match="transform 'map' -> 'base_link': orientation is no rotation"):
        Ros2().decoder(_channel("tf2_msgs/msg/TFMessage"))(bag_bytes(tf, "tf2_msgs/msg/TFMessage"))


@pytest.mark.parametrize(("data", "why"), [
    (b"{not json", "JSON does not parse"),
    (json.dumps([1, 2]).encode(), "JSON list where a PointCloud object belongs"),
    (json.dumps({"data": "not base64!"}).encode(), "JSON field PointCloud.data does not fit its type"),
    (json.dumps({"point_stride": "twelve"}).encode(), "JSON field PointCloud.point_stride does not fit"),
    (json.dumps({"fields": [{"name": "x", "type": "NOT_A_TYPE"}]}).encode(), "JSON field PackedElementField.type"),
])
def test_foxglove_json_that_does_not_fit_its_schema_is_unusable(data, why):
    channel = ChannelType("json", "foxglove.PointCloud", "jsonschema", b"{}")
    with pytest.raises(UnusableMessage, match=why) as info:
        FoxgloveJson().decoder(channel)(data)
    _one_line(info)


def test_protobuf_bytes_that_do_not_parse_are_unusable_as_the_reader_says():
    from mcap_protobuf.schema import build_file_descriptor_set

    from vpr_mcap.messages import PointCloud

    channel = ChannelType("protobuf", "foxglove.PointCloud", "protobuf",
                          build_file_descriptor_set(PointCloud).SerializeToString())
    with pytest.raises(UnusableMessage, match="its foxglove.PointCloud bytes do not parse") as info:
        FoxgloveProtobuf().decoder(channel)(b"\x0a\xff\xff\xff")
    _one_line(info)


# every case declares far more than the 1.5 GB the process may map, in a message of a few hundred bytes
_HUGE = textwrap.dedent('''
    import struct, json, base64
    import numpy as np
    from tests.ros_bags import ROS2, XYZ, bag_bytes, image2, pointcloud2, tf_message2, laser_scan2
    from vpr_mcap.errors import UnusableMessage
    from vpr_mcap.io.sources.base import ChannelType
    from vpr_mcap.io.sources.foxglove import FoxgloveJson
    from vpr_mcap.io.sources.images import rgb_pixels
    from vpr_mcap.io.sources.ros2 import Ros2

    def ros2(msgtype, data, pixels=False):
        ch = ChannelType("cdr", msgtype, "ros2msg", ROS2.generate_msgdef(msgtype, ros_version=2)[0].encode())
        record = Ros2().decoder(ch)(data)
        return rgb_pixels(record) if pixels else record

    def patch(data, offset, value):
        data = bytearray(data)
        data[offset:offset + 4] = struct.pack("<I", value)
        return bytes(data)

    def declare(data, n, value):  # the length of the sequence of n zero bytes at the message's end, set to value
        return patch(data, data.rindex(struct.pack("<I", n) + bytes(n)), value)

    big = 0x7FFFFFFF
    cloud = pointcloud2(1, "l", XYZ[0], 12, 65535, 65535, 12 * 65535, bytes(48))
    image = image2(1, "c", "rgb8", 2, 2, bytes(12), 6)
    cases = {
        "cloud of 65535x65535 points in 48 bytes": lambda: ros2("sensor_msgs/msg/PointCloud2",
                                                                bag_bytes(cloud, "sensor_msgs/msg/PointCloud2")),
        "cloud data declared 2 GB": lambda: ros2("sensor_msgs/msg/PointCloud2", declare(
            bag_bytes(cloud, "sensor_msgs/msg/PointCloud2"), 48, big)),
        "image of 100000x100000 in 12 bytes": lambda: ros2("sensor_msgs/msg/Image", bag_bytes(
            image2(1, "c", "rgb8", 100000, 100000, bytes(12), 300000), "sensor_msgs/msg/Image"), True),
        "image data declared 2 GB": lambda: ros2("sensor_msgs/msg/Image", declare(
            bag_bytes(image, "sensor_msgs/msg/Image"), 12, big), True),
        "2^31 transforms": lambda: ros2("tf2_msgs/msg/TFMessage", patch(
            bag_bytes(tf_message2(1, [("a", "b", np.eye(4))]), "tf2_msgs/msg/TFMessage"), 4, big)),
        "scan of 2^31 ranges": lambda: ros2("sensor_msgs/msg/LaserScan", patch(
            bag_bytes(laser_scan2(1, "l", 0.0, 0.1, [1.0] * 4, 0.0, 9.0), "sensor_msgs/msg/LaserScan"),
            -2 * 16 - 4 - 4, big)),
        "foxglove RawImage of 65535 x 65535": lambda: rgb_pixels(FoxgloveJson().decoder(ChannelType(
            "json", "foxglove.RawImage", "jsonschema", b"{}"))(json.dumps({
                "width": 65535, "height": 65535, "step": 3 * 65535, "encoding": "rgb8",
                "data": base64.b64encode(bytes(64)).decode()}).encode())),
    }
    for name, case in cases.items():
        try:
            case()
            print(name, "-> DECODED")
        except UnusableMessage as exc:
            print(name, "-> unusable:", exc)
''')


@pytest.mark.skipif(shutil.which("prlimit") is None, reason="needs util-linux prlimit to cap the address space")
def test_huge_declared_sizes_are_refused_before_anything_is_allocated():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(["prlimit", f"--as={1_500_000_000}", sys.executable, "-c", _HUGE], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 7, done.stdout
    assert all("-> unusable:" in line for line in lines), done.stdout
    assert "needs 51538034700 bytes, has 48" in lines[0]
    assert all("Invalid sequence length 2147483647" in line for line in lines[1:2] + lines[3:6]), done.stdout
    assert "needs 12884508675 bytes, has 64" in lines[6]
