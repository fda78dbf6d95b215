"""LiDAR messages of any dialect -> finite (N, 3) float64 x, y, z in the message's frame, and how many were dropped.

``sensor_msgs/PointCloud2`` of any layout (fields found by name at their offsets, any numeric datatype, padding in
``point_step`` and in each row's ``row_step``, organised clouds, big-endian), ``sensor_msgs/LaserScan`` and
``foxglove.LaserScan`` as points in the scan plane, and ``foxglove.PointCloud`` (the project's own clouds) with its
pose applied. Every layout is checked against the data before anything is allocated: a cloud whose declared size
the data cannot hold is an :class:`~vpr_mcap.errors.UnusableMessage`, never a large allocation or a traceback.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from vpr_mcap.errors import UnusableMessage
from vpr_mcap.geometry.se3 import transform_points
from vpr_mcap.io.codecs import array_from_pointcloud, pose_from_msg

# sensor_msgs/PointField datatype -> numpy type (byte order added per message)
POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
XYZ = ("x", "y", "z")


class PointField(Protocol):
    """A ``sensor_msgs/PointField`` as any ROS library decodes it."""

    name: str
    offset: int
    datatype: int
    count: int


def finite_points(xyz: np.ndarray) -> tuple[np.ndarray, int]:
    """The finite rows of (N, 3) ``xyz`` and how many were not; an UnusableMessage when none of N > 0 is."""
    finite = np.isfinite(xyz[:, 0]) & np.isfinite(xyz[:, 1]) & np.isfinite(xyz[:, 2])  # 10x .all(axis=1)
    kept = int(np.count_nonzero(finite))
    if len(xyz) and not kept:
        raise UnusableMessage(f"none of its {len(xyz)} points is finite")
    dropped = len(xyz) - kept
    return (np.compress(finite, xyz, axis=0) if dropped else xyz), dropped


def pointcloud2_xyz(fields: Sequence[PointField], width: int, height: int, point_step: int, row_step: int,
                    data: Any, big_endian: bool) -> np.ndarray:
    """(width * height, 3) float64 x, y, z of a ``PointCloud2``'s data (non-finite points kept), read in place from
    the data through the fields' offsets; an UnusableMessage when the layout and the data disagree."""
    names = [f.name for f in fields]
    missing = [axis for axis in XYZ if axis not in names]
    if missing:
        raise UnusableMessage(f"point cloud lacks {'/'.join(missing)} field{'s' if len(missing) > 1 else ''} "
                              f"(has {', '.join(names) or 'none'})")
    unknown = [f"{f.name} (datatype {f.datatype})" for f in fields if f.datatype not in POINTFIELD_TYPES]
    if unknown:
        raise UnusableMessage(f"point cloud field of unknown datatype: {', '.join(unknown)}")
    order = ">" if big_endian else "<"
    formats = {f.name: np.dtype(order + POINTFIELD_TYPES[f.datatype]) for f in fields}
    end = max(int(f.offset) + formats[f.name].itemsize * max(int(f.count), 1) for f in fields)
    point_step, row_step, width, height = int(point_step), int(row_step), int(width), int(height)
    if point_step < end:
        raise UnusableMessage(f"point_step {point_step} is shorter than its fields, which end at byte {end} "
                              f"({', '.join(f'{f.name}@{f.offset}' for f in fields)})")
    if row_step < width * point_step:
        raise UnusableMessage(f"row_step {row_step} is shorter than its {width} points of point_step {point_step} "
                              f"({width * point_step} bytes)")
    if len(data) != height * row_step:
        raise UnusableMessage(f"point cloud of {height}x{width} points with row_step {row_step} needs "
                              f"{height * row_step} bytes, has {len(data)}")
    if width * height == 0:
        return np.empty((0, 3))
    first = {f.name: f for f in fields}  # a name given twice: the first field of that name
    layout = np.dtype({"names": list(XYZ), "formats": [formats[a] for a in XYZ],
                       "offsets": [int(first[a].offset) for a in XYZ], "itemsize": point_step})
    points = np.ndarray((height, width), dtype=layout, buffer=data, strides=(row_step, point_step))
    xyz = np.empty((height * width, 3))
    for i, axis in enumerate(XYZ):
        column = xyz[:, i]
        column.shape = (height, width)  # a view of the column (setting a shape never copies), filled in one pass
        column[...] = points[axis]
    return xyz


def scan_plane_points(ranges: Any, first_angle: float, increment: float, range_min: float,
                      range_max: float) -> tuple[np.ndarray, int]:
    """(N, 3) points (z = 0) of a planar scan's ``ranges`` at ``first_angle + i * increment`` rad, keeping the finite
    ranges within [range_min, range_max], and how many were dropped. An empty result is a scan that saw nothing."""
    if not np.isfinite([first_angle, increment]).all():
        raise UnusableMessage(f"scan angles are not finite (first {first_angle:g}, increment {increment:g})")
    r = np.asarray(ranges, dtype=float)
    with np.errstate(invalid="ignore"):
        keep = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    angles = first_angle + increment * np.flatnonzero(keep)
    r = r[keep]
    xyz = np.column_stack([r * np.cos(angles), r * np.sin(angles), np.zeros(len(r))])
    return xyz, int(len(keep) - len(r))


def laser_scan_points(msg: Any) -> tuple[np.ndarray, int]:
    """A ``sensor_msgs/LaserScan``'s points in its frame (ranges outside [range_min, range_max] dropped)."""
    return scan_plane_points(msg.ranges, float(msg.angle_min), float(msg.angle_increment), float(msg.range_min),
                             float(msg.range_max))


def foxglove_laser_scan_points(msg: Any) -> tuple[np.ndarray, int]:
    """A ``foxglove.LaserScan``'s points in its frame, its pose applied: ranges evenly spread from ``start_angle``
    to ``end_angle`` (both included); a range that is not finite or not positive (no return) is dropped."""
    n = len(msg.ranges)
    increment = (float(msg.end_angle) - float(msg.start_angle)) / (n - 1) if n > 1 else 0.0
    xyz, dropped = scan_plane_points(msg.ranges, float(msg.start_angle), increment, np.nextafter(0.0, 1.0), np.inf)
    return _posed(msg, xyz), dropped


def foxglove_cloud_points(msg: Any) -> tuple[np.ndarray, int]:
    """(N, 3) finite x, y, z of a ``foxglove.PointCloud`` in its frame (the message's own pose applied) and how many
    non-finite points were dropped; an :class:`~vpr_mcap.errors.UnusableMessage` for a cloud that cannot be read,
    has no x/y/z, no finite point or a non-finite pose."""
    values, names = array_from_pointcloud(msg)
    try:
        xyz = values[:, [names.index("x"), names.index("y"), names.index("z")]].astype(float)
    except ValueError:
        raise UnusableMessage(f"point cloud in frame {msg.frame_id!r} lacks x/y/z fields (has {names})") from None
    xyz, dropped = finite_points(xyz)
    return _posed(msg, xyz), dropped


def _posed(msg: Any, xyz: np.ndarray) -> np.ndarray:
    """``xyz`` moved by the message's ``pose`` (a protobuf message without one: as they are). The identity pose the
    project writes adds +0.0: bit for bit what the product with the identity gives (-0.0 becomes 0.0), without a
    matrix product of the whole cloud (slow where BLAS threads contend for the cores)."""
    if hasattr(msg, "HasField") and not msg.HasField("pose"):
        return xyz
    T = pose_from_msg(msg.pose)
    return xyz + 0.0 if np.array_equal(T, _IDENTITY) else transform_points(T, xyz)


_IDENTITY = np.eye(4)
