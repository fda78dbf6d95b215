"""A pose track as recorded, made safe to interpolate: strictly increasing, split where its clock stepped back.

Real INS logs repeat a stamp or step back in time (a clock correction, a replayed buffer). Interpolating
across such a step would mix poses of two clocks, so the samples are taken in the order they were recorded
(file order, not log-time order, which would interleave the two clocks and hide the step) and:

- a sample at the time of the last kept one is dropped (a repeated stamp);
- a sample earlier than the last kept one is a *backward step*: it and the samples after it up to the last
  kept time are dropped (that time span is already covered, by the clock from before the step), and the
  track is split: the first sample after the step starts a new segment, and no pose is interpolated
  between two segments. An image or scan whose time falls between two segments has no pose.

Pure numpy: :class:`MonotoneTrack` decides sample by sample (the streaming synchroniser uses it live),
:class:`PoseTrack` holds a whole track and answers poses at times.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vpr_mcap.geometry.interpolate import interpolate_poses

KEEP, REPEAT, STEP_BACK, BEHIND = "keep", "repeat", "step_back", "behind"


@dataclass
class MonotoneTrack:
    """Sample-by-sample verdicts: :data:`KEEP` (with the sample's segment), :data:`REPEAT` (the last kept time
    again), :data:`STEP_BACK` (the first sample earlier than the last kept one: the track splits) or
    :data:`BEHIND` (a later sample still at or before the last kept time, after a step)."""

    last_ns: int | None = None
    segment: int = 0
    stepped: bool = False  # a step back was seen and no sample has been kept since

    def push(self, time_ns: int) -> str:
        t = int(time_ns)
        if self.last_ns is None or t > self.last_ns:
            if self.stepped:
                self.segment += 1
                self.stepped = False
            self.last_ns = t
            return KEEP
        if t == self.last_ns and not self.stepped:
            return REPEAT
        if self.stepped:
            return BEHIND
        self.stepped = True
        return STEP_BACK


@dataclass(frozen=True)
class TrackEvent:
    """A place where the recorded track was not strictly increasing: ``kind`` (:data:`REPEAT` or
    :data:`STEP_BACK`), the recorded index and time of its first sample, the last kept time before it, and the
    samples it dropped (a step drops every sample up to the last kept time)."""

    kind: str
    index: int
    time_ns: int
    previous_ns: int
    dropped: int = 1


@dataclass
class PoseTrack:
    """Pose samples at strictly increasing times, in segments (``segments[i]``: the segment of sample i,
    non-decreasing); :meth:`from_recorded` builds one from samples in the order recorded."""

    times_ns: np.ndarray  # (N,) int64, strictly increasing
    poses: np.ndarray  # (N, 4, 4) float64
    segments: np.ndarray  # (N,) int64
    events: list[TrackEvent] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.times_ns = np.asarray(self.times_ns, dtype=np.int64).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4, 4)
        self.segments = np.asarray(self.segments, dtype=np.int64).reshape(-1)
        if not len(self.times_ns) == len(self.poses) == len(self.segments):
            raise ValueError(f"{len(self.times_ns)} times, {len(self.poses)} poses, {len(self.segments)} segments")
        if np.any(np.diff(self.times_ns) <= 0) or np.any(np.diff(self.segments) < 0):
            raise ValueError("track times must increase strictly and segments must not decrease")

    @classmethod
    def from_recorded(cls, times_ns, poses) -> PoseTrack:
        """The track of samples given in the order recorded (module docstring: repeats dropped, steps split)."""
        times = np.asarray(times_ns, dtype=np.int64).reshape(-1)
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        rule = MonotoneTrack()
        keep = np.zeros(len(times), dtype=bool)
        segments = np.zeros(len(times), dtype=np.int64)
        events: list[TrackEvent] = []
        for i, t in enumerate(times.tolist()):
            previous = rule.last_ns
            verdict = rule.push(t)
            if verdict == KEEP:
                keep[i], segments[i] = True, rule.segment
            elif verdict == BEHIND:
                events[-1] = TrackEvent(events[-1].kind, events[-1].index, events[-1].time_ns,
                                        events[-1].previous_ns, events[-1].dropped + 1)
            else:
                assert previous is not None, "a step needs a sample before it"
                events.append(TrackEvent(verdict, i, t, int(previous)))
        return cls(times[keep], poses[keep], segments[keep], events)

    def __len__(self) -> int:
        return len(self.times_ns)

    def gaps(self) -> list[tuple[int, int]]:
        """``(end, start)`` of each split: the last time of a segment and the first of the next (no pose between)."""
        cut = np.flatnonzero(np.diff(self.segments)) + 1
        return [(int(self.times_ns[i - 1]), int(self.times_ns[i])) for i in cut]

    def covers(self, query_ns) -> np.ndarray:
        """(M,) bool: a pose can be interpolated at each time (within the track, not between two segments)."""
        query = np.atleast_1d(np.asarray(query_ns, dtype=np.int64))
        if len(self.times_ns) == 0:
            return np.zeros(len(query), dtype=bool)
        inside = (query >= self.times_ns[0]) & (query <= self.times_ns[-1])
        i = np.clip(np.searchsorted(self.times_ns, query, side="left"), 0, len(self.times_ns) - 1)
        on_sample = self.times_ns[i] == query
        lo = np.maximum(i - 1, 0)
        same = self.segments[lo] == self.segments[i]
        return inside & (on_sample | same)

    def poses_at(self, query_ns) -> tuple[np.ndarray, np.ndarray]:
        """Poses (M, 4, 4) at the query times, NaN where :meth:`covers` is False, and that mask."""
        query = np.atleast_1d(np.asarray(query_ns, dtype=np.int64))
        ok = self.covers(query)
        out = np.full((len(query), 4, 4), np.nan)
        if ok.any():
            out[ok] = interpolate_poses(self.times_ns, self.poses, query[ok])
        return out, ok

    def with_poses(self, poses: np.ndarray) -> PoseTrack:
        """The same samples and segments with other poses (e.g. smoothed, or in another frame)."""
        return PoseTrack(self.times_ns, poses, self.segments, self.events)

    def segment_slices(self) -> list[slice]:
        """The sample ranges of the segments, in order."""
        cut = [0, *(np.flatnonzero(np.diff(self.segments)) + 1).tolist(), len(self.times_ns)]
        return [slice(a, b) for a, b in zip(cut[:-1], cut[1:], strict=True) if b > a]
