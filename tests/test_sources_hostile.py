"""Issue 29 on the source layer: a rosbag2 folder's metadata and files are inputs like any other (read bounded,
never replaced by an output however it is named), and a ROS 2 compressed image claiming a huge size is refused
from its header, in bounded memory, skipped with a warning naming topic and log time (an error with --strict)."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.ros_bags import Msg, bag_bytes, compressed_image2, ros2_bag_from_native, write_ros2_bag
from tests.test_bad_messages import the_error
from tests.test_hostile_round3 import HEADROOM_BYTES, LIMITED_READ, declared_words, png_declaring
from tests.tiny_drives import drives  # noqa: F401 (fixture)
from vpr_mcap.cli import main

LIDAR = ("--topic", "lidar=/lms/points")  # the bags carry two clouds: the submap's is chosen


@pytest.fixture(scope="module")
def bag(drives, tmp_path_factory) -> Path:
    """Drive a of the tiny drives as a ROS 2 bag folder (compressed images, odometry)."""
    return ros2_bag_from_native(drives.a, tmp_path_factory.mktemp("bag") / "a", image="compressed", pose="odom")


def sums(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def copy_of(bag: Path, dst: Path) -> Path:
    dst.mkdir()
    for p in bag.iterdir():
        (dst / p.name).write_bytes(p.read_bytes())
    return dst


# ------------------------------------------------------------------ metadata.yaml


def _huge(meta: Path) -> str:
    with open(meta, "r+b") as stream:
        stream.truncate(17 << 20)  # sparse: 17 MiB that take no disk
    return "is 17 MiB, larger than the 16 MiB a rosbag2 metadata file may hold"


def _nested(meta: Path) -> str:
    meta.write_text("[" * 100_000 + "]" * 100_000)
    return "not valid YAML here: nested too deeply"


def _not_text(meta: Path) -> str:
    meta.write_bytes(b"\xff\xfe\x00rosbag2_bagfile_information: [")
    return "not valid YAML: "


def _device(meta: Path) -> str:
    meta.unlink()
    meta.symlink_to("/dev/zero")  # read only: nothing is written to it
    return "is a device"


def _fifo(meta: Path) -> str:
    meta.unlink()
    os.mkfifo(meta)  # nobody writes it: a reader that opened it would wait for ever
    return "is a pipe (FIFO)"


def _no_table(meta: Path) -> str:
    meta.write_text("just: a mapping\n")
    return "not a rosbag2 metadata file (no rosbag2_bagfile_information table)"


@pytest.mark.parametrize("spoil", [_huge, _nested, _not_text, _device, _fifo, _no_table],
                         ids=["huge", "nested", "not-text", "device", "fifo", "no-table"])
def test_a_metadata_file_that_is_huge_or_malformed_is_one_line(bag, tmp_path, capsys, spoil):
    folder = copy_of(bag, tmp_path / "bag")
    words = spoil(folder / "metadata.yaml")
    assert main(["info", str(folder)]) == 2
    line = the_error(capsys.readouterr().err)
    assert line.startswith(f"error: {folder / 'metadata.yaml'}: ") and words in line, line


# ------------------------------------------------------------------ outputs never replace a bag's files


def test_an_output_inside_an_input_bag_folder_is_refused_however_it_is_named(bag, tmp_path, capsys):
    folder = copy_of(bag, tmp_path / "bag")
    (tmp_path / "linked").symlink_to(folder, target_is_directory=True)
    before = sums(folder)
    mcap = next(p.name for p in folder.iterdir() if p.suffix == ".mcap")
    for given, out in [(folder, folder / "x.mcap"), (folder / "metadata.yaml", folder / mcap),
                       (tmp_path / "linked", tmp_path / "linked" / mcap), (folder, tmp_path / "linked" / "x.mcap")]:
        assert main(["submap", str(given), "-o", str(out), "--overwrite", *LIDAR]) == 2
        line = the_error(capsys.readouterr().err)
        assert line.startswith(f"error: {out}: output ") and ("input" in line), line
    assert sums(folder) == before and sorted(p.name for p in tmp_path.iterdir()) == ["bag", "linked"]


@pytest.mark.parametrize("which", ["metadata", "mcap"])
def test_a_hard_link_to_a_bag_file_is_never_replaced_by_the_output(bag, tmp_path, capsys, which):
    folder = copy_of(bag, tmp_path / "bag")
    name = "metadata.yaml" if which == "metadata" else next(p.name for p in folder.iterdir() if p.suffix == ".mcap")
    link = tmp_path / f"link-{name}"
    os.link(folder / name, link)  # outside the folder by name, the bag's file by inode
    before = sums(folder)
    assert main(["submap", str(folder), "-o", str(link), "--overwrite", *LIDAR]) == 2
    line = the_error(capsys.readouterr().err)
    assert line.startswith(f"error: {link}: output ") and "input" in line, line
    assert sums(folder) == before and os.stat(link).st_ino == os.stat(folder / name).st_ino


# ------------------------------------------------------------------ a compressed image claiming a huge size


@pytest.mark.parametrize("side", [31000, 8193])
def test_a_ros2_compressed_image_claiming_a_huge_size_is_refused_in_bounded_memory(side):
    """Its CDR decoded by the ROS 2 dialect and its pixels asked for, under an address-space limit of what the
    process had mapped plus a few hundred MB: refused from the PNG header, nothing decoded."""
    image = compressed_image2(1, "camera", "png", png_declaring(side, side))
    data = bag_bytes(image, "sensor_msgs/msg/CompressedImage")
    imports = ("from tests.ros_bags import ROS2\nfrom vpr_mcap.errors import UnusableMessage\n"
               "from vpr_mcap.io.sources.base import ChannelType\nfrom vpr_mcap.io.sources.images import rgb_pixels\n"
               "from vpr_mcap.io.sources.ros2 import Ros2\n"
               "ch = ChannelType('cdr', 'sensor_msgs/msg/CompressedImage', 'ros2msg', ROS2.generate_msgdef("
               "'sensor_msgs/msg/CompressedImage', ros_version=2)[0].encode())\ndecode = Ros2().decoder(ch)")
    code = LIMITED_READ.format(imports=imports, headroom=HEADROOM_BYTES)
    code = code.replace("read(sys.argv[1])", "rgb_pixels(decode(sys.stdin.buffer.read()))").replace(
        "except InputError", "except UnusableMessage")
    done = subprocess.run([sys.executable, "-c", code], input=data, capture_output=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[1])
    assert done.returncode == 0 and not done.stderr, done.stderr[-2000:]
    assert done.stdout.decode().strip() == f"'png' image {declared_words(side, side)}"


def bag_messages(folder: Path) -> list[Msg]:
    """Every message of a rosbag2 folder as rosbags reads it, ready to be written again."""
    from rosbags.highlevel import AnyReader

    with AnyReader([folder]) as reader:
        return [Msg(c.topic, c.msgtype, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]


def test_a_bag_image_claiming_a_huge_size_is_skipped_naming_topic_and_log_time(bag, drives, tmp_path,
                                                                              capsys):
    rows = bag_messages(bag)
    k = [i for i, m in enumerate(rows) if m.msgtype == "sensor_msgs/msg/CompressedImage"][2]
    topic, t, frame = rows[k].topic, rows[k].log_ns, rows[k].msg.header.frame_id
    rows[k] = Msg(topic, rows[k].msgtype, t, compressed_image2(t, frame, "png", png_declaring(31000, 31000)))
    folder = tmp_path / "bomb"
    write_ros2_bag(folder, rows)
    args = ["annotate", str(folder), "--reference", str(bag), "--matcher", "sift", "--cache-dir",
            str(tmp_path / "cache"), *LIDAR]
    assert main([*args, "-o", str(tmp_path / "o.vpr.mcap")]) == 0
    err = capsys.readouterr().err
    assert f"warning: {folder}: {topic} at {t} ns: 'png' image {declared_words(31000, 31000)}; skipped" in err
    assert main([*args, "-o", str(tmp_path / "s.vpr.mcap"), "--strict"]) == 2
    assert the_error(capsys.readouterr().err) == (f"error: {folder}: {topic} at {t} ns: 'png' image "
                                                  f"{declared_words(31000, 31000)}")
    assert not (tmp_path / "s.vpr.mcap").exists()
