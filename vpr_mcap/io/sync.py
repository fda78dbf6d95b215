"""Synchronised streaming: every camera frame with its INS pose, calibration, extrinsics and LiDAR submap.

One pass over a drive in log-time order. INS poses (optionally smoothed) are interpolated at each LiDAR
scan's and each image's time, in the frame ``/ins/pose`` is in (the drive's local ``map``, or ``world``
in files converted before it existed); scans go into a :class:`~vpr_mcap.geometry.submap.RollingSubmap`; a frame
is released once a scan more than ``submap_radius_m`` ahead of it along the path has arrived (its window
is complete), so the reader holds only one window of scans and frames, not the drive.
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
    TOPIC_CAMERA_INFO,
    TOPIC_IMAGE,
    TOPIC_INS_POSE,
    TOPIC_LMS_FRONT,
    TOPIC_TF_STATIC,
)
from vpr_mcap.errors import InputError
from vpr_mcap.geometry.interpolate import interpolate_poses
from vpr_mcap.geometry.se3 import transform_points
from vpr_mcap.geometry.smoothing import FixedLagSmoother, SmootherConfig, smooth_rts
from vpr_mcap.geometry.submap import PlacedScan, RollingSubmap, place_scan, window_in_frame
from vpr_mcap.io.codecs import (
    array_from_pointcloud,
    decode_image,
    intrinsics_from_calibration,
    pose_from_msg,
    transform_from_msg,
)
from vpr_mcap.io.reader import iter_messages



@dataclass
class SyncConfig:
    """What to read and how to build each frame's submap."""

    submap_radius_m: float = setting(20.0, gt=0)  # scans within this distance along the path, ahead and behind
    # fixed_lag (streaming, 1-2 s behind: halves the submap error in the camera frame, docs/geometry.md)
    # | rts (offline: a pre-pass over /ins/pose) | none (raw INS)
    smoothing: Smoothing = Smoothing.FIXED_LAG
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
    releases the rest with whatever part of their window exists. ``rts_track`` (times, poses) replaces
    each ``/ins/pose`` sample by its smoothed value (offline smoothing).
    """

    def __init__(self, cfg: SyncConfig, source: str | Path = "<stream>", rts_track: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.cfg = cfg
        self.source = source
        self.submap = RollingSubmap(cfg.submap_radius_m)
        self.static = StaticTransforms()
        self.pose_frame: str | None = None  # frame_id of /ins/pose (``map`` for drives converted now)
        self._smoother = FixedLagSmoother(cfg.smoother) if cfg.smoothing == "fixed_lag" else None
        self._rts = dict(zip((int(t) for t in rts_track[0]), rts_track[1])) if rts_track is not None else None
        self._ins_t: deque[int] = deque()
        self._ins_T: deque[np.ndarray] = deque()
        self._ins_arc: deque[float] = deque()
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
        if topic == cfg.tf_static_topic:
            self.static.add(msg)
            return []
        if topic == cfg.calibration_topic:
            calib = intrinsics_from_calibration(msg)
            self._calibration, self._calibration_t = calib, log_time_ns
            for frame in self._frames:
                if frame.time_ns == log_time_ns:
                    frame.calibration = calib
            return []
        if topic == cfg.image_topic:
            self._frames.append(_PendingFrame(log_time_ns, msg, self._calibration))
            return self._advance()
        if topic == cfg.lidar_topic:
            self._scans.append((log_time_ns, _scan_points(msg, self.source), msg.frame_id))
            return self._advance()
        if topic == cfg.pose_topic:
            if self.pose_frame is None:
                self.pose_frame = msg.frame_id
            elif msg.frame_id != self.pose_frame:
                raise InputError(self.source, f"{cfg.pose_topic}: frame {msg.frame_id!r} after {self.pose_frame!r}")
            T = pose_from_msg(msg.pose)
            if self._rts is not None:
                T = self._rts.get(int(log_time_ns), T)
            released = [(log_time_ns, T)] if self._smoother is None else self._smoother.push(log_time_ns, T)
            for t, pose in released:
                self._add_ins(t, pose)
            return self._advance() if released else []
        return []

    def finish(self) -> list[CameraFrame]:
        """End of stream: flush the smoother, place what can be placed, release every held frame."""
        if self._smoother is not None:
            for t, pose in self._smoother.flush():
                self._add_ins(t, pose)
        out = self._advance()
        while self._frames and self._frames[0].T_map_vehicle is not None:
            out.append(self._build(self._frames.popleft()))
        self.dropped_frames += len(self._frames)
        self.dropped_scans += len(self._scans)
        self._frames.clear()
        self._scans.clear()
        return out

    # ------------------------------------------------------------------ internals

    def _add_ins(self, t: int, T: np.ndarray) -> None:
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

    def _pose_at(self, t: int) -> tuple[np.ndarray, float] | None:
        """Interpolated pose and path position at ``t``; None while the INS has not reached ``t``."""
        if not self._ins_t or t > self._ins_t[-1] or t < self._ins_t[0]:
            return None
        times = np.fromiter(self._ins_t, dtype=np.int64, count=len(self._ins_t))
        i = int(np.clip(np.searchsorted(times, t), 1, max(len(times) - 1, 1)))
        lo = max(i - 1, 0)
        pose = interpolate_poses(times[lo : i + 1], np.array([self._ins_T[k] for k in range(lo, i + 1)]), t)[0]
        arcs = [self._ins_arc[k] for k in range(lo, i + 1)]
        return pose, float(np.interp(t, times[lo : i + 1], arcs))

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
            pose, arc = placed
            self.submap.add(arc, place_scan(t, points, pose, self._extrinsic(frame_id)))
        self.peak_points = max(self.peak_points, self.submap.n_points)
        for frame in self._frames:
            if frame.T_map_vehicle is None and (posed := self._pose_at(frame.time_ns)) is not None:
                frame.T_map_vehicle, frame.arc_m = posed
        out = []
        while self._frames:
            head = self._frames[0]
            if self._before_ins(head.time_ns) and head.T_map_vehicle is None:
                self._frames.popleft()
                self.dropped_frames += 1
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


def _scan_points(msg: Any, source: str | Path) -> np.ndarray:
    """(N, 3) x, y, z of a PointCloud in its frame (the message's own pose applied)."""
    values, names = array_from_pointcloud(msg)
    try:
        xyz = values[:, [names.index("x"), names.index("y"), names.index("z")]].astype(float)
    except ValueError:
        raise InputError(source, f"point cloud in frame {msg.frame_id!r} lacks x/y/z fields (has {names})") from None
    return transform_points(pose_from_msg(msg.pose), xyz) if msg.HasField("pose") else xyz


def read_pose_track(mcap_path: str | Path, topic: str = TOPIC_INS_POSE, in_world: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """All ``(times_ns (N,), poses (N, 4, 4))`` of a pose topic (a cheap pass: poses and static transforms):
    ``T_world_vehicle`` by default, so tracks of different drives compare; as stored with ``in_world=False``."""
    times, poses, T_world_frame = read_stored_pose_track(mcap_path, topic)
    return times, T_world_frame @ poses if in_world else poses


def read_stored_pose_track(mcap_path: str | Path, topic: str = TOPIC_INS_POSE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(times_ns (N,), poses as stored (N, 4, 4), T_world_frame (4, 4))`` of a pose topic: both of
    :func:`read_pose_track`'s answers from one pass (the world one is ``T_world_frame @ poses``)."""
    times, poses, frames = [], [], set()
    static = StaticTransforms()
    for _topic, t, msg in iter_messages(mcap_path, [topic, TOPIC_TF_STATIC]):
        if _topic == TOPIC_TF_STATIC:
            static.add(msg)
            continue
        times.append(t)
        poses.append(pose_from_msg(msg.pose))
        frames.add(msg.frame_id)
    if not times:
        raise InputError(mcap_path, f"no {topic} messages")
    if len(frames) > 1:
        raise InputError(mcap_path, f"{topic} changes frame ({', '.join(sorted(frames))})")
    return np.array(times, dtype=np.int64), np.array(poses), static.world_of(frames.pop())


def synchroniser_for(mcap_path: str | Path, cfg: SyncConfig,
                     pose_track: tuple[np.ndarray, np.ndarray] | None = None) -> FrameSynchroniser:
    """A synchroniser for one drive; ``"rts"`` smoothing smooths its pose track first (``pose_track``, as
    stored, when the caller has read it already, else one pass over the pose topic)."""
    rts_track = None
    if cfg.smoothing == "rts":
        times, poses = pose_track if pose_track is not None else read_pose_track(mcap_path, cfg.pose_topic,
                                                                                 in_world=False)
        rts_track = (times, smooth_rts(times, poses, cfg.smoother))
    return FrameSynchroniser(cfg, mcap_path, rts_track)


def iter_camera_frames(mcap_path: str | Path, cfg: SyncConfig | None = None) -> Iterator[CameraFrame]:
    """Yield every camera frame of a drive in log-time order with pose, calibration and submap."""
    cfg = cfg or SyncConfig()
    sync = synchroniser_for(mcap_path, cfg)
    for topic, t, msg in iter_messages(mcap_path, cfg.topics):
        yield from sync.push(topic, t, msg)
    yield from sync.finish()
