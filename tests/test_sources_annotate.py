"""A robot's log annotates like vpr-mcap's own drive: the same drives as ROS 2 bags (written by rosbags, ROS frame
conventions: map ENU, base_link FLU, the camera's optical frame) give the same pairs, equal match counts and ICP
features within 1e-3; the outputs keep the log byte for byte and add /vpr/* as ROS 2 messages."""

from __future__ import annotations

import dataclasses
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from tests.ros_bags import ros2_bag_from_native
from vpr_mcap.cli import main
from vpr_mcap.errors import InputError
from vpr_mcap.io.bag import log_files
from vpr_mcap.io.reader import iter_messages, iter_raw_messages
from vpr_mcap.io.sources.source import open_source
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

LIDAR = ["--topic", "lidar=/lms/points"]  # the bags have two LiDAR topics: the run names the one to use
LIDAR_ROLE = {"lidar": "/lms/points"}
COUNTS = ("n_matches_raw", "n_matches_dynamic", "n_matches_ransac", "n_matches", "n_keypoints_query",
          "n_keypoints_reference")
# Sum(Euler) (deg), ||t|| (m) and the ICP residual (m) of a native drive and its bag agree to 1e-3: the same
# pixels and LiDAR points, placed through transforms composed in another order (ENU/FLU instead of NED/FRD), so the
# submap's points differ by float64 rounding (~1e-12 m) and the fixed-lag smoother sees rotated axes
ICP_TOLERANCE = 1e-3


@dataclass(frozen=True)
class Drives:
    a: Path
    b: Path


@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> Drives:
    """Two synthetic drives of one street at 320x240 (enough LiDAR under the keypoints for matched ICP), converted
    with the bonnet cut off: a robot's log has no bonnet to cut by default, so both forms match the same pixels."""
    root = tmp_path_factory.mktemp("drives")
    paths = []
    for name, seed, offset in (("a", 1, 0.0), ("b", 2, 1.0)):
        folder = write_traversal(root / name, SynthConfig(frames=6, seed=seed, lateral_offset=offset))
        assert main(["convert", str(folder), "-o", str(root / f"{name}.mcap"), "--crop-bottom", "40", "-q"]) == 0
        paths.append(root / f"{name}.mcap")
    return Drives(*paths)


@pytest.fixture(scope="module")
def bags(drives, tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    """Each way of writing the two drives as ROS 2 bags: ``name -> (bag a, bag b)``."""
    root = tmp_path_factory.mktemp("bags")
    ways = {"raw image, odometry": {"image": "raw", "pose": "odom"},
            "compressed image, /tf with a moving odom": {"image": "compressed", "pose": "tf", "odom": "moving"}}
    return {name: (ros2_bag_from_native(drives.a, root / f"{i}a", **kw),
                   ros2_bag_from_native(drives.b, root / f"{i}b", **kw)) for i, (name, kw) in enumerate(ways.items())}


def _annotate(query: Path, reference: Path, out: Path, cache: Path, *extra: str) -> Path:
    assert main(["annotate", str(query), "--reference", str(reference), "-o", str(out), "--matcher", "sift",
                 "--cache-dir", str(cache), "-q", *extra]) == 0
    return out


def _features(path: Path) -> list:
    return [m for _, _, m in iter_messages(path, ["/vpr/pair_features"])]


@pytest.fixture(scope="module")
def native(drives, tmp_path_factory) -> list:
    root = tmp_path_factory.mktemp("native")
    return _features(_annotate(drives.a, drives.b, root / "a.vpr.mcap", root / "cache"))


@pytest.mark.slow  # the bags' fixture converts and annotates two drives
@pytest.mark.parametrize("way", ["raw image, odometry", "compressed image, /tf with a moving odom"])
def test_a_ros2_bag_annotates_like_the_same_drive_in_native_channels(bags, native, tmp_path, way):
    a, b = bags[way]
    out = _annotate(a, b, tmp_path / "bag.vpr.mcap", tmp_path / "cache", *LIDAR)
    got = _features(out)
    assert len(got) == len(native) > 0
    assert any(m.icp_ok for m in native)  # the comparison covers pairs that ran ICP
    for mine, theirs in zip(got, native, strict=True):
        assert (mine.query_timestamp, mine.reference_timestamp, mine.label) == \
            (theirs.query_timestamp, theirs.reference_timestamp, theirs.label)  # the same pairs, drawn from utm
        assert [getattr(mine, c) for c in COUNTS] == [getattr(theirs, c) for c in COUNTS]
        assert mine.icp_status == theirs.icp_status
        for name in ("sum_euler_deg", "norm_t_m", "icp_rmse_m", "distance_m"):
            x, y = getattr(mine, name), getattr(theirs, name)
            assert (math.isnan(x) and math.isnan(y)) or abs(x - y) <= ICP_TOLERANCE, (name, x, y)


@pytest.mark.slow  # the bags' fixture converts and annotates two drives
def test_the_output_keeps_the_bag_and_adds_ros2_messages(bags, tmp_path):
    a, b = bags["raw image, odometry"]
    out = _annotate(a, b, tmp_path / "bag.vpr.mcap", tmp_path / "cache", *LIDAR)
    (bag_file,) = log_files(a).files
    copied = [(r.topic, r.log_time_ns, r.data, r.schema.name if r.schema else "", r.message_encoding)
              for r in iter_raw_messages(out) if not r.topic.startswith("/vpr/")]
    assert copied == [(r.topic, r.log_time_ns, r.data, r.schema.name if r.schema else "", r.message_encoding)
                      for r in iter_raw_messages(bag_file)]  # every message of the log, byte for byte
    # the /vpr/* messages are ROS 2 messages an independent decoder reads (what ros2 bag play and Foxglove need)
    seen: dict[str, str] = {}
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[Ros2DecoderFactory()])
        for schema, channel, _message, decoded in reader.iter_decoded_messages(
                topics=["/vpr/pair_features", "/vpr/matches", "/vpr/pair_image", "/vpr/submap"]):
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            seen[channel.topic] = schema.name
            if channel.topic == "/vpr/pair_features":
                assert decoded.method == "sift" and decoded.n_matches_raw > 0
            if channel.topic == "/vpr/submap":
                assert decoded.header.frame_id == "stereo_centre_optical_frame" and decoded.width > 100
    assert seen == {"/vpr/pair_features": "vpr_mcap_msgs/msg/PairFeatures",
                    "/vpr/matches": "foxglove_msgs/msg/ImageAnnotations",
                    "/vpr/pair_image": "sensor_msgs/msg/CompressedImage", "/vpr/submap": "sensor_msgs/msg/PointCloud2"}
    # export reads the ROS 2 pair features as it reads the protobuf ones
    parquet = tmp_path / "f.parquet"
    assert main(["export", str(out), "-o", str(parquet), "-q"]) == 0
    import pyarrow.parquet as pq

    assert pq.read_table(parquet).num_rows == 4 * len(_features(out))
    # protobuf on request: the same features
    proto = _annotate(a, b, tmp_path / "proto.vpr.mcap", tmp_path / "cache", *LIDAR, "--annotation-encoding",
                      "protobuf")
    assert next(r for r in iter_raw_messages(proto, ["/vpr/pair_features"])).message_encoding == "protobuf"
    assert [m.SerializeToString() for m in _features(proto)] == [m.SerializeToString() for m in _features(out)]


@pytest.mark.slow  # the bags' fixture converts and annotates two drives
def test_the_submap_in_a_bag_is_published_in_the_optical_frame_at_the_native_points(bags, drives, tmp_path):
    """The bag's camera frame is not in its tree (vpr-mcap's x-forward camera frame): its submap is published in
    the optical frame, the same points turned (native: stereo_centre, x forward)."""
    a, _ = bags["raw image, odometry"]
    assert main(["submap", str(a), "-o", str(tmp_path / "s.mcap"), "--every", "2", *LIDAR, "-q"]) == 0
    assert main(["submap", str(drives.a), "-o", str(tmp_path / "n.mcap"), "--every", "2", "-q"]) == 0
    bag = [m for _, _, m in iter_messages(tmp_path / "s.mcap", ["/vpr/submap"])]
    nat = [m for _, _, m in iter_messages(tmp_path / "n.mcap", ["/vpr/submap"])]
    assert len(bag) == len(nat) > 0
    for x, y in zip(bag, nat, strict=True):
        assert (x.frame_id, y.frame_id) == ("stereo_centre_optical_frame", "stereo_centre")
        p = np.frombuffer(x.data, "<f4").reshape(-1, 3)
        q = np.frombuffer(y.data, "<f4").reshape(-1, 3)
        np.testing.assert_allclose(p, q[:, [1, 2, 0]], atol=1e-4)  # optical x, y, z = camera y, z, x


@pytest.mark.slow  # the bags' fixture converts and annotates two drives
def test_two_lidar_topics_stop_with_one_line_naming_the_option(bags, tmp_path, capsys):
    a, b = bags["raw image, odometry"]
    out = tmp_path / "x.vpr.mcap"
    capsys.readouterr()
    assert main(["annotate", str(a), "--reference", str(b), "-o", str(out), "--matcher", "sift"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "2 topics fit the lidar role: /ldmrs/points" in line and "/lms/points" in line
    assert "--topic lidar=TOPIC" in line and not out.exists()
    assert main(["annotate", str(a), "--reference", str(b), "-o", str(out), "--topic", "lidar=/gps/fix"]) == 2
    assert "carries sensor_msgs/msg/NavSatFix" in capsys.readouterr().err
    assert main(["annotate", str(a), "-o", str(out), "--topic", "camera=/camera/image_raw"]) == 2
    assert "unknown role 'camera'" in capsys.readouterr().err


@pytest.mark.slow  # the bags' fixture converts and annotates two drives
def test_info_shows_the_roles_and_why(bags, capsys):
    a, _ = bags["compressed image, /tf with a moving odom"]
    capsys.readouterr()
    assert main(["info", str(a), "--topic", "lidar=/lms/points"]) == 0
    out = capsys.readouterr().out
    assert "image: /camera/image_raw/compressed (the one sensor_msgs/msg/CompressedImage topic)" in out
    assert "lidar: /lms/points (named (--topic))" in out
    assert "pose: /tf (no pose topic: the vehicle's pose from the moving transforms (/tf))" in out
    assert main(["info", str(a)]) == 0  # without the option the ambiguity is said, not an error
    assert "lidar: - (2 topics fit the lidar role" in capsys.readouterr().out


@pytest.mark.slow  # the bags' fixture converts and annotates two drives
def test_a_split_bag_reads_as_one_drive(bags, tmp_path):
    """rosbag2 splits a long recording into several files listed in metadata.yaml: one drive, read in order."""
    import yaml

    a, _ = bags["raw image, odometry"]
    (whole,) = log_files(a).files
    raws = list(iter_raw_messages(whole))
    split = tmp_path / "split"
    split.mkdir()
    half = len(raws) // 2
    from vpr_mcap.io.writer import McapWriter

    for i, part in enumerate((raws[:half], raws[half:])):
        with McapWriter(split / f"split_{i}.mcap") as writer:
            for raw in part:
                writer.write_raw(raw)
    meta = yaml.safe_load((a / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = ["split_0.mcap", "split_1.mcap"]
    (split / "metadata.yaml").write_text(yaml.safe_dump(meta))
    source = open_source(split, LIDAR_ROLE)
    assert len(source.files.files) == 2 and source.message_counts() == open_source(a, LIDAR_ROLE).message_counts()
    assert [(r.topic, r.log_time_ns, r.data) for r in source.raw_messages()] == \
        [(r.topic, r.log_time_ns, r.data) for r in iter_raw_messages(whole)]


@pytest.mark.parametrize("name, says", [("x.db3", "rosbags-convert --src"), ("x.bag", "a ROS 1 bag: convert it"),
                                        ("folder", "a folder without metadata.yaml")])
def test_a_log_it_cannot_read_names_the_command_that_converts_it(tmp_path, name, says):
    path = tmp_path / name
    if name == "folder":
        path.mkdir()
    else:
        path.write_bytes(b"\0" * 64)
    with pytest.raises(InputError, match=says):
        open_source(path)


@pytest.mark.slow  # the bags' fixture converts and annotates two drives
def test_a_bag_in_sqlite_storage_is_refused_with_the_conversion(bags, tmp_path):
    import yaml

    a, _ = bags["raw image, odometry"]
    db3 = tmp_path / "db3bag"
    shutil.copytree(a, db3)
    meta = yaml.safe_load((db3 / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["storage_identifier"] = "sqlite3"
    (db3 / "metadata.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(InputError, match=r"SQLite \(\.db3\) storage: convert it first with `rosbags-convert --src "
                                         r".*db3bag --dst .*db3bag_mcap --dst-storage mcap`"):
        open_source(db3)


@pytest.mark.slow  # converts two drives and annotates them twice
def test_frames_are_placed_at_their_stamps_and_named_by_their_log_times(drives, native, tmp_path, caplog):
    """A recorder logs each message 30 ms after its header.stamp: the geometry (poses at the stamps) is the native
    run's, the pairs are named by the log times, and the run says so."""
    lag = 30_000_000
    a, b = (ros2_bag_from_native(d, tmp_path / n, latency_ns=lag) for d, n in ((drives.a, "a"), (drives.b, "b")))
    with caplog.at_level("WARNING"):
        got = _features(_annotate(a, b, tmp_path / "o.vpr.mcap", tmp_path / "cache", *LIDAR))
    assert "header.stamp is 30.0 ms before their log time" in caplog.text
    assert len(got) == len(native)
    for mine, theirs in zip(got, native, strict=True):
        assert (mine.query_timestamp - lag, mine.reference_timestamp - lag) == \
            (theirs.query_timestamp, theirs.reference_timestamp)
        assert [getattr(mine, c) for c in COUNTS] == [getattr(theirs, c) for c in COUNTS]
        for name in ("sum_euler_deg", "norm_t_m"):
            x, y = getattr(mine, name), getattr(theirs, name)
            assert (math.isnan(x) and math.isnan(y)) or abs(x - y) <= ICP_TOLERANCE, (name, x, y)


@pytest.mark.slow  # converts two drives and annotates them
def test_fixes_alone_give_pairs_and_say_which_stages_are_off(drives, native, tmp_path, capsys):
    """No pose topic and no moving transforms: the fixes place the frames (ECEF: two drives compare), the LiDAR
    submap is off (no orientation), and the run says why; matching still runs on the same pairs."""
    a, b = (ros2_bag_from_native(d, tmp_path / n, pose="none") for d, n in ((drives.a, "a"), (drives.b, "b")))
    capsys.readouterr()
    out = tmp_path / "o.vpr.mcap"
    assert main(["annotate", str(a), "--reference", str(b), "-o", str(out), "--matcher", "sift", *LIDAR,
                 "--cache-dir", str(tmp_path / "cache")]) == 0
    err = capsys.readouterr().err
    assert "no 6-DoF pose: only /gps/fix positions" in err and "the LiDAR submap cannot be placed" in err
    got = _features(out)
    pairs = {(m.query_timestamp, m.reference_timestamp) for m in native if m.label == 1}
    mine = {(m.query_timestamp, m.reference_timestamp): m for m in got}
    assert pairs and pairs <= set(mine)  # the native positives, found from the fixes
    by_pair = {(m.query_timestamp, m.reference_timestamp): m for m in native}
    for key in pairs:
        assert mine[key].n_matches_raw == by_pair[key].n_matches_raw
        assert not mine[key].icp_ok and mine[key].icp_status == "too_few_pairs"


@pytest.mark.slow  # annotates a bag twice
def test_a_bad_message_in_a_bag_is_skipped_naming_topic_and_time_or_with_strict_an_error(bags, tmp_path, capsys):
    """A truncated CDR image and a truncated point cloud: each skipped with a warning naming the topic and the log
    time (the run goes on, the image's pair dropped); under --strict the first is the error."""
    from vpr_mcap.io.writer import McapWriter

    a, b = bags["raw image, odometry"]
    (bag_file,) = log_files(a).files
    raws = list(iter_raw_messages(bag_file))
    images = [i for i, r in enumerate(raws) if r.topic == "/camera/image_raw"]
    clouds = [i for i, r in enumerate(raws) if r.topic == "/lms/points"]
    bad_image, bad_cloud = raws[images[2]], raws[clouds[40]]
    broken = tmp_path / "broken"
    shutil.copytree(a, broken)
    (copy,) = log_files(broken).files
    with McapWriter(copy) as writer:  # the same bag but two messages
        for i, raw in enumerate(raws):
            if i == images[2]:
                raw = dataclasses.replace(raw, data=raw.data[: len(raw.data) // 3])
            elif i == clouds[40]:
                raw = dataclasses.replace(raw, data=raw.data[:-8])  # the CDR ends 8 bytes into its point data
            writer.write_raw(raw)
    out = tmp_path / "o.vpr.mcap"
    capsys.readouterr()
    assert main(["annotate", str(broken), "--reference", str(b), "-o", str(out), "--matcher", "sift", *LIDAR,
                 "--cache-dir", str(tmp_path / "cache")]) == 0
    err = capsys.readouterr().err
    assert f"/camera/image_raw at {bad_image.log_time_ns} ns" in err and f"/lms/points at {bad_cloud.log_time_ns} ns" \
        in err
    assert "2 messages skipped (broken /camera/image_raw 1, broken /lms/points 1), 1 pair dropped" in err
    assert main(["annotate", str(broken), "--reference", str(b), "-o", str(tmp_path / "s.vpr.mcap"), "--matcher",
                 "sift", *LIDAR, "--cache-dir", str(tmp_path / "cache"), "--strict"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()[-1:]
    assert line.startswith("error: ") and "ns:" in line and not (tmp_path / "s.vpr.mcap").exists()
