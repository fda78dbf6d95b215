"""Which frames to compare: pairs from a file, or automatic candidates from the INS poses, labelled by distance.

A drive's *track* is its image timestamps (from the file's message indexes: no image is read) with the INS
pose interpolated at each (one pass over the pose topic, kept for the smoothing of the frame pass). Automatic pairs are drawn per query frame: the nearest reference frame within the
positive radius (a positive), the nearest frames just beyond the negative radius (hard negatives: the
same street, a few metres too far) and random frames beyond it (easy negatives). Pairs between the radii
are never drawn, so every automatic pair has a label. Everything is seeded, so a rerun draws the same.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vpr_mcap.config import ConfigError, check, setting
from vpr_mcap.contract import TOPIC_IMAGE, TOPIC_INS_POSE
from vpr_mcap.errors import InputError
from vpr_mcap.geometry.interpolate import interpolate_poses
from vpr_mcap.io.index import topic_log_times
from vpr_mcap.io.sync import read_stored_pose_track
from vpr_mcap.pairs import Pair


@dataclass
class PairSelectionConfig:
    """Radii (metres, INS distance between the vehicle positions) and how many pairs per query frame."""

    positive_radius_m: float = setting(5.0, ge=0)  # label 1 when the INS positions are at most this far apart
    negative_radius_m: float = setting(20.0, ge=0)  # label 0 when at least this far; pairs in between are dropped
    positives: int = setting(1, ge=0)  # nearest reference frames within the positive radius, per query frame
    hard_negatives: int = setting(1, ge=0)  # nearest reference frames beyond the negative radius
    random_negatives: int = setting(1, ge=0)  # random reference frames beyond the negative radius
    min_gap_s: float = setting(30.0, ge=0)  # within one drive: reference frames at least this long before/after
    query_stride: int = setting(1, ge=1)  # use every n-th image of the query drive as a query frame
    max_pairs: int | None = setting(None, ge=1)  # keep a seeded random subset of at most this many pairs
    seed: int = setting(0, ge=0)
    timestamp_tolerance_ns: int = setting(1_000_000, ge=0)  # a pair-file timestamp maps to the nearest image within

    def __post_init__(self) -> None:
        check(self)
        if self.negative_radius_m < self.positive_radius_m:
            raise ConfigError("negative_radius_m", f"must be at least positive_radius_m ({self.positive_radius_m}), "
                                                   f"not {self.negative_radius_m}")


@dataclass
class Track:
    """Image timestamps (N,) ns of a drive and the vehicle position (N, 3) in ``world`` at each; the pose
    track they come from (INS times, 4x4 poses as stored, for the smoothing), when read from a drive."""

    path: Path
    times_ns: np.ndarray
    positions: np.ndarray
    poses: tuple[np.ndarray, np.ndarray] | None = None

    def index_of(self, t_ns: int) -> int:
        return int(np.searchsorted(self.times_ns, t_ns))


@dataclass(frozen=True)
class LabelledPair:
    """A pair resolved to image timestamps of the two drives, with its INS distance and label (-1 unknown)."""

    query_timestamp: int
    reference_timestamp: int
    label: int
    distance_m: float


def read_track(path: str | Path, image_topic: str = TOPIC_IMAGE, pose_topic: str = TOPIC_INS_POSE) -> Track:
    """Image times of ``path`` and INS positions interpolated there (images outside the INS span are left out)."""
    path = Path(path)
    times = topic_log_times(path, image_topic)
    if len(times) == 0:
        raise InputError(path, f"no {image_topic} messages")
    ins_t, stored, T_world_frame = read_stored_pose_track(path, pose_topic)
    ins_T = T_world_frame @ stored
    times = np.unique(times[(times >= ins_t[0]) & (times <= ins_t[-1])])
    if len(times) == 0:
        raise InputError(path, f"no {image_topic} message lies within the {pose_topic} time span")
    poses = interpolate_poses(ins_t, ins_T, times)
    return Track(path, times, poses[:, :3, 3].copy(), (ins_t, stored))


def label_for(distance_m: float, cfg: PairSelectionConfig) -> int:
    """1 within the positive radius, 0 beyond the negative radius, -1 in between (or unknown)."""
    if not np.isfinite(distance_m):
        return -1
    if distance_m <= cfg.positive_radius_m:
        return 1
    if distance_m >= cfg.negative_radius_m:
        return 0
    return -1


def automatic_pairs(query: Track, reference: Track, cfg: PairSelectionConfig, same_drive: bool) -> list[LabelledPair]:
    """Positives, hard and random negatives for every ``query_stride``-th query frame (seeded)."""
    rng = np.random.default_rng(cfg.seed)
    pairs: list[LabelledPair] = []
    for qi in range(0, len(query.times_ns), max(cfg.query_stride, 1)):
        dist = np.linalg.norm(reference.positions - query.positions[qi], axis=1)
        allowed = np.ones(len(dist), dtype=bool)
        if same_drive:  # revisits only: not the frames just before or after the query
            allowed = np.abs(reference.times_ns - query.times_ns[qi]) >= cfg.min_gap_s * 1e9
        near = np.flatnonzero(allowed & (dist <= cfg.positive_radius_m))
        far = np.flatnonzero(allowed & (dist >= cfg.negative_radius_m))
        chosen = list(near[np.argsort(dist[near], kind="stable")][: cfg.positives])
        hard = far[np.argsort(dist[far], kind="stable")][: cfg.hard_negatives]
        chosen += list(hard)
        rest = np.setdiff1d(far, hard)
        if len(rest) and cfg.random_negatives:
            chosen += list(rng.choice(rest, size=min(cfg.random_negatives, len(rest)), replace=False))
        for ri in chosen:
            d = float(dist[ri])
            pairs.append(LabelledPair(int(query.times_ns[qi]), int(reference.times_ns[ri]), label_for(d, cfg), d))
    return limit_pairs(pairs, cfg)


def limit_pairs(pairs: list[LabelledPair], cfg: PairSelectionConfig) -> list[LabelledPair]:
    """At most ``max_pairs`` pairs: a seeded random subset, in the original order."""
    if cfg.max_pairs is None or len(pairs) <= cfg.max_pairs:
        return pairs
    keep = np.sort(np.random.default_rng([cfg.seed, 1]).choice(len(pairs), size=cfg.max_pairs, replace=False))
    return [pairs[i] for i in keep]


def resolve_timestamp(track: Track, t_ns: int, tolerance_ns: int, pairs_file: Path, line: int, role: str) -> int:
    """The image timestamp of ``track`` equal to ``t_ns`` or nearest within the tolerance; else an InputError."""
    times = track.times_ns
    i = int(np.clip(np.searchsorted(times, t_ns), 1, max(len(times) - 1, 1)))
    nearest = min((int(times[k]) for k in {i - 1, i} if 0 <= k < len(times)), key=lambda t: abs(t - t_ns))
    if abs(nearest - t_ns) > tolerance_ns:
        raise InputError(pairs_file, f"{role} timestamp {t_ns} ns is no image of {track.path.name} "
                                     f"(nearest {nearest} ns, {abs(nearest - t_ns) / 1e6:.3f} ms away; "
                                     f"tolerance {tolerance_ns / 1e6:g} ms)", line=line)
    return nearest


def pairs_from_list(pairs: Sequence[Pair], query: Track, reference: Track, cfg: PairSelectionConfig,
                    pairs_file: Path) -> list[LabelledPair]:
    """Map a pair list onto image timestamps; its label wins, else the INS distance gives one."""
    out = []
    for p in pairs:
        tq = resolve_timestamp(query, p.query_timestamp, cfg.timestamp_tolerance_ns, pairs_file, p.line, "query")
        tr = resolve_timestamp(reference, p.reference_timestamp, cfg.timestamp_tolerance_ns, pairs_file, p.line, "reference")
        d = float(np.linalg.norm(query.positions[query.index_of(tq)] - reference.positions[reference.index_of(tr)]))
        out.append(LabelledPair(tq, tr, p.label if p.label is not None else label_for(d, cfg), d))
    if not out:
        raise InputError(pairs_file, "pair list is empty")
    return limit_pairs(out, cfg)
