"""The project's own drives through the source layer, and the same drive as a ROS 2 bag with ROS conventions.

1. ``foxglove-protobuf`` reads a drive ``vpr-mcap convert`` wrote to exactly the numbers of the reader and codecs
   the commands have always used (images, calibrations, clouds, poses, transforms, fixes).
2. :func:`tests.ros_bags.ros2_bag_from_native` turns that drive into a rosbag2 folder (map ENU, base_link FLU, the
   camera's optical frame, LiDARs in their own frames, utm -> map): the camera's pose read back from the bag by
   rosbags alone, in map and in utm, is the native one to 1e-9 m (in map; utm: the float64 step at UTM
   coordinates), for odometry poses and for TF poses with a static and a moving odom frame.
3. The ``ros2`` dialect's records of the bag are the native records under the documented conversions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tests.ros_bags import (
    CAMERA_OPTICAL,
    ENU_NED,
    FIX_TOPIC,
    IMAGE_TOPIC,
    INFO_TOPIC,
    NATIVE_CLOUDS,
    VEHICLE_BASE_LINK,
    channel_messages,
    matrix,
    native_camera,
    read_native,
    read_ros2_bag,
    ros2_bag_from_native,
)
from vpr_mcap.cli import main
from vpr_mcap.io.codecs import decode_image, intrinsics_from_calibration, pose_from_msg, transform_from_msg
from vpr_mcap.io.reader import iter_messages
from vpr_mcap.io.sources.base import ChannelType
from vpr_mcap.io.sources.calibration import intrinsics
from vpr_mcap.io.sources.clouds import foxglove_cloud_points
from vpr_mcap.io.sources.foxglove import FoxgloveProtobuf
from vpr_mcap.io.sources.images import rgb_pixels
from vpr_mcap.io.sources.records import Calibration, Cloud, Fix, Image, Pose, Record, Transforms
from vpr_mcap.io.sources.ros2 import Ros2
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal


@pytest.fixture(scope="module")
def native(tmp_path_factory) -> Path:
    """A small drive the project converted (the synthetic street, 4 frames)."""
    root = tmp_path_factory.mktemp("native")
    folder = write_traversal(root / "src", SynthConfig(frames=4, seed=2, margin_m=8.0, image_size=(160, 120)))
    assert main(["convert", str(folder), "-o", str(root / "drive.mcap"), "-q"]) == 0
    return root / "drive.mcap"


def _records(path: Path, dialect) -> dict[str, list[tuple[int, Record]]]:
    out: dict[str, list[tuple[int, Record]]] = {}
    for topic, (channel, messages) in channel_messages(path).items():
        if dialect.reads(channel) and dialect.kind_of(channel) is not None:
            decode = dialect.decoder(channel)
            out[topic] = [(t, decode(data)) for t, data in messages]
    return out


def test_the_projects_drive_reads_to_the_numbers_it_always_did(native):
    records = _records(native, FoxgloveProtobuf())
    assert set(records) == {"/stereo/centre/image", "/stereo/centre/camera_info", "/lms_front/points",
                            "/ldmrs/points", "/ins/pose", "/ins/fix", "/tf", "/tf_static"}
    seen = {topic: 0 for topic in records}
    for topic, t, msg in iter_messages(native, log_time_order=False):  # the project's reader, as commands use it
        log_time, record = records[topic][seen[topic]]
        seen[topic] += 1
        assert log_time == t
        if not isinstance(record, Transforms):
            assert record.stamp_ns == (msg.timestamp.ToNanoseconds() or None)
        if isinstance(record, Image):
            assert record.frame_id == msg.frame_id and record.encoding == msg.format
            np.testing.assert_array_equal(rgb_pixels(record), decode_image(msg))
        elif isinstance(record, Calibration):
            K, w, h = intrinsics_from_calibration(msg)
            K2, w2, h2 = intrinsics(record)
            np.testing.assert_array_equal(K2, K)
            assert (w2, h2, record.frame_id) == (w, h, msg.frame_id)
        elif isinstance(record, Cloud):
            points, dropped = foxglove_cloud_points(msg)
            np.testing.assert_array_equal(record.points, points)
            assert record.dropped == dropped and record.frame_id == msg.frame_id
        elif isinstance(record, Pose):
            np.testing.assert_array_equal(record.T, pose_from_msg(msg.pose))
            assert (record.frame_id, record.child_frame_id) == (msg.frame_id, "")
        elif isinstance(record, Transforms):
            (edge,) = record.transforms
            np.testing.assert_array_equal(edge.T, transform_from_msg(msg))
            assert (edge.parent, edge.child) == (msg.parent_frame_id, msg.child_frame_id)
        else:
            assert isinstance(record, Fix)
            assert (record.latitude, record.longitude, record.altitude) == (msg.latitude, msg.longitude,
                                                                            msg.altitude)
            assert record.ok  # a degraded INS row (covariance UNKNOWN) is still a fix
            if msg.position_covariance_type == 0 or not any(msg.position_covariance):  # the converter writes zeros
                assert record.covariance is None
            else:
                np.testing.assert_array_equal(record.covariance, np.reshape(msg.position_covariance, (3, 3)))
    assert seen == {topic: len(found) for topic, found in records.items()}


# ------------------------------------------------------------------------------- the drive as a ROS 2 bag


def _bag_tree(messages) -> tuple[dict[tuple[str, str], np.ndarray], list[tuple[int, dict[tuple[str, str],
                                                                                          np.ndarray]]]]:
    """The bag's static edges and, per time, its moving edges (from /tf, or /odom as map -> base_link)."""
    static: dict[tuple[str, str], np.ndarray] = {}
    moving: dict[int, dict[tuple[str, str], np.ndarray]] = {}
    for topic, t, msg in messages:
        if topic in ("/tf_static", "/tf"):
            for edge in msg.transforms:
                tr, q = edge.transform.translation, edge.transform.rotation
                T = matrix((tr.x, tr.y, tr.z), (q.x, q.y, q.z, q.w))
                key = (edge.header.frame_id, edge.child_frame_id)
                if topic == "/tf_static":
                    static[key] = T
                else:
                    moving.setdefault(edge.header.stamp.sec * 1_000_000_000 + edge.header.stamp.nanosec, {})[key] = T
        elif topic == "/odom":
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            moving.setdefault(t, {})[(msg.header.frame_id, msg.child_frame_id)] = matrix((p.x, p.y, p.z),
                                                                                         (q.x, q.y, q.z, q.w))
    return static, sorted(moving.items())


def _chain(edges: dict[tuple[str, str], np.ndarray], frames: list[str]) -> np.ndarray:
    T = np.eye(4)
    for parent, child in zip(frames, frames[1:], strict=False):
        T = T @ edges[(parent, child)]
    return T


@pytest.mark.parametrize(("pose", "odom"), [("odom", "static"), ("tf", "static"), ("tf", "moving")])
def test_the_bag_places_the_camera_where_the_drive_does(native, tmp_path, pose, odom):
    bag = ros2_bag_from_native(native, tmp_path / "bag", pose=pose, odom=odom)
    assert (bag / "metadata.yaml").is_file() and len(list(bag.glob("*.mcap"))) == 1
    drive = read_native(native)
    _, T_vehicle_image = native_camera(drive)
    T_world_map = drive.static[("world", "map")]
    static, moving = _bag_tree(read_ros2_bag(bag))
    chain = ["map", "base_link"] if pose == "odom" else ["map", "odom", "base_link"]
    optical = ["base_link", "stereo_centre_link", CAMERA_OPTICAL]
    assert len(moving) == len(drive.poses)
    for (t, edges), (t_native, T_map_vehicle) in zip(moving, drive.poses, strict=True):
        assert t == t_native
        T_map_optical = _chain({**static, **edges}, chain) @ _chain(static, optical)
        native_map = ENU_NED @ T_map_vehicle @ T_vehicle_image  # the native camera pose, map's axes in ENU
        np.testing.assert_allclose(T_map_optical, native_map, rtol=0, atol=1e-9)
        T_utm_optical = static[("utm", "map")] @ T_map_optical
        np.testing.assert_allclose(T_utm_optical, ENU_NED @ T_world_map @ T_map_vehicle @ T_vehicle_image, rtol=0,
                                   atol=2e-9 * 5.8e6 / 1e6)  # 2 float64 steps at UTM northings (~1e-9 m each)
    # utm -> map is the native world -> map offset (whole metres) in ENU, exactly
    east, north, down = T_world_map[1, 3], T_world_map[0, 3], T_world_map[2, 3]
    np.testing.assert_array_equal(static[("utm", "map")][:3, 3], [east, north, -down])


def test_the_frames_follow_ros_conventions(native, tmp_path):
    """ROS conventions, not just consistency: base_link's z is up in map (the synthetic street is level) and the
    forward-looking camera's optical z is base_link's x, its x (image right) base_link's -y, its y (image down)
    base_link's -z."""
    static, moving = _bag_tree(read_ros2_bag(ros2_bag_from_native(native, tmp_path / "bag")))
    R = _chain(static, ["base_link", "stereo_centre_link", CAMERA_OPTICAL])[:3, :3]
    np.testing.assert_allclose(R, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-2)
    for _, edges in moving:
        assert edges[("map", "base_link")][2, 2] > 0.99  # z up


def test_both_pose_topics_agree(native, tmp_path):
    messages = read_ros2_bag(ros2_bag_from_native(native, tmp_path / "bag", pose="both"))
    static, _ = _bag_tree([m for m in messages if m[0] != "/odom"])
    _, from_tf = _bag_tree([m for m in messages if m[0] != "/odom"])
    _, from_odom = _bag_tree([m for m in messages if m[0] != "/tf"])
    assert len(from_tf) == len(from_odom) > 0
    for (t, tf_edges), (t_odom, odom_edges) in zip(from_tf, from_odom, strict=True):
        assert t == t_odom
        np.testing.assert_allclose(_chain({**static, **tf_edges}, ["map", "odom", "base_link"]),
                                   odom_edges[("map", "base_link")], rtol=0, atol=1e-12)


def test_a_moving_odom_frame_moves(native, tmp_path):
    _, moving = _bag_tree(read_ros2_bag(ros2_bag_from_native(native, tmp_path / "bag", pose="tf", odom="moving")))
    first, last = moving[0][1][("map", "odom")], moving[-1][1][("map", "odom")]
    assert np.linalg.norm(first[:3, 3] - last[:3, 3]) > 0.01


@pytest.mark.parametrize(("image", "pose"), [("raw", "odom"), ("compressed", "tf")])
def test_the_ros2_dialect_reads_the_bag_as_the_native_records(native, tmp_path, image, pose):
    bag = ros2_bag_from_native(native, tmp_path / "bag", image=image, pose=pose, cloud="ouster")
    (mcap,) = bag.glob("*.mcap")
    ros = _records(mcap, Ros2())
    nat = _records(native, FoxgloveProtobuf())
    for (t, ros_image), (t_native, native_image) in zip(ros[IMAGE_TOPIC[image]], nat["/stereo/centre/image"],
                                                        strict=True):
        assert isinstance(ros_image, Image) and isinstance(native_image, Image)
        assert ros_image.stamp_ns == t == t_native and ros_image.frame_id == CAMERA_OPTICAL
        np.testing.assert_array_equal(rgb_pixels(ros_image), rgb_pixels(native_image))
    for (_, ros_info), (_, native_info) in zip(ros[INFO_TOPIC], nat["/stereo/centre/camera_info"], strict=True):
        np.testing.assert_array_equal(intrinsics(ros_info)[0], intrinsics(native_info)[0])
    for native_topic, ros_topic in NATIVE_CLOUDS.items():
        for (_, ros_cloud), (_, native_cloud) in zip(ros[ros_topic], nat[native_topic], strict=True):
            assert isinstance(ros_cloud, Cloud) and isinstance(native_cloud, Cloud)
            np.testing.assert_array_equal(ros_cloud.points, native_cloud.points)
            assert ros_cloud.frame_id == native_cloud.frame_id
    for (_, ros_fix), (_, native_fix) in zip(ros[FIX_TOPIC], nat["/ins/fix"], strict=True):
        assert isinstance(ros_fix, Fix) and isinstance(native_fix, Fix)
        assert (ros_fix.latitude, ros_fix.longitude, ros_fix.altitude) == (native_fix.latitude, native_fix.longitude,
                                                                           native_fix.altitude)
    if pose == "odom":
        for (_, ros_pose), (_, native_pose) in zip(ros["/odom"], nat["/ins/pose"], strict=True):
            assert isinstance(ros_pose, Pose) and isinstance(native_pose, Pose)
            assert (ros_pose.frame_id, ros_pose.child_frame_id) == ("map", "base_link")
            np.testing.assert_allclose(ros_pose.T, ENU_NED @ native_pose.T @ VEHICLE_BASE_LINK, atol=1e-12)
    else:
        static = {(e.parent, e.child): e.T for _, r in ros["/tf_static"] for e in r.transforms}
        assert ("map", "odom") in static and ("utm", "map") in static
        for (_, tf), (_, native_pose) in zip(ros["/tf"], nat["/ins/pose"], strict=True):
            (edge,) = tf.transforms
            assert (edge.parent, edge.child) == ("odom", "base_link")
            np.testing.assert_allclose(edge.T, ENU_NED @ native_pose.T @ VEHICLE_BASE_LINK, atol=1e-12)


def test_the_bag_is_a_plain_ros2_mcap(native, tmp_path):
    (mcap,) = ros2_bag_from_native(native, tmp_path / "bag").glob("*.mcap")
    with open(mcap, "rb") as f:
        reader = make_reader(f)
        header_profile = reader.get_header().profile
        schemas = {s.name: s.encoding for s in reader.get_summary().schemas.values()}
    assert header_profile == "ros2"
    assert set(schemas.values()) == {"ros2msg"} and "sensor_msgs/msg/Image" in schemas
    channels = channel_messages(mcap)
    assert all(isinstance(c, ChannelType) and c.message_encoding == "cdr" for c, _ in channels.values())
