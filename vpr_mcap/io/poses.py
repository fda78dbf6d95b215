"""A drive's vehicle pose track, from whatever the drive has, read once before its stream.

In order of preference (the ``pose`` role, :mod:`vpr_mcap.io.sources.roles`):

1. a pose topic (``foxglove.PoseInFrame`` as vpr-mcap writes ``/ins/pose``, ``nav_msgs/Odometry``,
   ``PoseStamped``, ...): its samples, in its frame;
2. the moving transforms (``/tf``) when there is no pose topic: the chain from the top of the vehicle's moving
   ancestors (``map``, or ``odom`` without a map) down to the vehicle, sampled at each stamp of the vehicle's own
   moving edge, every edge above it interpolated there;
3. satellite fixes (``NavSatFix``) when there is neither: positions in an east-north-up frame at the first fix,
   oriented by the IMU where one gives an orientation (REP-145: the IMU frame in ENU); without one the track has
   positions only (pairs from the fixes still work, the LiDAR submap cannot be placed).

The *vehicle* frame is the one the poses place: the option, else the pose message's child frame (Odometry), else
the frame the camera is mounted on (the top of the camera's chain of static transforms: ``vehicle`` in vpr-mcap's
files, ``base_link`` in a ROS log). Samples are taken in the order recorded and made strictly increasing
(:class:`~vpr_mcap.geometry.track.PoseTrack`: repeats dropped, split where the clock stepped back), each dropped
one reported. Drives compare in a *world* frame: ``world`` (vpr-mcap: UTM), ``utm`` or ``earth`` (ROS), the first
one above the pose frame by static transforms; ECEF for fixes; else the pose frame itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vpr_mcap.errors import InputError, UnusableMessage
from vpr_mcap.geometry.geodesy import ecef_from_enu_frame, ecef_from_geodetic
from vpr_mcap.geometry.interpolate import interpolate_poses
from vpr_mcap.geometry.se3 import rotation_from_quaternion
from vpr_mcap.geometry.track import STEP_BACK, PoseTrack
from vpr_mcap.geometry.tree import TransformTree
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.sources.records import Calibration, Fix, Image, Imu, Pose, Transforms
from vpr_mcap.io.sources.roles import Role
from vpr_mcap.io.sources.source import LogSource

GEO_FRAMES = ("world", "utm", "earth")  # frames drives compare in, looked for in this order
FIX_FRAME = "enu"  # the east-north-up frame at a drive's first fix (poses from fixes)
EARTH = "earth"  # ECEF (REP-105)


@dataclass(frozen=True)
class DrivePoses:
    """The vehicle's track in ``frame`` (``T_frame_vehicle`` samples), where ``frame`` lies in ``world``
    (``T_world_frame``), and how it was read (``how``, in words). ``oriented`` false: positions only."""

    track: PoseTrack
    frame: str
    vehicle: str
    T_world_frame: np.ndarray
    world: str
    how: str
    topic: str  # the topic the samples came from (named in warnings)
    oriented: bool = True


def track_problem(verdict: str, time_ns: int, previous_ns: int | None, dropped: int = 1,
                  next_ns: int | None = None) -> str:
    """What a warning says about a pose sample :class:`~vpr_mcap.geometry.track.MonotoneTrack` did not keep."""
    if verdict != STEP_BACK:
        return "repeats the time of the sample before it"
    assert previous_ns is not None, "a step back has a sample before it"
    back = (previous_ns - time_ns) / 1e9
    text = (f"time steps back {back:.3f} s (the sample before is at {previous_ns} ns): the track is split there, "
            f"the samples up to {previous_ns} ns are dropped")
    return text + (f", no pose between {previous_ns} and {next_ns} ns" if next_ns is not None else "")


def other_frame(frame: str, track_frame: str) -> str:
    """Why a pose in another frame than the track's is not used."""
    return f"pose in frame {frame!r}, the track's samples are in {track_frame!r}"


def add_transforms(tree: TransformTree, record: Transforms, static: bool) -> None:
    """Every transform of one message into the tree (moving ones at their stamps)."""
    for tf in record.transforms:
        if static:
            tree.add_static(tf.parent, tf.child, tf.T)
        else:
            assert tf.stamp_ns is not None  # the source stamps every record
            tree.add_moving(tf.parent, tf.child, tf.stamp_ns, tf.T)


def mounting_frame(tree: TransformTree, camera_frame: str) -> str:
    """The top of ``camera_frame``'s chain of static transforms: the frame the camera is mounted on."""
    frame = camera_frame
    while (parent := tree.parent_of(frame)) is not None and not tree.is_moving(frame):
        frame = parent
    return frame


def world_of(tree: TransformTree, frame: str) -> tuple[str, np.ndarray]:
    """The world frame ``frame`` compares in and ``T_world_frame`` (static transforms only): the first of
    :data:`GEO_FRAMES` above it, else ``frame`` itself (identity)."""
    for world in GEO_FRAMES:
        if world in tree.frames and tree.static_between(world, frame):
            T = tree.lookup(world, frame)
            if T is not None:
                return world, T
    return frame, np.eye(4)


def _report_events(track: PoseTrack, source: Path, topic: str, problems: MessageProblems) -> None:
    for event in track.events:
        after = track.times_ns[np.searchsorted(track.times_ns, event.previous_ns, side="right"):][:1]
        reason = track_problem(event.kind, event.time_ns, event.previous_ns, event.dropped,
                               int(after[0]) if event.kind == STEP_BACK and len(after) else None)
        problems.skip(source, topic, event.time_ns, reason, count=event.dropped)


def _camera_frame(records: list[Calibration | Image]) -> str | None:
    return next((r.frame_id for r in records if r.frame_id), None)


def read_drive_poses(source: LogSource, vehicle_frame: str = "", problems: MessageProblems | None = None
                     ) -> DrivePoses:
    """The drive's vehicle track (module docstring), one pass over the topics it needs (in recorded order)."""
    problems = problems if problems is not None else MessageProblems()
    roles = source.roles
    pose, fix, imu, calibration = (roles.topic(Role.POSE), roles.topic(Role.FIX), roles.topic(Role.IMU),
                                   roles.topic(Role.CAMERA_INFO))
    from_tf = roles.pose_from_transforms
    wanted = [*roles.static]
    if from_tf:
        wanted += [t for t in roles.transforms if t not in roles.static]
    elif pose is not None:
        wanted.append(pose)
    elif fix is not None:
        wanted += [fix, *([imu] if imu is not None else [])]
    else:
        raise InputError(source.path, "no pose: no pose topic (Odometry, PoseStamped, ...), no moving transforms "
                                      "(/tf) and no satellite fixes (NavSatFix): its frames cannot be placed")
    if calibration is not None:
        wanted.append(calibration)
    tree = TransformTree()
    samples: list[tuple[int, np.ndarray]] = []
    frame: str | None = None
    child = ""
    cameras: list[Calibration | Image] = []
    fixes: list[Fix] = []
    orientations: list[tuple[int, np.ndarray, str]] = []
    for topic, t, record in source.records(dict.fromkeys(wanted), problems, log_time_order=False):
        with problems.guard(source.path, topic, t):
            if isinstance(record, Transforms):
                add_transforms(tree, record, topic in roles.static)
            elif isinstance(record, Calibration):
                if not cameras:
                    cameras.append(record)
            elif isinstance(record, Pose):
                if frame is not None and record.frame_id != frame:
                    raise UnusableMessage(other_frame(record.frame_id, frame))
                assert record.stamp_ns is not None
                samples.append((record.stamp_ns, record.T))
                frame, child = record.frame_id, record.child_frame_id or child
            elif isinstance(record, Fix):
                if record.ok:
                    fixes.append(record)
            elif isinstance(record, Imu) and record.orientation is not None:
                assert record.stamp_ns is not None
                orientations.append((record.stamp_ns, record.orientation, record.frame_id))
    camera = _camera_frame(cameras)
    if from_tf:
        return _from_transforms(source, tree, vehicle_frame, camera, problems)
    if pose is not None:
        if not samples:
            raise InputError(source.path, f"no usable {pose} messages" if problems.skipped else f"no {pose} messages")
        vehicle = vehicle_frame or child or (mounting_frame(tree, camera) if camera else "vehicle")
        assert frame is not None
        track = PoseTrack.from_recorded([s[0] for s in samples], [s[1] for s in samples])
        _report_events(track, source.path, pose, problems)
        world, T_world_frame = world_of(tree, frame)
        return DrivePoses(track, frame, vehicle, T_world_frame, world, f"the pose topic {pose}", pose)
    assert fix is not None
    return _from_fixes(source, tree, fixes, orientations, vehicle_frame, camera, fix, imu, problems)


def _from_transforms(source: LogSource, tree: TransformTree, vehicle_frame: str, camera: str | None,
                     problems: MessageProblems) -> DrivePoses:
    """The vehicle's pose from the moving transforms: sampled at its own moving edge's stamps."""
    moving = ", ".join(t for t in source.roles.transforms if t not in source.roles.static)
    if vehicle_frame:
        vehicle = vehicle_frame
    elif camera is not None:
        vehicle = mounting_frame(tree, camera)
    else:
        raise InputError(source.path, "no camera_info message to find the camera's frame by: name the vehicle frame "
                                      "(--vehicle-frame)")
    ancestors = tree.ancestors(vehicle)
    moving_above = [f for f in ancestors if tree.is_moving(f)]
    if vehicle not in tree.moving:
        raise InputError(source.path, f"no moving transform ({moving}) places the vehicle frame {vehicle!r}: its "
                                      f"frames above are {' -> '.join(ancestors)}")
    # the fixed frame: the parent of the highest moving edge above the vehicle (map, or odom without a map)
    frame = tree.parent_of(moving_above[-1])
    assert frame is not None
    edge = tree.moving[vehicle]
    times, poses, missing = [], [], 0
    for t in edge.times:
        T = tree.lookup(frame, vehicle, t)
        if T is None:
            missing += 1
            continue
        times.append(t)
        poses.append(T)
    if missing:
        problems.skip(source.path, moving, edge.times[0], f"no pose: the transforms above {vehicle!r} do not reach "
                      f"{frame!r} at that time", count=missing)
    if not times:
        raise InputError(source.path, f"no time at which the moving transforms ({moving}) place {vehicle!r} in "
                                      f"{frame!r}")
    track = PoseTrack.from_recorded(times, poses)
    _report_events(track, source.path, moving, problems)
    world, T_world_frame = world_of(tree, frame)
    return DrivePoses(track, frame, vehicle, T_world_frame, world,
                      f"the transforms {moving} ({frame} -> {vehicle})", moving)


def _from_fixes(source: LogSource, tree: TransformTree, fixes: list[Fix],
                orientations: list[tuple[int, np.ndarray, str]], vehicle_frame: str, camera: str | None, topic: str,
                imu: str | None, problems: MessageProblems) -> DrivePoses:
    """Positions of the fixes in ENU at the first one; oriented by the IMU where it gives an orientation."""
    if not fixes:
        raise InputError(source.path, f"no usable {topic} fix (every one says it has none)")
    fixes = sorted(fixes, key=lambda f: f.stamp_ns or 0)
    first = fixes[0]
    T_ecef_enu = ecef_from_enu_frame(first.latitude, first.longitude, first.altitude)
    ecef = ecef_from_geodetic(np.array([f.latitude for f in fixes]), np.array([f.longitude for f in fixes]),
                              np.array([f.altitude for f in fixes]))
    enu = (ecef - T_ecef_enu[:3, 3]) @ T_ecef_enu[:3, :3]
    times = [int(f.stamp_ns or 0) for f in fixes]
    poses = np.repeat(np.eye(4)[None], len(fixes), axis=0)
    poses[:, :3, 3] = enu
    vehicle = vehicle_frame or (mounting_frame(tree, camera) if camera else "base_link")
    oriented = False
    if orientations:
        o_times = np.array([o[0] for o in orientations], dtype=np.int64)
        keep = np.concatenate([[True], np.diff(o_times) > 0])
        o_times = o_times[keep]
        rotations = np.repeat(np.eye(4)[None], len(o_times), axis=0)
        rotations[:, :3, :3] = [rotation_from_quaternion(o[1]) for o, k in zip(orientations, keep, strict=True) if k]
        imu_frame = orientations[0][2]
        T_imu_vehicle = tree.lookup(imu_frame, vehicle) if imu_frame and imu_frame != vehicle else np.eye(4)
        inside = (np.array(times) >= o_times[0]) & (np.array(times) <= o_times[-1])
        if T_imu_vehicle is not None and inside.any() and len(o_times) > 1:
            R = interpolate_poses(o_times, rotations, np.array(times)[inside])[:, :3, :3]
            poses = poses[inside]
            poses[:, :3, :3] = R @ T_imu_vehicle[:3, :3]
            times = [t for t, k in zip(times, inside, strict=True) if k]
            oriented = True
    if not oriented:
        problems.stage_off(source.path, f"no 6-DoF pose: only {topic} positions"
                           + (f" ({imu} gives no usable orientation)" if imu else " (no pose topic, moving transforms "
                              "or IMU orientation)")
                           + ": the LiDAR submap cannot be placed, so no 3-D points and no ICP; pairs come from the "
                           "fixes")
    track = PoseTrack.from_recorded(times, list(poses))
    _report_events(track, source.path, topic, problems)
    how = f"the fixes {topic}" + (f" oriented by {imu}" if oriented else " (positions only)")
    return DrivePoses(track, FIX_FRAME, vehicle, T_ecef_enu, EARTH, how, topic, oriented)
