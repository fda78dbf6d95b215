"""Synchronised streaming: every camera frame with its INS pose, calibration, extrinsics and LiDAR submap.

One pass over a drive in log-time order. INS poses (optionally smoothed) are interpolated at each LiDAR
scan's and each image's time, in the frame ``/ins/pose`` is in (the drive's local ``map``, or ``world``
in files converted before it existed); scans go into a :class:`~vpr_mcap.geometry.submap.RollingSubmap`; a frame
is released once a scan more than ``submap_radius_m`` ahead of it along the path has arrived (its window
is complete), so the reader holds only one window of scans and frames, not the drive.

Bad messages do not stop the pass (:mod:`vpr_mcap.io.problems`): a scan or pose that cannot be used is
skipped, the non-finite points of a scan are dropped, and the pose track is made strictly increasing
(:mod:`vpr_mcap.geometry.track`: repeated stamps dropped, split at a backward step); an image or scan whose
time falls in a split has no pose and is skipped. A calibration that cannot describe its camera is refused.
"""

from __future__ import annotations

import functools
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vpr_mcap.choices import Smoothing
from vpr_mcap.config import check, setting
from vpr_mcap.contract import (
    FRAME_WORLD,
    SCHEMAS,
    TOPIC_CAMERA_INFO,
    TOPIC_IMAGE,
    TOPIC_INS_POSE,
    TOPIC_LMS_FRONT,
    TOPIC_TF_STATIC,
)
from vpr_mcap.errors import InputError, UnusableMessage
from vpr_mcap.geometry.interpolate import interpolate_poses
from vpr_mcap.geometry.se3 import transform_points
from vpr_mcap.geometry.smoothing import FixedLagSmoother, SmootherConfig, smooth_rts
from vpr_mcap.geometry.submap import PlacedScan, RollingSubmap, place_scan, window_in_frame
from vpr_mcap.geometry.track import KEEP, REPEAT, STEP_BACK, MonotoneTrack, PoseTrack
from vpr_mcap.io.codecs import (
    array_from_pointcloud,
    decode_image,
    expect_type,
    intrinsics_from_calibration,
    pose_from_msg,
    transform_from_msg,
)
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.reader import iter_messages

GAP = "gap"  # FrameSynchroniser._pose_at: the time falls between two segments of the pose track (never posed)


@dataclass
class SyncConfig:
    """What to read and how to build each frame's submap."""

    # scans ahead of the frame and behind it
    submap_radius_m: float = setting(20.0, gt=0, le=1000, help="LMS-front scans within this distance along the path, m")
    # fixed_lag halves the submap error in the camera frame (docs/geometry.md); rts: a pre-pass over /ins/pose;
    # none: raw INS
    smoothing: Smoothing = setting(Smoothing.FIXED_LAG, help="INS smoothing under the LiDAR submap: fixed_lag "
                                   "(streaming, 1-2 s behind), rts (one more pass), none")
    smoother: SmootherConfig = field(default_factory=SmootherConfig)  # noise model and lag (samples)
    image_topic: str = setting(TOPIC_IMAGE, non_empty=True)
    calibration_topic: str = setting(TOPIC_CAMERA_INFO, non_empty=True)
    lidar_topic: str = setting(TOPIC_LMS_FRONT, non_empty=True)
    pose_topic: str = setting(TOPIC_INS_POSE, non_empty=True)
    tf_static_topic: str = setting(TOPIC_TF_STATIC, non_empty=True)
    vehicle_frame: str = setting("vehicle", non_empty=True)
    arc_step_m: float = setting(0.5, gt=0)  # path length is summed over chords of at least this length (ignores jitter)

    def __post_init__(self) -> None:
        check(self)

    @property
    def topics(self) -> list[str]:
        return [self.tf_static_topic, self.pose_topic, self.lidar_topic, self.calibration_topic, self.image_topic]

    @property
    def schemas(self) -> dict[str, str]:
        """The message type each topic read must carry (a message of another type on it is skipped)."""
        return {self.tf_static_topic: SCHEMAS[TOPIC_TF_STATIC], self.pose_topic: SCHEMAS[TOPIC_INS_POSE],
                self.lidar_topic: SCHEMAS[TOPIC_LMS_FRONT], self.calibration_topic: SCHEMAS[TOPIC_CAMERA_INFO],
                self.image_topic: SCHEMAS[TOPIC_IMAGE]}


@dataclass
class CameraFrame:
    """One image with everything the geometry stage needs; ``image`` and ``submap_camera`` are computed
    on first use (callers often skip frames, e.g. annotate needs only the paired ones)."""

    timestamp_ns: int
    compressed: Any  # the foxglove.CompressedImage as read
    K: np.ndarray  # 3x3 intrinsics of the image as stored
    image_size: tuple[int, int]  # (width, height)
    G_camera_image: np.ndarray  # image frame (z forward) -> camera frame (x forward)
    T_map_vehicle: np.ndarray  # interpolated (and optionally smoothed) INS pose at the image time, pose frame
    T_vehicle_camera: np.ndarray
    window: list[PlacedScan] = field(repr=False)  # the window's scans (pose frame), fixed at release
    arc_m: float  # distance along the path from the first INS sample
    camera_frame_id: str = "stereo_centre"  # frame of ``submap_camera`` (parent of the image's frame)
    T_world_map: np.ndarray = field(default_factory=lambda: np.eye(4))  # pose frame in world (UTM offset)

    @functools.cached_property
    def image(self) -> np.ndarray:
        """HxWx3 uint8 RGB pixels."""
        return decode_image(self.compressed)

    @functools.cached_property
    def submap_camera(self) -> np.ndarray:
        """(N, 3) float32 LMS-front points of the +-radius window, in the camera frame."""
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
    time_ns: int
    compressed: Any
    calibration: tuple[np.ndarray, int, int] | None
    T_map_vehicle: np.ndarray | None = None
    arc_m: float = float("nan")


class StaticTransforms:
    """The ``/tf_static`` tree: ``child -> (parent, T_parent_child)``, chained on demand."""

    def __init__(self) -> None:
        self.parents: dict[str, tuple[str, np.ndarray]] = {}

    def add(self, msg: Any) -> None:
        """Keep one ``FrameTransform`` (an :class:`~vpr_mcap.errors.UnusableMessage` for a non-finite one)."""
        self.parents[msg.child_frame_id] = (msg.parent_frame_id, transform_from_msg(msg))

    def chain(self, frame: str, root: str) -> np.ndarray | None:
        """``T_root_frame`` through intermediate frames; None when ``frame`` does not reach ``root``."""
        T = np.eye(4)
        for _ in range(32):
            if frame == root:
                return T
            if frame not in self.parents:
                return None
            parent, T_parent = self.parents[frame]
            frame, T = parent, T_parent @ T
        return None

    def world_of(self, frame: str) -> np.ndarray:
        """``T_world_frame``: identity for ``world`` itself and for a frame no static transform places."""
        found = self.chain(frame, FRAME_WORLD)
        return np.eye(4) if found is None else found


class FrameSynchroniser:
    """Push-based core of :func:`iter_camera_frames` (processors drive it message by message).

    ``push(topic, log_time_ns, msg)`` returns the frames completed by this message; ``finish()``
    releases the rest with whatever part of their window exists. ``track`` (the drive's pose track as
    :func:`read_stored_pose_track` reads it, possibly smoothed) gives the pose of every ``/ins/pose`` message
    and where the track is split; without it the messages' own poses are used, made strictly increasing as
    they come. Skipped messages go to ``problems``.
    """

    def __init__(self, cfg: SyncConfig, source: str | Path = "<stream>", track: PoseTrack | None = None,
                 problems: MessageProblems | None = None) -> None:
        self.cfg = cfg
        self.source = source
        self.problems = problems if problems is not None else MessageProblems()
        self._schemas = cfg.schemas
        self.submap = RollingSubmap(cfg.submap_radius_m)
        self.static = StaticTransforms()
        self.pose_frame: str | None = None  # frame_id of /ins/pose (``map`` for drives converted now)
        self._track, self._cursor = track, 0  # next sample of ``track`` not yet seen in the stream
        self._live = MonotoneTrack()  # without a track: the stream's own order decides
        self._smoother: FixedLagSmoother | None = None
        self._smoother_segment = 0  # the track segment the smoother is on (while there is a smoother)
        self._ins_t: deque[int] = deque()
        self._ins_T: deque[np.ndarray] = deque()
        self._ins_arc: deque[float] = deque()
        self._ins_segment: deque[int] = deque()
        self._anchor: tuple[np.ndarray, float] | None = None  # odometer anchor: (position, path length)
        self._scans: deque[tuple[int, np.ndarray, str]] = deque()  # waiting for the INS to pass them
        self._frames: deque[_PendingFrame] = deque()
        self._calibration: tuple[np.ndarray, int, int] | None = None
        self._calibration_t: int | None = None
        self.dropped_frames = 0  # outside the INS time range
        self.dropped_scans = 0
        self.peak_points = 0  # largest submap held, for memory accounting

    @property
    def oldest_pending_ns(self) -> int | None:
        """Log time of the oldest frame not released yet (None: none held); released frames are never older."""
        return self._frames[0].time_ns if self._frames else None

    # ------------------------------------------------------------------ input

    def push(self, topic: str, log_time_ns: int, msg: Any) -> list[CameraFrame]:
        """Consume one message; returns the frames whose window it completed."""
        cfg = self.cfg
        try:
            expect_type(msg, self._schemas.get(topic))
        except UnusableMessage as exc:  # another type on a topic read (a second channel, another schema)
            self.problems.skip(self.source, topic, log_time_ns, str(exc))
            return []
        if topic == cfg.tf_static_topic:
            with self.problems.guard(self.source, topic, log_time_ns):
                self.static.add(msg)
            return []
        if topic == cfg.calibration_topic:
            self._add_calibration(log_time_ns, msg)
            return []
        if topic == cfg.image_topic:
            self._frames.append(_PendingFrame(log_time_ns, msg, self._calibration))
            return self._advance()
        if topic == cfg.lidar_topic:
            points = self._usable_points(log_time_ns, msg)
            if points is None:
                return []
            self._scans.append((log_time_ns, points, msg.frame_id))
            return self._advance()
        if topic == cfg.pose_topic:
            sample = self._track_sample(log_time_ns) if self._track is not None else self._live_sample(log_time_ns, msg)
            if sample is None:
                return []
            self.pose_frame = self.pose_frame or msg.frame_id
            released = self._smooth(log_time_ns, *sample)
            for t, pose, segment in released:
                self._add_ins(t, pose, segment)
            return self._advance() if released else []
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
            self._drop_frame(frame.time_ns)
        self.dropped_scans += len(self._scans)
        self._frames.clear()
        self._scans.clear()
        return out

    # ------------------------------------------------------------------ internals

    def _add_calibration(self, log_time_ns: int, msg: Any) -> None:
        """The calibration of the images from here on; one that cannot describe a camera is refused."""
        try:
            calib = intrinsics_from_calibration(msg)
        except ValueError as exc:
            raise InputError(self.source, f"{self.cfg.calibration_topic} at {log_time_ns} ns: {exc}") from None
        self._calibration, self._calibration_t = calib, log_time_ns
        for frame in self._frames:
            if frame.time_ns == log_time_ns:
                frame.calibration = calib

    def _usable_points(self, log_time_ns: int, msg: Any) -> np.ndarray | None:
        """A scan's points without its non-finite ones (a repair); None for a scan that cannot be used."""
        topic = self.cfg.lidar_topic
        try:
            points, dropped = _scan_points(msg)
        except UnusableMessage as exc:
            self.problems.skip(self.source, topic, log_time_ns, str(exc))
            return None
        if dropped:
            self.problems.repair(self.source, topic, log_time_ns,
                                 f"{dropped} of its {dropped + len(points)} points are not finite, dropped")
        return points

    def _track_sample(self, log_time_ns: int) -> tuple[np.ndarray, int] | None:
        """The track's pose and segment at a pose message's time; None for a message the track left out
        (a repeat, a step back or an unusable pose: reported when the track was read)."""
        assert self._track is not None  # the caller checks
        times = self._track.times_ns
        if self._cursor < len(times) and times[self._cursor] < log_time_ns:  # the stream passed some samples
            self._cursor = int(np.searchsorted(times, log_time_ns))
        if self._cursor >= len(times) or times[self._cursor] != log_time_ns:
            return None
        i, self._cursor = self._cursor, self._cursor + 1
        return self._track.poses[i], int(self._track.segments[i])

    def _live_sample(self, log_time_ns: int, msg: Any) -> tuple[np.ndarray, int] | None:
        """The message's own pose, when it is usable and later than the last one kept."""
        topic = self.cfg.pose_topic
        try:
            if self.pose_frame is not None and msg.frame_id != self.pose_frame:
                raise UnusableMessage(other_frame(msg.frame_id, self.pose_frame))
            T = pose_from_msg(msg.pose)
        except UnusableMessage as exc:
            self.problems.skip(self.source, topic, log_time_ns, str(exc))
            return None
        previous = self._live.last_ns
        verdict = self._live.push(log_time_ns)
        if verdict != KEEP:
            self.problems.skip(self.source, topic, log_time_ns, track_problem(verdict, log_time_ns, previous))
            return None
        return T, self._live.segment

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
            raise InputError(self.source, f"{self.cfg.pose_topic}: time {t} ns does not increase")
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

    def _drop_frame(self, t: int) -> None:
        """An image outside the pose track's time span: counted and said (it gets no frame)."""
        self.dropped_frames += 1
        pose = self.cfg.pose_topic
        where = (f"it lies before the first {pose} sample at {self._ins_t[0]} ns" if self._before_ins(t) else
                 f"it lies after the last {pose} sample at {self._ins_t[-1]} ns" if self._ins_t else
                 f"no usable {pose} sample came")
        self.problems.skip(self.source, self.cfg.image_topic, t, f"no pose: {where}")

    def _gap_reason(self, t: int) -> str:
        times = np.fromiter(self._ins_t, dtype=np.int64, count=len(self._ins_t))
        i = int(np.searchsorted(times, t))
        return (f"no pose: it lies between {self.cfg.pose_topic} samples at {times[i - 1]} and {times[i]} ns, where "
                "the track is split (its clock stepped back)")

    def _before_ins(self, t: int) -> bool:
        return bool(self._ins_t) and t < self._ins_t[0]

    def _advance(self) -> list[CameraFrame]:
        """Place scans and pose frames the INS has passed, release complete frames, forget old data."""
        while self._scans:
            t, points, frame_id = self._scans[0]
            if self._before_ins(t):  # no pose before the first INS sample: cannot be placed
                self._scans.popleft()
                self.dropped_scans += 1
                continue
            if (placed := self._pose_at(t)) is None:
                break
            self._scans.popleft()
            if isinstance(placed, str):  # GAP
                self.problems.skip(self.source, self.cfg.lidar_topic, t, self._gap_reason(t))
                continue
            pose, arc = placed
            self.submap.add(arc, place_scan(t, points, pose, self._extrinsic(frame_id)))
        self.peak_points = max(self.peak_points, self.submap.n_points)
        in_gap = []
        for frame in self._frames:
            if frame.T_map_vehicle is None and (posed := self._pose_at(frame.time_ns)) is not None:
                if isinstance(posed, str):  # GAP
                    self.problems.skip(self.source, self.cfg.image_topic, frame.time_ns,
                                       self._gap_reason(frame.time_ns))
                    in_gap.append(frame)
                    continue
                frame.T_map_vehicle, frame.arc_m = posed
        if in_gap:
            self._frames = deque(f for f in self._frames if not any(f is g for g in in_gap))
        out = []
        while self._frames:
            head = self._frames[0]
            if self._before_ins(head.time_ns) and head.T_map_vehicle is None:
                self._frames.popleft()
                self._drop_frame(head.time_ns)
            elif head.T_map_vehicle is not None and self.submap.is_complete(head.arc_m):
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
        waiting = [s[0] for s in self._scans] + [f.time_ns for f in self._frames if f.T_map_vehicle is None]
        oldest = min(waiting) if waiting else (self._ins_t[-1] if self._ins_t else 0)
        while len(self._ins_t) > 2 and self._ins_t[1] <= oldest:
            self._ins_t.popleft()
            self._ins_T.popleft()
            self._ins_arc.popleft()
            self._ins_segment.popleft()

    def _extrinsic(self, frame_id: str) -> np.ndarray:
        """``T_vehicle_frame`` from the static transforms (chains through intermediate frames)."""
        T = self.static.chain(frame_id, self.cfg.vehicle_frame)
        if T is None:
            known = ", ".join(sorted(self.static.parents)) or "none"
            raise InputError(self.source, f"no {self.cfg.tf_static_topic} transform places frame {frame_id!r} "
                                          f"in {self.cfg.vehicle_frame!r} (known: {known})")
        return T

    def _build(self, frame: _PendingFrame) -> CameraFrame:
        if frame.calibration is None:
            raise InputError(self.source, f"image at {frame.time_ns} ns has no {self.cfg.calibration_topic} before it")
        K, width, height = frame.calibration
        image_frame = frame.compressed.frame_id
        if image_frame not in self.static.parents:
            raise InputError(self.source, f"no {self.cfg.tf_static_topic} transform for image frame {image_frame!r}")
        camera_frame, G_camera_image = self.static.parents[image_frame]
        T_vehicle_camera = self._extrinsic(camera_frame)
        assert frame.T_map_vehicle is not None and self.pose_frame is not None
        return CameraFrame(
            timestamp_ns=frame.time_ns,
            compressed=frame.compressed,
            K=K,
            image_size=(width, height),
            G_camera_image=G_camera_image,
            T_map_vehicle=frame.T_map_vehicle,
            T_vehicle_camera=T_vehicle_camera,
            window=self.submap.window_scans(frame.arc_m),  # scans are forgotten later: fix the window now
            arc_m=frame.arc_m,
            camera_frame_id=camera_frame,
            T_world_map=self.static.world_of(self.pose_frame),
        )


def _scan_points(msg: Any) -> tuple[np.ndarray, int]:
    """(N, 3) finite x, y, z of a PointCloud in its frame (the message's own pose applied) and how many
    non-finite points were dropped; an :class:`~vpr_mcap.errors.UnusableMessage` for a cloud that cannot be
    read, has no x/y/z, no finite point or a non-finite pose."""
    values, names = array_from_pointcloud(msg)
    try:
        xyz = values[:, [names.index("x"), names.index("y"), names.index("z")]].astype(float)
    except ValueError:
        raise UnusableMessage(f"point cloud in frame {msg.frame_id!r} lacks x/y/z fields (has {names})") from None
    finite = np.isfinite(xyz).all(axis=1)
    if len(xyz) and not finite.any():
        raise UnusableMessage(f"none of its {len(xyz)} points is finite")
    xyz = xyz[finite]
    if msg.HasField("pose"):
        xyz = transform_points(pose_from_msg(msg.pose), xyz)
    return xyz, int((~finite).sum())


def other_frame(frame: str, track_frame: str) -> str:
    """Why a pose in another frame than the track's is not used."""
    return f"pose in frame {frame!r}, the track's samples are in {track_frame!r}"


def track_problem(verdict: str, time_ns: int, previous_ns: int | None, dropped: int = 1,
                  next_ns: int | None = None) -> str:
    """What a warning says about a pose sample :class:`~vpr_mcap.geometry.track.MonotoneTrack` did not keep."""
    if verdict == REPEAT:
        return "repeats the time of the sample before it"
    assert previous_ns is not None, "a step back has a sample before it"
    back = (previous_ns - time_ns) / 1e9
    text = (f"time steps back {back:.3f} s (the sample before is at {previous_ns} ns): the track is split there, "
            f"the samples up to {previous_ns} ns are dropped")
    return text + (f", no pose between {previous_ns} and {next_ns} ns" if next_ns is not None else "")


def read_stored_pose_track(mcap_path: str | Path, topic: str = TOPIC_INS_POSE,
                           problems: MessageProblems | None = None) -> tuple[PoseTrack, np.ndarray]:
    """A pose topic as stored, read in the order recorded (a cheap pass: poses and static transforms) and made
    strictly increasing (:class:`~vpr_mcap.geometry.track.PoseTrack`: repeated stamps dropped, split at a
    backward step; unusable poses skipped; each reported to ``problems``), and ``T_world_frame`` (4, 4) of
    the frame it is in (``T_world_frame @ track.poses`` compares across drives)."""
    problems = problems if problems is not None else MessageProblems()
    times, poses, frame = [], [], None
    static = StaticTransforms()
    for _topic, t, msg in iter_messages(mcap_path, [topic, TOPIC_TF_STATIC], problems=problems, log_time_order=False):
        with problems.guard(mcap_path, _topic, t):
            expect_type(msg, SCHEMAS[TOPIC_TF_STATIC if _topic == TOPIC_TF_STATIC else TOPIC_INS_POSE])
            if _topic == TOPIC_TF_STATIC:
                static.add(msg)
                continue
            if frame is not None and msg.frame_id != frame:
                raise UnusableMessage(other_frame(msg.frame_id, frame))
            poses.append(pose_from_msg(msg.pose))
            times.append(t)
            frame = msg.frame_id
    if not times:
        raise InputError(mcap_path, f"no usable {topic} messages" if problems.skipped else f"no {topic} messages")
    track = PoseTrack.from_recorded(times, poses)
    for event in track.events:
        after = track.times_ns[np.searchsorted(track.times_ns, event.previous_ns, side="right"):][:1]
        reason = track_problem(event.kind, event.time_ns, event.previous_ns, event.dropped,
                               int(after[0]) if event.kind == STEP_BACK and len(after) else None)
        problems.skip(mcap_path, topic, event.time_ns, reason, count=event.dropped)
    assert frame is not None  # set with the first of ``times``
    return track, static.world_of(frame)


def read_pose_track(mcap_path: str | Path, topic: str = TOPIC_INS_POSE,
                    in_world: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(times_ns (N,), poses (N, 4, 4))`` of a pose topic (:func:`read_stored_pose_track`'s samples):
    ``T_world_vehicle`` by default, so tracks of different drives compare; as stored with ``in_world=False``."""
    track, T_world_frame = read_stored_pose_track(mcap_path, topic)
    return track.times_ns, T_world_frame @ track.poses if in_world else track.poses


def smoothed_track(track: PoseTrack, cfg: SyncConfig) -> PoseTrack:
    """The track the synchroniser uses: ``"rts"`` smooths each segment offline; the other modes keep the
    samples (``"fixed_lag"`` smooths them as they stream)."""
    if cfg.smoothing != "rts":
        return track
    poses = track.poses.copy()
    for part in track.segment_slices():
        poses[part] = smooth_rts(track.times_ns[part], track.poses[part], cfg.smoother)
    return track.with_poses(poses)


def synchroniser_for(mcap_path: str | Path, cfg: SyncConfig, track: PoseTrack | None = None,
                     problems: MessageProblems | None = None) -> FrameSynchroniser:
    """A synchroniser for one drive with its pose track (``track``, as stored, when the caller has read it
    already, else one pass over the pose topic), smoothed first for ``"rts"``."""
    problems = problems if problems is not None else MessageProblems()
    if track is None:
        track, _ = read_stored_pose_track(mcap_path, cfg.pose_topic, problems)
    return FrameSynchroniser(cfg, mcap_path, smoothed_track(track, cfg), problems)


def iter_camera_frames(mcap_path: str | Path, cfg: SyncConfig | None = None,
                       problems: MessageProblems | None = None) -> Iterator[CameraFrame]:
    """Yield every camera frame of a drive in log-time order with pose, calibration and submap."""
    cfg = cfg or SyncConfig()
    problems = problems if problems is not None else MessageProblems()
    sync = synchroniser_for(mcap_path, cfg, problems=problems)
    for topic, t, msg in iter_messages(mcap_path, cfg.topics, problems=problems):
        yield from sync.push(topic, t, msg)
    yield from sync.finish()
