"""Benchmark decoding a log's messages into the project's records: rosbags against mcap-ros2-support, and the
native foxglove-protobuf path beside them.

    python -m bench.decode [--runs 21]

Messages: a 1920x1080 rgb8 ``sensor_msgs/msg/Image``; an organised 128 x 2048 ``PointCloud2`` (262,144 points) in
the Ouster OS-1 layout (x, y, z, pad, intensity, t, reflectivity, ring, ambient; 48-byte points); a ``TFMessage`` of
4 transforms. Each is CDR bytes as a bag holds them (serialized by rosbags from its bundled Humble definitions),
decoded from the schema text a bag carries by (a) rosbags' type store and (b) mcap-ros2-support's dynamic decoder,
then turned into the record by the same builder (``vpr_mcap.io.sources.ros``), and the record into what a stage
uses: RGB pixels, finite float64 x, y, z. The native rows: the same content as a vpr-mcap file holds it or a
Foxglove SDK writes it (``foxglove.RawImage`` rgb8 and the project's ``CompressedImage`` JPEG of the frame,
a ``foxglove.PointCloud`` of x, y, z, intensity float32, ``FrameTransforms``), through the foxglove-protobuf dialect.
Every variant runs once per round (a small message's calls repeated to span 20 ms), variants interleaved, so load
hits them alike; the median (and the least) of ``--runs`` rounds.
Prints markdown.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
from collections.abc import Callable
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set
from mcap_ros2._dynamic import generate_dynamic
from rosbags.typesys import Stores, get_typestore

from vpr_mcap.io.codecs import encode_image, frame_transform, pointcloud_from_array
from vpr_mcap.io.sources import foxglove
from vpr_mcap.io.sources.base import ChannelType
from vpr_mcap.io.sources.images import rgb_pixels
from vpr_mcap.io.sources.records import Image, Record
from vpr_mcap.io.sources.ros import BUILDERS
from vpr_mcap.io.sources.ros_types import deserializer
from vpr_mcap.messages import RawImage
from vpr_mcap.timing import Timer

BAG = get_typestore(Stores.ROS2_HUMBLE)
T = BAG.types
WIDTH, HEIGHT = 1920, 1080
BEAMS, COLUMNS = 128, 2048
STAMP = 1_700_000_000_000_000_000
# Ouster OS-1 point: name, offset, PointField datatype (7 float32, 6 uint32, 4 uint16)
OUSTER = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("t", 20, 6), ("reflectivity", 24, 4),
          ("ring", 26, 4), ("ambient", 28, 4)]
OUSTER_STEP = 48


def _header(frame: str) -> Any:
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=STAMP // 10**9, nanosec=0),
                                    frame_id=frame)


def _picture(rng: np.random.Generator) -> np.ndarray:
    """A 1920x1080 RGB frame with structure (gradients and noise), so JPEG sizes are realistic."""
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH]
    base = np.stack([x * 255 / WIDTH, y * 255 / HEIGHT, (x + y) % 256], axis=2)
    return np.clip(base + rng.normal(0, 12, base.shape), 0, 255).astype(np.uint8)


def _scan(rng: np.random.Generator) -> np.ndarray:
    """(BEAMS, COLUMNS, 3) points of a spinning 128-beam LiDAR, about 3 % without a return (NaN)."""
    azimuth = np.linspace(0, 2 * np.pi, COLUMNS, endpoint=False)
    elevation = np.deg2rad(np.linspace(-22.5, 22.5, BEAMS))[:, None]
    r = rng.uniform(1, 80, (BEAMS, COLUMNS))
    xyz = np.stack([r * np.cos(elevation) * np.cos(azimuth), r * np.cos(elevation) * np.sin(azimuth),
                    r * np.sin(elevation) * np.ones_like(azimuth)], axis=2)
    xyz[rng.random((BEAMS, COLUMNS)) < 0.03] = np.nan
    return xyz


def _ouster_bytes(xyz: np.ndarray) -> bytes:
    point = np.dtype({"names": [f[0] for f in OUSTER],
                      "formats": ["<f4", "<f4", "<f4", "<f4", "<u4", "<u2", "<u2", "<u2"],
                      "offsets": [f[1] for f in OUSTER], "itemsize": OUSTER_STEP})
    records = np.zeros(BEAMS * COLUMNS, dtype=point)
    flat = xyz.reshape(-1, 3)
    records["x"], records["y"], records["z"] = flat[:, 0], flat[:, 1], flat[:, 2]
    records["intensity"] = 100.0
    records["ring"] = np.repeat(np.arange(BEAMS), COLUMNS)
    return records.tobytes()


def _transforms() -> list[tuple[str, str, np.ndarray]]:
    out = []
    for i, (parent, child) in enumerate([("odom", "base_link"), ("base_link", "lidar"), ("base_link", "camera"),
                                         ("camera", "camera_optical")]):
        T_ = np.eye(4)
        T_[:3, 3] = (0.1 * i, -0.2, 1.0)
        out.append((parent, child, T_))
    return out


def ros2_messages(rng: np.random.Generator) -> dict[str, tuple[str, bytes]]:
    """name -> (ROS 2 type, CDR bytes) of the three benchmark messages."""
    picture, scan = _picture(rng), _scan(rng)
    image = T["sensor_msgs/msg/Image"](header=_header("camera_optical"), height=HEIGHT, width=WIDTH, encoding="rgb8",
                                       is_bigendian=0, step=WIDTH * 3, data=picture.reshape(-1))
    fields: list[Any] = [T["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=d, count=1) for n, o, d in OUSTER]
    cloud = T["sensor_msgs/msg/PointCloud2"](
        header=_header("lidar"), height=BEAMS, width=COLUMNS, fields=fields, is_bigendian=False,
        point_step=OUSTER_STEP, row_step=OUSTER_STEP * COLUMNS,
        data=np.frombuffer(_ouster_bytes(scan), np.uint8), is_dense=False)
    edges = []
    for parent, child, T_ in _transforms():
        edges.append(T["geometry_msgs/msg/TransformStamped"](
            header=_header(parent), child_frame_id=child, transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=T_[0, 3], y=T_[1, 3], z=T_[2, 3]),
                rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))))
    tf = T["tf2_msgs/msg/TFMessage"](transforms=edges)
    return {name: (msgtype, bytes(BAG.serialize_cdr(msg, msgtype))) for name, msgtype, msg in (
        ("image 1920x1080 rgb8", "sensor_msgs/msg/Image", image),
        ("cloud 128x2048 Ouster", "sensor_msgs/msg/PointCloud2", cloud),
        ("TFMessage of 4", "tf2_msgs/msg/TFMessage", tf))}


def native_messages(rng: np.random.Generator) -> dict[str, tuple[ChannelType, bytes]]:
    """name -> (channel, protobuf bytes) of the same content in Foxglove schemas."""
    picture, scan = _picture(rng), _scan(rng)
    raw = RawImage(frame_id="camera_optical", width=WIDTH, height=HEIGHT, encoding="rgb8", step=WIDTH * 3,
                   data=picture.tobytes())
    raw.timestamp.FromNanoseconds(STAMP)
    jpeg = encode_image(picture, STAMP, "camera_optical", lossless=False)
    values = np.concatenate([scan.reshape(-1, 3), np.full((BEAMS * COLUMNS, 1), 100.0)], axis=1)
    cloud = pointcloud_from_array(values, ["x", "y", "z", "intensity"], STAMP, "lidar")
    transforms = FrameTransforms(transforms=[frame_transform(T_, STAMP, p, c) for p, c, T_ in _transforms()])
    out = {}
    for name, msg in (("image 1920x1080 rgb8", raw), ("image 1920x1080 JPEG (native)", jpeg),
                      ("cloud 128x2048 Ouster", cloud), ("TFMessage of 4", transforms)):
        schema = build_file_descriptor_set(type(msg)).SerializeToString()
        out[name] = (ChannelType("protobuf", msg.DESCRIPTOR.full_name, "protobuf", schema), msg.SerializeToString())
    return out


def use(record: Record) -> Any:
    """What a stage takes from a record: the pixels of an image (a cloud's record holds its finite points)."""
    return rgb_pixels(record) if isinstance(record, Image) else record


def variants(rng: np.random.Generator) -> list[tuple[str, str, Callable[[], Any], Callable[[Any], Any], int]]:
    """(message, library, bytes -> library object, object -> record -> used, message bytes)."""
    out = []
    for name, (msgtype, data) in ros2_messages(rng).items():
        text = BAG.generate_msgdef(msgtype, ros_version=2)[0]
        build = BUILDERS[msgtype][1]
        rosbags = deserializer(msgtype, text.encode(), "ros2msg", 2)
        mcap_ros2 = generate_dynamic(msgtype, text)[msgtype]
        out.append((name, "rosbags", lambda f=rosbags, d=data: f(d), lambda m, b=build: use(b(m)), len(data)))
        out.append((name, "mcap-ros2-support", lambda f=mcap_ros2, d=data: f(d), lambda m, b=build: use(b(m)),
                    len(data)))
    for name, (channel, data) in native_messages(rng).items():
        parse = DecoderFactory().decoder_for("protobuf", Schema(id=1, name=channel.schema_name,
                                                                encoding="protobuf", data=channel.schema_data))
        assert parse is not None
        build = foxglove.BUILDERS[channel.schema_name.removeprefix(foxglove.PREFIX)][1]
        out.append((name, "protobuf (foxglove-protobuf)", lambda f=parse, d=data: f(d), lambda m, b=build: use(b(m)),
                    len(data)))
    return out


def _ms_per_call(work: Callable[[], Any], repeat: int) -> float:
    timer = Timer()
    for _ in range(repeat):
        work()
    return 1000 * timer.seconds / repeat


def run(runs: int, span_ms: float = 20.0) -> str:
    rng = np.random.default_rng(0)
    cases = variants(rng)
    # a small message is timed over enough calls to span ~span_ms, so the clock and the cache of the round's other
    # (large) messages do not dominate it
    repeats = []
    for _name, _library, decode, to_record, _size in cases:
        once = _ms_per_call(lambda d=decode, r=to_record: r(d()), 1)
        repeats.append(max(1, int(span_ms / max(once, 1e-3))))
    decode_ms: list[list[float]] = [[] for _ in cases]
    total_ms: list[list[float]] = [[] for _ in cases]
    for _ in range(runs):
        for i, (_name, _library, decode, to_record, _size) in enumerate(cases):
            decode_ms[i].append(_ms_per_call(decode, repeats[i]))
            total_ms[i].append(_ms_per_call(lambda d=decode, r=to_record: r(d()), repeats[i]))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [f"{runs} rounds, median (min) per call (each round: a variant's calls repeated to span {span_ms:g} ms); "
             f"{platform.machine()}, Python {platform.python_version()}, {os.cpu_count()} cores, "
             f"load {load:.1f} at the end",
             "", "| message | bytes | decoder | bytes -> object ms, median (min) | "
                 "bytes -> record -> pixels ms, median (min) |",
             "|---|---|---|---|---|"]
    for i, (name, library, _d, _r, size) in enumerate(cases):
        d, total = decode_ms[i], total_ms[i]
        lines.append(f"| {name} | {size:,} | {library} | {statistics.median(d):.3f} ({min(d):.3f}) | "
                     f"{statistics.median(total):.3f} ({min(total):.3f}) |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=21)
    print(run(parser.parse_args().runs))


if __name__ == "__main__":
    main()
