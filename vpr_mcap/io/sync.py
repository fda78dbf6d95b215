"""Synchronised streaming: every camera frame with its pose, calibration, extrinsics and LiDAR submap.

One pass over a drive in log-time order, whatever wrote it: the messages come in as the typed records of
:mod:`vpr_mcap.io.sources.records`, routed by the drive's roles (:mod:`vpr_mcap.io.sources.roles`). Vehicle poses
(the drive's track as :mod:`vpr_mcap.io.poses` read it, optionally smoothed) are interpolated at each LiDAR scan's
and each image's own time (``header.stamp``; the log time where a message has none), in the track's frame (the
drive's ``map``); extrinsics come from the transform tree (:mod:`vpr_mcap.geometry.tree`: ``/tf_static``, and
``/tf`` for moving frames). Scans go into a :class:`~vpr_mcap.geometry.submap.RollingSubmap`; a frame is
released once a scan more than ``submap_radius_m`` ahead of it along the path has arrived (its window is
complete), so the reader holds only one window of scans and frames, not the drive. A frame keeps its log time
as its name (pairs, outputs) and its stamp as its place in time.

The camera frame is the calibration's optical frame (z forward, x right, y down, as ROS and OpenCV have it) with
its axes turned to x forward, y right, z down (RobotCar's camera frame, in which the pose features are computed),
so a drive gives the same features whatever convention its frames follow. In vpr-mcap's own files that frame is
the image frame's parent (``stereo_centre``), and the submap is published there; elsewhere in the optical frame.

Bad messages do not stop the pass (:mod:`vpr_mcap.io.problems`): a scan or pose that cannot be used is
skipped, the non-finite points of a scan are dropped, and the pose track is made strictly increasing
(:mod:`vpr_mcap.geometry.track`: repeated stamps dropped, split at a backward step); an image or scan whose
time falls in a split has no pose and is skipped. A calibration that cannot describe its camera is refused.
"""

from __future__ import annotations

import dataclasses
import functools
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vpr_mcap.choices import Smoothing
from vpr_mcap.config import check, setting
from vpr_mcap.errors import InputError, UnusableMessage
from vpr_mcap.geometry.interpolate import interpolate_poses
from vpr_mcap.geometry.projection import G_CAMERA_OPTICAL, Lens
from vpr_mcap.geometry.se3 import invert
from vpr_mcap.geometry.smoothing import FixedLagSmoother, SmootherConfig, smooth_rts
from vpr_mcap.geometry.submap import PlacedScan, RollingSubmap, place_scan, window_in_frame
from vpr_mcap.geometry.track import KEEP, MonotoneTrack
from vpr_mcap.geometry.tree import TransformTree
from vpr_mcap.io.poses import DrivePoses, add_transforms, mounting_frame, other_frame, read_drive_poses, track_problem
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.sources.calibration import intrinsics
from vpr_mcap.io.sources.images import rgb_pixels
from vpr_mcap.io.sources.records import Calibration, Cloud, Image, Pose, Transforms
from vpr_mcap.io.sources.roles import Role, Roles
from vpr_mcap.io.sources.source import LogSource, open_source

# moving transforms kept behind the oldest scan or frame still waiting: a message's stamp may trail its log time
TREE_KEPT_NS = 10_000_000_000
GAP = "gap"  # FrameSynchroniser._pose_at: the time falls between two segments of the pose track (never posed)

__all__ = ["SyncConfig", "CameraFrame", "FrameSynchroniser", "synchroniser_for", "iter_camera_frames",
           "smoothed_track", "read_pose_track", "GAP", "other_frame", "track_problem"]


@dataclass
class SyncConfig:
    """How to build each frame's submap, and which frame the vehicle's poses place."""

    # scans ahead of the frame and behind it
    submap_radius_m: float = setting(20.0, gt=0, le=1000, help="LiDAR scans within this distance along the path, m")
    # fixed_lag halves the submap error in the camera frame (docs/geometry.md); rts: a pre-pass over the poses;
    # none: raw poses
    smoothing: Smoothing = setting(Smoothing.FIXED_LAG, help="pose smoothing under the LiDAR submap: fixed_lag "
                                   "(streaming, 1-2 s behind), rts (one more pass), none")
    smoother: SmootherConfig = field(default_factory=SmootherConfig)  # noise model and lag (samples)
    # the frame the poses place ("": the pose message's child frame, else the frame the camera is mounted on)
    vehicle_frame: str = setting("", help="frame the vehicle's poses place (default: the pose's child frame, else "
                                 "the top of the camera's static transforms: base_link, vehicle)")
    arc_step_m: float = setting(0.5, gt=0)  # path length is summed over chords of at least this length (ignores jitter)

    def __post_init__(self) -> None:
        check(self)


@dataclass
class CameraFrame:
    """One image with everything the geometry stage needs; ``image`` and ``submap_camera`` are computed
    on first use (callers often skip frames, e.g. annotate needs only the paired ones)."""

    timestamp_ns: int  # log time: the frame's name in pair lists and outputs
    stored: Image  # the image as read
    K: np.ndarray  # 3x3 intrinsics of the image as stored
    image_size: tuple[int, int]  # (width, height)
    G_camera_image: np.ndarray  # image frame (z forward) -> camera frame (x forward)
    T_map_vehicle: np.ndarray  # interpolated (and optionally smoothed) pose at the image's stamp, pose frame
    T_vehicle_camera: np.ndarray
    window: list[PlacedScan] = field(repr=False)  # the window's scans (pose frame), fixed at release
    arc_m: float  # distance along the path from the first pose sample
    camera_frame_id: str = "stereo_centre"  # frame ``/vpr/submap`` is published in
    T_world_map: np.ndarray = field(default_factory=lambda: np.eye(4))  # pose frame in world (UTM offset)
    stamp_ns: int | None = None  # sensor time (header.stamp) the frame is placed at; None: its log time
    lens: Lens = field(default_factory=Lens)  # the calibration's distortion (none in vpr-mcap's files)
    T_published_camera: np.ndarray = field(default_factory=lambda: np.eye(4))  # camera -> camera_frame_id

    @functools.cached_property
    def image(self) -> np.ndarray:
        """HxWx3 uint8 RGB pixels."""
        return rgb_pixels(self.stored)

    @functools.cached_property
    def submap_camera(self) -> np.ndarray:
        """(N, 3) float32 LiDAR points of the +-radius window, in the camera frame."""
        return window_in_frame(self.window, self.T_map_camera)

    @property
    def T_map_camera(self) -> np.ndarray:
        return self.T_map_vehicle @ self.T_vehicle_camera

    @property
    def T_world_vehicle(self) -> np.ndarray:
        """The vehicle pose in ``world`` (UTM; float64, exact to nanometres)."""
        return self.T_world_map @ self.T_map_vehicle

    @property
    def T_world_camera(self) -> np.ndarray:
        return self.T_world_vehicle @ self.T_vehicle_camera


@dataclass
class _PendingFrame:
    time_ns: int  # log time
    stamp_ns: int  # where it is placed
    image: Image
    calibration: Calibration | None
    T_map_vehicle: np.ndarray | None = None
    arc_m: float = float("nan")


@dataclass(frozen=True)
class CameraMount:
    """Where a camera's optical frame sits: the camera frame (x forward) as ``T_vehicle_camera``, ``G`` (optical
    in camera), and the frame the camera's points are published in with ``T_published_camera``."""

    T_vehicle_camera: np.ndarray
    G_camera_image: np.ndarray
    published: str
    T_published_camera: np.ndarray


def camera_mount(tree: TransformTree, vehicle: str, optical: str, t_ns: int | None) -> CameraMount | None:
    """The camera frame of ``optical`` (the module docstring); None where the tree does not place it."""
    parent = tree.parent_of(optical)
    if parent is not None and optical in tree.static:
        _, G = tree.static[optical]
        if np.allclose(G, G_CAMERA_OPTICAL, rtol=0, atol=1e-12):  # vpr-mcap's files: the camera frame is the parent
            T = tree.lookup(vehicle, parent, t_ns)
            return None if T is None else CameraMount(T, G, parent, np.eye(4))
    T_vehicle_optical = tree.lookup(vehicle, optical, t_ns)
    if T_vehicle_optical is None:
        return None
    return CameraMount(T_vehicle_optical @ invert(G_CAMERA_OPTICAL), G_CAMERA_OPTICAL, optical,
                       invert(G_CAMERA_OPTICAL))


class FrameSynchroniser:
    """Push-based core of :func:`iter_camera_frames` (processors drive it message by message).

    ``push(topic, log_time_ns, record)`` returns the frames completed by this message; ``finish()`` releases the
    rest with whatever part of their window exists. ``roles`` say which topic is which; ``poses`` (the drive's
    track as :func:`read_pose_track` reads it, possibly smoothed) give the pose at every pose event (a pose
    message, or a moving transform of the vehicle) and where the track is split; without them the messages' own
    poses are used, made strictly increasing as they come. Skipped messages go to ``problems``.
    """

    def __init__(self, cfg: SyncConfig, roles: Roles, source: str | Path = "<stream>",
                 poses: DrivePoses | None = None, problems: MessageProblems | None = None) -> None:
        self.cfg, self.roles = cfg, roles
        self.source = source
        self.problems = problems if problems is not None else MessageProblems()
        self.submap = RollingSubmap(cfg.submap_radius_m)
        self.tree = TransformTree()
        self.poses = poses
        self.pose_frame: str | None = poses.frame if poses is not None else None
        self.vehicle: str | None = poses.vehicle if poses is not None else (cfg.vehicle_frame or None)
        self._track = poses.track if poses is not None else None
        self._cursor = 0  # next sample of ``track`` not yet seen in the stream
        self._live = MonotoneTrack()  # without a track: the stream's own order decides
        self._smoother: FixedLagSmoother | None = None
        self._smoother_segment = 0  # the track segment the smoother is on (while there is a smoother)
        self._ins_t: deque[int] = deque()
        self._ins_T: deque[np.ndarray] = deque()
        self._ins_arc: deque[float] = deque()
        self._ins_segment: deque[int] = deque()
        self._anchor: tuple[np.ndarray, float] | None = None  # odometer anchor: (position, path length)
        self._scans: deque[tuple[int, np.ndarray, str]] = deque()  # (stamp, points, frame) waiting for a pose
        self._frames: deque[_PendingFrame] = deque()
        self._calibration: Calibration | None = None
        self._calibration_t: int | None = None
        self._by_topic = {t: role for role, c in roles.choices.items() if (t := c.topic) is not None
                          and not c.from_transforms}
        self._placed = poses is None or poses.oriented  # positions only (fixes): scans cannot be placed
        # no scans will come (no LiDAR topic, or none can be placed): a frame is released once it has its pose
        self._scans_come = self._placed and roles.topic(Role.LIDAR) is not None
        self.dropped_frames = 0  # outside the pose track's time range
        self.dropped_scans = 0
        self.peak_points = 0  # largest submap held, for memory accounting

    @property
    def topics(self) -> list[str]:
        """The topics :meth:`push` takes (the transforms, then each role's)."""
        return self.roles.topics

    @property
    def oldest_pending_ns(self) -> int | None:
        """Log time of the oldest frame not released yet (None: none held); released frames are never older."""
        return self._frames[0].time_ns if self._frames else None

    # ------------------------------------------------------------------ input

    def push(self, topic: str, log_time_ns: int, record: Any) -> list[CameraFrame]:
        """Consume one record of a role topic; returns the frames whose window it completed."""
        if topic in self.roles.transforms:
            assert isinstance(record, Transforms)
            return self._add_transforms(topic, log_time_ns, record)
        role = self._by_topic.get(topic)
        if role == Role.CAMERA_INFO:
            self._add_calibration(log_time_ns, record)
        elif role == Role.IMAGE:
            assert isinstance(record, Image) and record.stamp_ns is not None
            self._frames.append(_PendingFrame(log_time_ns, record.stamp_ns, record, self._calibration))
            return self._advance()
        elif role == Role.LIDAR:
            if self._placed and (points := self._usable_points(topic, log_time_ns, record)) is not None:
                assert record.stamp_ns is not None
                self._scans.append((record.stamp_ns, points, record.frame_id))
                return self._advance()
        elif role == Role.POSE or (self.poses is not None and topic == self.poses.topic):
            return self._pose_event(topic, log_time_ns, record)
        return []

    def finish(self) -> list[CameraFrame]:
        """End of stream: flush the smoother, place what can be placed, release every held frame."""
        if self._smoother is not None:
            for t, pose in self._smoother.flush():
                self._add_ins(t, pose, self._smoother_segment)
        out = self._advance()
        while self._frames and self._frames[0].T_map_vehicle is not None:
            out.append(self._build(self._frames.popleft()))
        for frame in self._frames:  # never posed: the pose track ended before them
            self._drop_frame(frame)
        self.dropped_scans += len(self._scans)
        self._frames.clear()
        self._scans.clear()
        return out

    # ------------------------------------------------------------------ internals

    def _add_transforms(self, topic: str, log_time_ns: int, record: Transforms) -> list[CameraFrame]:
        with self.problems.guard(self.source, topic, log_time_ns):
            add_transforms(self.tree, record, topic in self.roles.static)
        if not self.roles.pose_from_transforms or topic in self.roles.static:
            return []
        out: list[CameraFrame] = []
        for tf in record.transforms:
            if tf.child == self._vehicle_for_transforms():
                assert tf.stamp_ns is not None
                out += self._pose_sample(topic, tf.stamp_ns, None)
        return out

    def _vehicle_for_transforms(self) -> str | None:
        """The vehicle frame (the track's; in a live stream the frame the camera, or before the first image the
        LiDAR, is mounted on, once the transforms place it)."""
        if self.vehicle is None and self._calibration is not None and self._calibration.frame_id:
            self.vehicle = mounting_frame(self.tree, self._calibration.frame_id)
        elif self.vehicle is None and self._scans and self.tree.parent_of(self._scans[0][2]) is not None:
            self.vehicle = mounting_frame(self.tree, self._scans[0][2])
        return self.vehicle

    def _pose_event(self, topic: str, log_time_ns: int, record: Any) -> list[CameraFrame]:
        if not isinstance(record, Pose):  # fixes or an IMU sample: their samples are the track's
            stamp = getattr(record, "stamp_ns", None)
            return self._pose_sample(topic, stamp, None) if self._track is not None and stamp is not None else []
        assert record.stamp_ns is not None
        return self._pose_sample(topic, record.stamp_ns, record)

    def _pose_sample(self, topic: str, stamp_ns: int, record: Pose | None) -> list[CameraFrame]:
        sample = self._track_sample(stamp_ns) if self._track is not None else self._live_sample(topic, stamp_ns,
                                                                                                 record)
        if sample is None:
            return []
        if self.pose_frame is None and record is not None:
            self.pose_frame = record.frame_id
        released = self._smooth(stamp_ns, *sample)
        for t, pose, segment in released:
            self._add_ins(t, pose, segment)
        return self._advance() if released else []

    def _add_calibration(self, log_time_ns: int, record: Calibration) -> None:
        """The calibration of the images from here on; one that cannot describe a camera is refused."""
        topic = self.roles.topic(Role.CAMERA_INFO)
        try:
            intrinsics(record)
            Lens.of(record.distortion_model, record.D)
        except ValueError as exc:
            raise InputError(self.source, f"{topic} at {log_time_ns} ns: {exc}") from None
        self._calibration, self._calibration_t = record, log_time_ns
        for frame in self._frames:
            if frame.time_ns == log_time_ns:
                frame.calibration = record

    def _usable_points(self, topic: str, log_time_ns: int, record: Cloud) -> np.ndarray | None:
        """A scan's points (its non-finite ones already dropped: a repair, said); None for one without points."""
        if record.dropped:
            self.problems.repair(self.source, topic, log_time_ns,
                                 f"{record.dropped} of its {record.dropped + len(record.points)} points are not "
                                 "finite, dropped")
        return record.points

    def _track_sample(self, stamp_ns: int) -> tuple[np.ndarray, int] | None:
        """The track's pose and segment at a pose event's stamp; None for an event the track left out
        (a repeat, a step back or an unusable pose: reported when the track was read)."""
        assert self._track is not None  # the caller checks
        times = self._track.times_ns
        if self._cursor < len(times) and times[self._cursor] < stamp_ns:  # the stream passed some samples
            self._cursor = int(np.searchsorted(times, stamp_ns))
        if self._cursor >= len(times) or times[self._cursor] != stamp_ns:
            return None
        i, self._cursor = self._cursor, self._cursor + 1
        return self._track.poses[i], int(self._track.segments[i])

    def _live_sample(self, topic: str, stamp_ns: int, record: Pose | None) -> tuple[np.ndarray, int] | None:
        """The event's own pose, when it is usable and later than the last one kept."""
        try:
            if record is not None:
                if self.pose_frame is not None and record.frame_id != self.pose_frame:
                    raise UnusableMessage(other_frame(record.frame_id, self.pose_frame))
                if self.vehicle is None:
                    self.vehicle = record.child_frame_id or None
                T = record.T
            else:
                T = self._pose_from_tree(stamp_ns)
                if T is None:
                    return None
        except UnusableMessage as exc:
            self.problems.skip(self.source, topic, stamp_ns, str(exc))
            return None
        previous = self._live.last_ns
        verdict = self._live.push(stamp_ns)
        if verdict != KEEP:
            self.problems.skip(self.source, topic, stamp_ns, track_problem(verdict, stamp_ns, previous))
            return None
        return T, self._live.segment

    def _pose_from_tree(self, stamp_ns: int) -> np.ndarray | None:
        """The vehicle in the parent of its highest moving ancestor, from the transforms so far (live mode)."""
        vehicle = self._vehicle_for_transforms()
        if vehicle is None:
            return None
        moving = [f for f in self.tree.ancestors(vehicle) if self.tree.is_moving(f)]
        if not moving:
            return None
        frame = self.pose_frame or self.tree.parent_of(moving[-1])
        assert frame is not None
        self.pose_frame = frame
        return self.tree.lookup(frame, vehicle, stamp_ns)

    def _smooth(self, t: int, T: np.ndarray, segment: int) -> list[tuple[int, np.ndarray, int]]:
        """INS samples released now (fixed lag: a smoother per track segment, flushed where the track splits)."""
        if self.cfg.smoothing != "fixed_lag":
            return [(t, T, segment)]
        out = []
        if self._smoother is not None and segment != self._smoother_segment:
            out += [(tt, pose, self._smoother_segment) for tt, pose in self._smoother.flush()]
            self._smoother = None
        if self._smoother is None:
            self._smoother, self._smoother_segment = FixedLagSmoother(self.cfg.smoother), segment
        return out + [(tt, pose, segment) for tt, pose in self._smoother.push(t, T)]

    def _add_ins(self, t: int, T: np.ndarray, segment: int) -> None:
        if self._ins_t and t <= self._ins_t[-1]:
            raise InputError(self.source, f"{self._pose_topic}: time {t} ns does not increase")
        # odometer with a dead band: distance counts from an anchor moved every arc_step_m, so INS jitter
        # (centimetres per sample) does not inflate the path length; kept non-decreasing
        if self._anchor is None:
            self._anchor, arc = (T[:3, 3].copy(), 0.0), 0.0
        else:
            step = float(np.linalg.norm(T[:3, 3] - self._anchor[0]))
            arc = max(self._ins_arc[-1], self._anchor[1] + step)
            if step >= self.cfg.arc_step_m:
                self._anchor = (T[:3, 3].copy(), arc)
        self._ins_t.append(int(t))
        self._ins_T.append(T)
        self._ins_arc.append(arc)
        self._ins_segment.append(int(segment))

    def _pose_at(self, t: int) -> tuple[np.ndarray, float] | str | None:
        """Interpolated pose and path position at ``t``; None while the INS has not reached ``t``; :data:`GAP`
        when ``t`` falls between two segments of the track (it never gets a pose)."""
        if not self._ins_t or t > self._ins_t[-1] or t < self._ins_t[0]:
            return None
        times = np.fromiter(self._ins_t, dtype=np.int64, count=len(self._ins_t))
        i = int(np.clip(np.searchsorted(times, t), 1, max(len(times) - 1, 1)))
        lo = max(i - 1, 0)
        if t not in (times[lo], times[i]) and self._ins_segment[lo] != self._ins_segment[i]:
            return GAP
        pose = interpolate_poses(times[lo : i + 1], np.array([self._ins_T[k] for k in range(lo, i + 1)]), t)[0]
        arcs = [self._ins_arc[k] for k in range(lo, i + 1)]
        return pose, float(np.interp(t, times[lo : i + 1], arcs))

    def _drop_frame(self, frame: _PendingFrame) -> None:
        """An image outside the pose track's time span: counted and said (it gets no frame)."""
        self.dropped_frames += 1
        t, pose = frame.stamp_ns, self._pose_topic
        where = (f"its stamp {t} ns lies before the oldest {pose} sample held, at {self._ins_t[0]} ns"
                 if self._before_ins(t) else
                 f"its stamp {t} ns lies after the last {pose} sample, at {self._ins_t[-1]} ns" if self._ins_t else
                 f"no usable {pose} sample came")
        self.problems.skip(self.source, self.roles.topic(Role.IMAGE) or "image", frame.time_ns, f"no pose: {where}")

    def _gap_reason(self, t: int) -> str:
        times = np.fromiter(self._ins_t, dtype=np.int64, count=len(self._ins_t))
        i = int(np.searchsorted(times, t))
        return (f"no pose: it lies between {self._pose_topic} samples at {times[i - 1]} and {times[i]} ns, where "
                "the track is split (its clock stepped back)")

    def _before_ins(self, t: int) -> bool:
        return bool(self._ins_t) and t < self._ins_t[0]

    def _advance(self) -> list[CameraFrame]:
        """Place scans and pose frames the INS has passed, release complete frames, forget old data."""
        while self._scans and self._vehicle_for_transforms() is not None:  # a live stream: the camera names it
            t, points, frame_id = self._scans[0]
            if self._before_ins(t):  # no pose before the first INS sample: cannot be placed
                self._scans.popleft()
                self.dropped_scans += 1
                continue
            if (placed := self._pose_at(t)) is None:
                break
            self._scans.popleft()
            if isinstance(placed, str):  # GAP
                self.problems.skip(self.source, self.roles.topic(Role.LIDAR) or "lidar", t, self._gap_reason(t))
                continue
            pose, arc = placed
            self.submap.add(arc, place_scan(t, points, pose, self._extrinsic(frame_id, t)))
        self.peak_points = max(self.peak_points, self.submap.n_points)
        in_gap = []
        for frame in self._frames:
            if frame.T_map_vehicle is None and (posed := self._pose_at(frame.stamp_ns)) is not None:
                if isinstance(posed, str):  # GAP
                    self.problems.skip(self.source, self.roles.topic(Role.IMAGE) or "image", frame.time_ns,
                                       self._gap_reason(frame.stamp_ns))
                    in_gap.append(frame)
                    continue
                frame.T_map_vehicle, frame.arc_m = posed
        if in_gap:
            self._frames = deque(f for f in self._frames if not any(f is g for g in in_gap))
        out = []
        while self._frames:
            head = self._frames[0]
            if self._before_ins(head.stamp_ns) and head.T_map_vehicle is None:
                self._drop_frame(self._frames.popleft())
            elif head.T_map_vehicle is not None and (self.submap.is_complete(head.arc_m) or not self._scans_come):
                out.append(self._build(self._frames.popleft()))
            else:
                break
        self._forget()
        return out

    def _forget(self) -> None:
        """Keep the scans a held or future frame may use, and the INS samples still to interpolate."""
        arcs = [f.arc_m for f in self._frames if f.T_map_vehicle is not None]
        if self._ins_arc:
            arcs.append(self._ins_arc[-1])  # frames not posed yet lie at or beyond the newest INS sample
        if arcs:
            self.submap.forget_before(min(arcs))
        waiting = [s[0] for s in self._scans] + [f.stamp_ns for f in self._frames if f.T_map_vehicle is None]
        oldest = min(waiting) if waiting else (self._ins_t[-1] if self._ins_t else 0)
        self.tree.forget_before(oldest - TREE_KEPT_NS)
        while len(self._ins_t) > 2 and self._ins_t[1] <= oldest:
            self._ins_t.popleft()
            self._ins_T.popleft()
            self._ins_arc.popleft()
            self._ins_segment.popleft()

    @property
    def _pose_topic(self) -> str:
        return self.poses.topic if self.poses is not None else (self.roles.topic(Role.POSE) or "pose")

    def _vehicle(self) -> str:
        """The frame the poses place (decided when the track was read, or as a live stream goes)."""
        vehicle = self._vehicle_for_transforms()
        if vehicle is None:
            raise InputError(self.source, "cannot tell which frame the poses place: name it (--vehicle-frame)")
        return vehicle

    def _known_frames(self) -> str:
        return ", ".join(sorted(self.tree.frames)) or "none"

    def _extrinsic(self, frame_id: str, stamp_ns: int) -> np.ndarray:
        """``T_vehicle_frame`` from the transform tree (static edges, moving ones at ``stamp_ns``)."""
        vehicle = self._vehicle()
        try:
            T = self.tree.lookup(vehicle, frame_id, stamp_ns)
        except ValueError as exc:  # a loop in the tree
            raise InputError(self.source, str(exc)) from None
        if T is None:
            transforms = ", ".join(self.roles.transforms) or "no transforms topic"
            raise InputError(self.source, f"no transform ({transforms}) places frame {frame_id!r} in {vehicle!r} "
                                          f"at {stamp_ns} ns (frames: {self._known_frames()})")
        return T

    def _build(self, frame: _PendingFrame) -> CameraFrame:
        calibration_topic = self.roles.topic(Role.CAMERA_INFO)
        if frame.calibration is None:
            raise InputError(self.source, f"image at {frame.time_ns} ns has no {calibration_topic or 'camera_info'} "
                                          "before it")
        K, width, height = intrinsics(frame.calibration)
        optical = frame.calibration.frame_id or frame.image.frame_id
        vehicle = self._vehicle()
        try:
            mount = camera_mount(self.tree, vehicle, optical, frame.stamp_ns)
        except ValueError as exc:
            raise InputError(self.source, str(exc)) from None
        if mount is None:
            transforms = ", ".join(self.roles.transforms) or "no transforms topic"
            raise InputError(self.source, f"no transform ({transforms}) places the camera frame {optical!r} in "
                                          f"{vehicle!r} (frames: {self._known_frames()})")
        assert frame.T_map_vehicle is not None and self.pose_frame is not None
        T_world_map = self.poses.T_world_frame if self.poses is not None else self._world_of(self.pose_frame)
        return CameraFrame(
            timestamp_ns=frame.time_ns,
            stored=frame.image,
            K=K,
            image_size=(width, height),
            G_camera_image=mount.G_camera_image,
            T_map_vehicle=frame.T_map_vehicle,
            T_vehicle_camera=mount.T_vehicle_camera,
            window=self.submap.window_scans(frame.arc_m),  # scans are forgotten later: fix the window now
            arc_m=frame.arc_m,
            camera_frame_id=mount.published,
            T_world_map=T_world_map,
            stamp_ns=frame.stamp_ns,
            lens=Lens.of(frame.calibration.distortion_model, frame.calibration.D),
            T_published_camera=mount.T_published_camera,
        )

    def _world_of(self, frame: str) -> np.ndarray:
        from vpr_mcap.io.poses import world_of

        return world_of(self.tree, frame)[1]


def read_pose_track(source: LogSource, cfg: SyncConfig | None = None,
                    problems: MessageProblems | None = None) -> DrivePoses:
    """The drive's vehicle track as recorded (:func:`vpr_mcap.io.poses.read_drive_poses`), for ``cfg``'s vehicle
    frame."""
    return read_drive_poses(source, (cfg or SyncConfig()).vehicle_frame, problems)


def smoothed_track(poses: DrivePoses, cfg: SyncConfig) -> DrivePoses:
    """The track the synchroniser uses: ``"rts"`` smooths each segment offline; the other modes keep the
    samples (``"fixed_lag"`` smooths them as they stream)."""
    if cfg.smoothing != "rts":
        return poses
    track = poses.track
    smoothed = track.poses.copy()
    for part in track.segment_slices():
        smoothed[part] = smooth_rts(track.times_ns[part], track.poses[part], cfg.smoother)
    return dataclasses.replace(poses, track=track.with_poses(smoothed))


def synchroniser_for(source: LogSource, cfg: SyncConfig, poses: DrivePoses | None = None,
                     problems: MessageProblems | None = None) -> FrameSynchroniser:
    """A synchroniser for one drive with its pose track (``poses``, as stored, when the caller has read them
    already, else one pass over the topics they come from), smoothed first for ``"rts"``."""
    problems = problems if problems is not None else MessageProblems()
    if poses is None:
        poses = read_pose_track(source, cfg, problems)
    return FrameSynchroniser(cfg, source.roles, source.path, smoothed_track(poses, cfg), problems)


def iter_camera_frames(drive: str | Path | LogSource, cfg: SyncConfig | None = None,
                       problems: MessageProblems | None = None) -> Iterator[CameraFrame]:
    """Yield every camera frame of a drive in log-time order with pose, calibration and submap."""
    cfg = cfg or SyncConfig()
    problems = problems if problems is not None else MessageProblems()
    source = drive if isinstance(drive, LogSource) else open_source(drive)
    sync = synchroniser_for(source, cfg, problems=problems)
    for topic, t, record in source.records(sync.topics, problems):
        yield from sync.push(topic, t, record)
    yield from sync.finish()
