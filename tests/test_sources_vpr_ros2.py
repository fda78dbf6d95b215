"""The /vpr/* outputs as ROS 2 messages (vpr_mcap/io/sources/vpr_ros2.py): round trips, and independent decoders
(rosbags from the schema text alone, mcap-ros2-support from an MCAP file) reading what is written."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from google.protobuf.descriptor import FieldDescriptor
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
from rosbags.typesys import get_types_from_msg
from rosbags.typesys.store import Typestore

from vpr_mcap.errors import UnusableMessage
from vpr_mcap.io.codecs import encode_image, pointcloud_from_array, pose_to_msg
from vpr_mcap.io.sources import vpr_ros2
from vpr_mcap.io.sources.vpr_ros2 import DEFINITIONS, from_ros2, schema_text, to_ros2
from vpr_mcap.messages import (
    Color,
    ImageAnnotations,
    PairFeatures,
    Point2,
    PointCloud,
    PointsAnnotation,
    PoseInFrame,
    StageFeatures,
    TextAnnotation,
)

STAMP = 1_418_393_021_470_589_000


def _annotations() -> ImageAnnotations:
    """Matches and a legend as annotate draws them (annotate/draw.py): POINTS of one colour, texts with a background."""
    msg = ImageAnnotations()
    for kind, xy, rgba in ((PointsAnnotation.POINTS, [(10.5, 20.25), (30.0, 40.0)], (0.1, 0.9, 0.2, 1.0)),
                           (PointsAnnotation.LINE_LOOP, [(1, 1), (5, 1), (5, 6), (1, 6)], (1.0, 0.5, 0.0, 1.0))):
        ann = PointsAnnotation(type=kind, outline_color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                               thickness=4.0)
        ann.timestamp.FromNanoseconds(STAMP)
        ann.points.extend(Point2(x=float(x), y=float(y)) for x, y in xy)
        msg.points.append(ann)
    text = TextAnnotation(text="pair 1/3: 2.1 m, label 1", font_size=12.0, text_color=Color(r=1, g=1, b=1, a=1),
                          background_color=Color(r=0, g=0, b=0, a=0.6))
    text.timestamp.FromNanoseconds(STAMP)
    text.position.x, text.position.y = 4.0, 14.0
    msg.texts.append(text)
    circle = msg.circles.add(diameter=3.0, thickness=1.0)
    circle.position.x, circle.position.y = 7.0, 8.0
    circle.outline_color.r = 1.0
    return msg


def _pair_features() -> PairFeatures:
    msg = PairFeatures(query_drive="2014-12-09", reference_drive="2014-12-10", query_timestamp=STAMP,
                       reference_timestamp=STAMP + 5, method="sift", n_keypoints_query=812, n_matches_raw=120,
                       n_matches_ransac=64, n_matches=40, rotation=list(np.eye(3).ravel()),
                       translation=[0.5, -0.25, 1.0], sum_euler_deg=3.5, norm_t_m=1.15, icp_ok=True, label=1,
                       score=float("nan"), distance_m=2.1, icp_status="ok", pair_index=7, icp_rmse_m=0.04,
                       depth_coverage_query=0.8, probability=float("nan"), accepted=-1, decision="")
    for stage, n in (("matches", 120), ("dynamic", 110), ("ransac", 64)):
        msg.stages.add(stage=stage, n_matches=n, n_with_depth=n // 2, icp_ok=stage != "matches",
                       icp_status="ok" if stage != "matches" else "too_few_pairs",
                       rotation=list(np.eye(3).ravel()) if stage != "matches" else [],
                       sum_euler_deg=float("nan") if stage == "matches" else 1.5)
    return msg


def _image():
    rgb = np.random.default_rng(1).integers(0, 256, (24, 32, 3), dtype=np.uint8)
    return encode_image(rgb, STAMP, "stereo_centre_image", lossless=False)


def _cloud():
    xyz = np.random.default_rng(2).uniform(-10, 10, (50, 4))
    return pointcloud_from_array(xyz, ["x", "y", "z", "intensity"], STAMP, "stereo_centre_image")


MESSAGES = {"annotations": _annotations, "pair_features": _pair_features, "image": _image, "cloud": _cloud}
ROS_TYPES = {"annotations": "foxglove_msgs/msg/ImageAnnotations", "pair_features": "vpr_mcap_msgs/msg/PairFeatures",
             "image": "sensor_msgs/msg/CompressedImage", "cloud": "sensor_msgs/msg/PointCloud2"}


@pytest.mark.parametrize("which", MESSAGES)
def test_every_output_round_trips_to_the_same_protobuf_bytes(which):
    original = MESSAGES[which]()
    name, text, data = to_ros2(original)
    assert name == ROS_TYPES[which]
    for back in (from_ros2(name, data), from_ros2(name, data, text)):  # the project's definitions, the file's
        assert type(back) is type(original)
        assert back.SerializeToString() == original.SerializeToString()


def _rosbags_decode(name: str, text: str, data: bytes):
    """rosbags alone, from the schema text (no project code): a fresh type store of what the text defines."""
    store = Typestore()
    store.register(get_types_from_msg(text, name))
    return store.deserialize_cdr(data, name)


def _mcap_ros2_decode(tmp_path: Path, name: str, text: str, data: bytes):
    """mcap-ros2-support, reading an MCAP file holding the message with its schema."""
    path = tmp_path / "out.mcap"
    with open(path, "wb") as f:
        writer = McapWriter(f)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema(name, "ros2msg", text.encode())
        channel = writer.register_channel("/vpr/out", "cdr", schema)
        writer.add_message(channel, log_time=STAMP, data=data, publish_time=STAMP)
        writer.finish()
    with open(path, "rb") as f:
        ((_, _, _, decoded),) = list(make_reader(f, decoder_factories=[Ros2DecoderFactory()]).iter_decoded_messages())
    return decoded


@pytest.mark.parametrize("decoder", ["rosbags", "mcap_ros2"])
def test_independent_decoders_read_the_pair_features(tmp_path, decoder):
    original = _pair_features()
    name, text, data = to_ros2(original)
    msg = _rosbags_decode(name, text, data) if decoder == "rosbags" else _mcap_ros2_decode(tmp_path, name, text, data)
    assert (msg.query_drive, msg.reference_drive, msg.method, msg.icp_status) == ("2014-12-09", "2014-12-10", "sift",
                                                                                  "ok")
    assert (msg.query_timestamp, msg.reference_timestamp, msg.pair_index, msg.label) == (STAMP, STAMP + 5, 7, 1)
    assert (msg.n_keypoints_query, msg.n_matches_raw, msg.n_matches_ransac, msg.n_matches) == (812, 120, 64, 40)
    assert list(msg.rotation) == list(np.eye(3).ravel()) and list(msg.translation) == [0.5, -0.25, 1.0]
    assert msg.icp_ok is True and msg.accepted == -1 and math.isnan(msg.score) and msg.distance_m == 2.1
    assert [s.stage for s in msg.stages] == ["matches", "dynamic", "ransac"]
    assert [s.n_matches for s in msg.stages] == [120, 110, 64] and math.isnan(msg.stages[0].sum_euler_deg)
    assert msg.stages[2].sum_euler_deg == 1.5 and list(msg.stages[0].rotation) == []


@pytest.mark.parametrize("decoder", ["rosbags", "mcap_ros2"])
def test_independent_decoders_read_the_annotations_image_and_cloud(tmp_path, decoder):
    def decode(message):
        name, text, data = to_ros2(message)
        return _rosbags_decode(name, text, data) if decoder == "rosbags" else \
            _mcap_ros2_decode(tmp_path, name, text, data)

    ann = decode(_annotations())
    assert [p.type for p in ann.points] == [1, 2] and ann.points[0].thickness == 4.0
    assert [(q.x, q.y) for q in ann.points[0].points] == [(10.5, 20.25), (30.0, 40.0)]
    assert (ann.points[0].timestamp.sec, ann.points[0].timestamp.nanosec) == divmod(STAMP, 1_000_000_000)
    assert (ann.points[1].outline_color.r, ann.points[1].outline_color.g) == (1.0, 0.5)
    assert ann.texts[0].text == "pair 1/3: 2.1 m, label 1" and ann.texts[0].background_color.a == 0.6
    assert (ann.circles[0].position.x, ann.circles[0].diameter) == (7.0, 3.0)

    native = _image()
    image = decode(native)
    assert image.format == "jpeg" and bytes(image.data) == native.data
    assert (image.header.frame_id, image.header.stamp.sec, image.header.stamp.nanosec) == (
        "stereo_centre_image", *divmod(STAMP, 1_000_000_000))

    native_cloud = _cloud()
    cloud = decode(native_cloud)
    assert [(f.name, f.offset, f.datatype, f.count) for f in cloud.fields] == [
        ("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("intensity", 12, 7, 1)]
    assert (cloud.height, cloud.width, cloud.point_step, cloud.row_step) == (1, 50, 16, 800)
    assert bytes(cloud.data) == native_cloud.data and not cloud.is_bigendian


def test_the_pair_features_definition_has_the_protobuf_fields_in_order():
    """A field appended to vpr.PairFeatures (messages.py) without its line in the .msg fails here."""
    ros_type = {FieldDescriptor.TYPE_STRING: "string", FieldDescriptor.TYPE_INT32: "int32",
                FieldDescriptor.TYPE_INT64: "int64", FieldDescriptor.TYPE_DOUBLE: "float64",
                FieldDescriptor.TYPE_BOOL: "bool", FieldDescriptor.TYPE_MESSAGE: "vpr_mcap_msgs/StageFeatures"}
    for cls, ros in ((PairFeatures, "vpr_mcap_msgs/msg/PairFeatures"),
                     (StageFeatures, "vpr_mcap_msgs/msg/StageFeatures")):
        expected = [(ros_type[f.type] + ("[]" if f.is_repeated else ""), f.name) for f in cls.DESCRIPTOR.fields]
        lines = [re.sub(r"#.*", "", line).split() for line in vpr_ros2.definition(ros).splitlines()]
        assert [tuple(words) for words in lines if words] == expected


def test_the_ros2_package_builds_both_messages():
    package = DEFINITIONS / "vpr_mcap_msgs"
    assert "<name>vpr_mcap_msgs</name>" in (package / "package.xml").read_text()
    cmake = (package / "CMakeLists.txt").read_text()
    assert '"msg/PairFeatures.msg"' in cmake and '"msg/StageFeatures.msg"' in cmake
    assert sorted(p.name for p in (package / "msg").iterdir()) == ["PairFeatures.msg", "StageFeatures.msg"]


def test_a_schema_holds_each_dependency_once_after_a_separator():
    text = schema_text("foxglove_msgs/msg/ImageAnnotations")
    sections = re.findall(r"^MSG: (\S+)$", text, flags=re.MULTILINE)
    assert sections == ["foxglove_msgs/CircleAnnotation", "builtin_interfaces/Time", "foxglove_msgs/Point2",
                        "foxglove_msgs/Color", "foxglove_msgs/PointsAnnotation", "foxglove_msgs/TextAnnotation"]
    assert text.count("=" * 80 + "\nMSG: ") == len(sections)


def test_what_has_no_ros2_form_is_refused():
    with pytest.raises(ValueError, match="foxglove.PoseInFrame has no ROS 2 form"):
        to_ros2(PoseInFrame())
    moved = _cloud()
    T = np.eye(4)
    T[0, 3] = 1.0
    moved.pose.CopyFrom(pose_to_msg(T))
    with pytest.raises(ValueError, match="pose other than the identity"):
        to_ros2(moved)
    tagged = _annotations()
    tagged.timestamp.FromNanoseconds(STAMP)  # a field foxglove_msgs/ImageAnnotations has no place for
    with pytest.raises(ValueError, match="sets timestamp"):
        to_ros2(tagged)
    with pytest.raises(ValueError, match="not one of vpr-mcap's ROS 2 outputs"):
        from_ros2("sensor_msgs/msg/Image", b"")


def test_truncated_output_bytes_are_an_unusable_message():
    name, _, data = to_ros2(_pair_features())
    with pytest.raises(UnusableMessage, match="its CDR bytes do not decode as vpr_mcap_msgs/msg/PairFeatures") as info:
        from_ros2(name, data[: len(data) // 2])
    assert "\n" not in str(info.value)


def test_a_foreign_point_cloud2_with_padded_rows_reads_as_the_packed_cloud():
    """from_ros2 of a PointCloud2 another tool wrote (2 rows with padding): the same points, rows packed."""
    _, _, data = to_ros2(_cloud())
    store = vpr_ros2._store()  # the project's own type store: build a padded cloud with its classes
    obj = store.deserialize_cdr(data, "sensor_msgs/msg/PointCloud2")
    rows = np.asarray(obj.data).reshape(2, 25 * 16)
    padded = np.concatenate([rows, np.zeros((2, 8), np.uint8)], axis=1).ravel()
    obj2 = store.types["sensor_msgs/msg/PointCloud2"](header=obj.header, height=2, width=25, fields=obj.fields,
                                                      is_bigendian=False, point_step=16, row_step=25 * 16 + 8,
                                                      data=padded, is_dense=False)
    back = from_ros2("sensor_msgs/msg/PointCloud2", bytes(store.serialize_cdr(obj2, "sensor_msgs/msg/PointCloud2")))
    assert isinstance(back, PointCloud) and back.data == _cloud().data
