"""Which frames to compare: pairs from a file, or automatic candidates from the INS poses, labelled by distance.

A drive's *track* is its image timestamps (from the file's message indexes: no image is read) with the vehicle
pose interpolated at each (one pass over the topics the poses come from, kept for the frame pass's smoothing;
:mod:`vpr_mcap.io.poses`). Positions are in the world frame the drives compare in (``world``, ``utm``, ``earth``);
two drives in different world frames have no automatic pairs.
Automatic pairs are drawn per query frame: the nearest reference frame within the
positive radius (a positive), the nearest frames just beyond the negative radius (hard negatives: the
same street, a few metres too far) and random frames beyond it (easy negatives). Pairs between the radii
are never drawn, so every automatic pair has a label; nor are frames within the positive radius that face
another way (a drive back along the same street in the other lane: the camera sees other things). Within
one drive (loop closures) only frames at least ``min_gap_s`` apart are paired. Everything is seeded, so a
rerun draws the same. When nothing can be drawn, :func:`why_no_pairs` says why and which option changes it.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vpr_mcap.config import ConfigError, check, setting
from vpr_mcap.errors import InputError
from vpr_mcap.io.poses import DrivePoses
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.sources.roles import Role
from vpr_mcap.io.sources.source import LogSource, open_source
from vpr_mcap.io.sync import SyncConfig, read_pose_track
from vpr_mcap.pairs import Pair
from vpr_mcap.text import count

log = logging.getLogger(__name__)


@dataclass
class PairSelectionConfig:
    """Radii (metres, INS distance between the vehicle positions) and how many pairs per query frame."""

    positive_radius_m: float = setting(5.0, ge=0, help="label 1 at most this INS distance, m")
    # pairs between the two radii are dropped
    negative_radius_m: float = setting(20.0, ge=0, help="label 0 at least this INS distance, m")
    positives: int = setting(1, ge=0, le=1000)  # nearest reference frames within the positive radius, per query frame
    hard_negatives: int = setting(1, ge=0, le=1000)  # nearest reference frames beyond the negative radius
    random_negatives: int = setting(1, ge=0, le=1000)  # random reference frames beyond the negative radius
    min_gap_s: float = setting(30.0, ge=0, help="within one drive: pair only frames at least this many seconds apart "
                                                 "(revisits, not the frames just before or after), s")
    max_heading_change_deg: float = setting(90.0, ge=0, le=180, help="a positive faces at most this far from its "
                                                                     "query (the angle between the two poses), deg")
    query_stride: int = setting(1, ge=1)  # use every n-th image of the query drive as a query frame
    max_pairs: int | None = setting(None, ge=1, help="keep a seeded random subset of this many pairs")
    seed: int = setting(0, ge=0, help="seed of the automatic pair draw")  # and of the max_pairs subset
    timestamp_tolerance_ns: int = setting(1_000_000, ge=0)  # a pair-file timestamp maps to the nearest image within

    def __post_init__(self) -> None:
        check(self)
        if self.negative_radius_m < self.positive_radius_m:
            raise ConfigError("negative_radius_m", f"must be at least positive_radius_m ({self.positive_radius_m}), "
                                                   f"not {self.negative_radius_m}")


@dataclass
class Track:
    """Image timestamps (N,) ns of a drive and the vehicle position (N, 3) in its world frame at each (NaN for an
    image where the pose track is split: it has no pose); the poses they come from (as stored, for the
    synchroniser and its smoothing), when read from a drive; the orientation (N, 3, 3) at each image, when
    known (then a positive faces its query within ``max_heading_change_deg``)."""

    path: Path
    times_ns: np.ndarray
    positions: np.ndarray
    poses: DrivePoses | None = None
    rotations: np.ndarray | None = None

    @property
    def world(self) -> str:
        """The frame the positions are in (drives compare only in the same one)."""
        return self.poses.world if self.poses is not None else "world"

    def angles_deg(self, rotation: np.ndarray) -> np.ndarray:
        """(N,) the angle of the rotation between ``rotation`` and each image's orientation, deg (0 where the
        orientation is unknown)."""
        if self.rotations is None:
            return np.zeros(len(self.times_ns))
        cos = (np.einsum("ij,nij->n", rotation, self.rotations) - 1) / 2  # trace(R^T R_n) = 1 + 2 cos(angle)
        return np.degrees(np.arccos(np.clip(np.nan_to_num(cos, nan=1.0), -1.0, 1.0)))

    def has_pose(self, t_ns: int) -> bool:
        return bool(np.isfinite(self.positions[self.index_of(t_ns)]).all())

    def index_of(self, t_ns: int) -> int:
        return int(np.searchsorted(self.times_ns, t_ns))


@dataclass(frozen=True)
class LabelledPair:
    """A pair resolved to image timestamps of the two drives, with its INS distance and label (-1 unknown)."""

    query_timestamp: int
    reference_timestamp: int
    label: int
    distance_m: float


def read_track(drive: str | Path | LogSource, sync: SyncConfig | None = None,
               problems: MessageProblems | None = None) -> Track:
    """Image times of ``drive`` and vehicle positions interpolated there (images outside the track's span are left
    out; those where the track is split have NaN positions). Pose samples that cannot be used go to ``problems``."""
    source = drive if isinstance(drive, LogSource) else open_source(drive)
    image_topic = source.roles.topic(Role.IMAGE)
    if image_topic is None:
        raise InputError(source.path, "no camera image topic (topics: " + (", ".join(source.topics) or "none") + ")")
    times = source.log_times(image_topic)
    if len(times) == 0:
        raise InputError(source.path, f"no {image_topic} messages")
    poses = read_pose_track(source, sync, problems)
    track = poses.track
    times = np.unique(times[(times >= track.times_ns[0]) & (times <= track.times_ns[-1])])
    if len(times) == 0:
        raise InputError(source.path, f"no {image_topic} message lies within the time span of {poses.how}")
    at, _ = track.with_poses(poses.T_world_frame @ track.poses).poses_at(times)
    rotations = at[:, :3, :3].copy() if poses.oriented else None  # fixes alone: positions, no heading
    return Track(source.path, times, at[:, :3, 3].copy(), poses, rotations)


def label_for(distance_m: float, cfg: PairSelectionConfig) -> int:
    """1 within the positive radius, 0 beyond the negative radius, -1 in between (or unknown)."""
    if not np.isfinite(distance_m):
        return -1
    if distance_m <= cfg.positive_radius_m:
        return 1
    if distance_m >= cfg.negative_radius_m:
        return 0
    return -1


def _candidates(query: Track, reference: Track, qi: int, cfg: PairSelectionConfig,
                same_drive: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For query frame ``qi``: the INS distance to every reference frame, which may be paired at all (within one
    drive: at least ``min_gap_s`` apart) and which may be a positive (facing the query's way)."""
    dist = np.linalg.norm(reference.positions - query.positions[qi], axis=1)
    allowed = np.ones(len(dist), dtype=bool)
    if same_drive:  # revisits only: not the frames just before or after the query
        allowed = np.abs(reference.times_ns - query.times_ns[qi]) >= cfg.min_gap_s * 1e9
    facing = np.ones(len(dist), dtype=bool)
    if query.rotations is not None:
        facing = reference.angles_deg(query.rotations[qi]) <= cfg.max_heading_change_deg
    return dist, allowed, facing


def automatic_pairs(query: Track, reference: Track, cfg: PairSelectionConfig, same_drive: bool) -> list[LabelledPair]:
    """Positives, hard and random negatives for every ``query_stride``-th query frame (seeded)."""
    rng = np.random.default_rng(cfg.seed)
    pairs: list[LabelledPair] = []
    for qi in range(0, len(query.times_ns), max(cfg.query_stride, 1)):
        dist, allowed, facing = _candidates(query, reference, qi, cfg, same_drive)
        near = np.flatnonzero(allowed & facing & (dist <= cfg.positive_radius_m))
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


def why_no_pairs(query: Track, reference: Track, cfg: PairSelectionConfig, same_drive: bool) -> str:
    """Why :func:`automatic_pairs` draws no pair for these drives, naming the option that changes it."""
    radii = (f"none within {cfg.positive_radius_m:g} m (--positive-radius) or beyond {cfg.negative_radius_m:g} m "
             f"(--negative-radius)")
    if cfg.positives == cfg.hard_negatives == cfg.random_negatives == 0:
        return "positives, hard_negatives and random_negatives are all 0 (pairs section of --config)"
    nearest, farthest, nearest_any, n_allowed, turned = np.inf, -np.inf, np.inf, 0, 0
    for qi in range(0, len(query.times_ns), max(cfg.query_stride, 1)):
        dist, allowed, facing = _candidates(query, reference, qi, cfg, same_drive)
        usable = allowed & np.isfinite(dist)
        n_allowed += int(usable.sum())
        if usable.any():
            nearest, farthest = min(nearest, dist[usable].min()), max(farthest, dist[usable].max())
            turned += int((usable & ~facing & (dist <= cfg.positive_radius_m)).sum())
        if same_drive and np.isfinite(dist).any():  # excluding the query itself
            others = np.isfinite(dist) & (reference.times_ns != query.times_ns[qi])
            nearest_any = min(nearest_any, dist[others].min()) if others.any() else nearest_any
    if not np.isfinite(query.positions).all(axis=1).any() or not np.isfinite(reference.positions).all(axis=1).any():
        return "no image has an INS pose (the pose track is split at every one of them)"
    if same_drive:
        span_s = (int(query.times_ns[-1]) - int(query.times_ns[0])) / 1e9
        if n_allowed == 0:
            return (f"the drive's images span only {span_s:.1f} s, and within one drive frames are paired only "
                    f"{cfg.min_gap_s:g} s or more apart (--min-gap: revisits, not the frames just before or after); "
                    f"every candidate is within that gap")
        gap = f"the frames at least {cfg.min_gap_s:g} s apart (--min-gap) are {nearest:.1f} m to {farthest:.1f} m apart"
        extra = (f"; frames closer in time come within {nearest_any:.1f} m, a smaller --min-gap pairs them"
                 if nearest_any <= cfg.positive_radius_m < nearest else "")
    else:
        gap, extra = f"the query and reference frames are {nearest:.1f} m to {farthest:.1f} m apart", ""
    if turned:
        extra += (f"; {count(turned, 'frame pair')} within {cfg.positive_radius_m:g} m face more than "
                  f"{cfg.max_heading_change_deg:g} deg apart (pairs.max_heading_change_deg)")
    return f"{gap}: {radii}{extra}"


def limit_pairs(pairs: list, cfg: PairSelectionConfig) -> list:
    """At most ``max_pairs`` pairs: a seeded random subset, in the original order."""
    if cfg.max_pairs is None or len(pairs) <= cfg.max_pairs:
        return pairs
    keep = np.sort(np.random.default_rng([cfg.seed, 1]).choice(len(pairs), size=cfg.max_pairs, replace=False))
    return [pairs[i] for i in keep]


# how a timestamp off by a unit shows: (factor it was multiplied by to be right, what the values then are)
_UNIT_HINTS = ((1_000, "microseconds"), (1_000_000, "milliseconds"), (1_000_000_000, "seconds"))


def _within(track: Track, t_ns: int, tolerance_ns: int) -> bool:
    times = track.times_ns
    i = int(np.clip(np.searchsorted(times, t_ns), 0, len(times) - 1))
    return any(abs(int(times[k]) - t_ns) <= tolerance_ns for k in {max(i - 1, 0), i})


def _unit_hint(track: Track, t_ns: int, tolerance_ns: int, listed_unit: str, other: Track | None) -> str:
    """Why a timestamp is no image: it would be one in another unit, or of the other drive; else ``""``."""
    for factor, unit in _UNIT_HINTS:
        if _within(track, t_ns * factor, tolerance_ns * factor):
            return (f"; times {factor:,} it is one: the list's values look like {unit}, where {listed_unit} are "
                    f"expected (multiply them by {factor:,})")
        if t_ns % factor == 0 and _within(track, t_ns // factor, tolerance_ns):
            return (f"; divided by {factor:,} it is one: the list's values look {factor:,} times too large for "
                    f"{listed_unit} (divide them by {factor:,})")
    if other is not None and other.path != track.path and _within(other, t_ns, tolerance_ns):
        return f"; it is an image of {other.path.name}: are the query and reference columns swapped?"
    return ""


def resolve_timestamp(track: Track, t_ns: int, tolerance_ns: int, pairs_file: Path, line: int, role: str,
                      listed_unit: str = "nanoseconds", other: Track | None = None) -> int:
    """The image timestamp of ``track`` equal to ``t_ns`` or nearest within the tolerance; else an InputError
    saying how far the nearest is and, when the value is one in another unit (or of the ``other`` drive), so."""
    times = track.times_ns
    i = int(np.clip(np.searchsorted(times, t_ns), 1, max(len(times) - 1, 1)))
    nearest = min((int(times[k]) for k in {i - 1, i} if 0 <= k < len(times)), key=lambda t: abs(t - t_ns))
    if abs(nearest - t_ns) > tolerance_ns:
        raise InputError(pairs_file, f"{role} timestamp {t_ns} ns is no image of {track.path.name} "
                                     f"(nearest {nearest} ns, {abs(nearest - t_ns) / 1e6:.3f} ms away; "
                                     f"tolerance {tolerance_ns / 1e6:g} ms)"
                                     + _unit_hint(track, t_ns, tolerance_ns, listed_unit, other), line=line)
    return nearest


@dataclass
class ResolvedList:
    """A pair list on the drives' images: the pairs in list order (index = place in it), and those that will
    not be annotated, by index, with why (a frame without a pose, a pair listed before)."""

    pairs: list[LabelledPair]
    skipped: dict[int, str]

    def limited(self, cfg: PairSelectionConfig) -> ResolvedList:
        """At most ``cfg.max_pairs`` pairs (:func:`limit_pairs`' seeded subset), indexes renumbered."""
        keep = limit_pairs(list(range(len(self.pairs))), cfg)
        return ResolvedList([self.pairs[i] for i in keep],
                            {k: self.skipped[i] for k, i in enumerate(keep) if i in self.skipped})


def pairs_from_list(pairs: Sequence[Pair], query: Track, reference: Track, cfg: PairSelectionConfig,
                    pairs_file: Path) -> list[LabelledPair]:
    """Map a pair list onto image timestamps; its label wins, else the INS distance gives one."""
    return resolve_list(pairs, query, reference, cfg, pairs_file).pairs


def resolve_list(pairs: Sequence[Pair], query: Track, reference: Track, cfg: PairSelectionConfig,
                 pairs_file: Path) -> ResolvedList:
    """Map a pair list onto image timestamps (its label wins, else the INS distance gives one). A pair listed
    twice (the same two images) is annotated once; listed with labels 1 and 0 it is refused, naming both
    lines. A pair whose image lies where the pose track is split has no distance and is skipped. Drives placed in
    different world frames have no distance between them (NaN): the list's labels must say."""
    comparable = query.world == reference.world
    out: list[LabelledPair] = []
    skipped: dict[int, str] = {}
    first: dict[tuple[int, int], tuple[int, int, int | None]] = {}  # images -> (index, line, label) first listed
    repeats: list[tuple[int, int]] = []  # (line, the line it repeats)
    for p in pairs:
        unit = "microseconds (EE5346 image names)" if p.query_folder is not None else "nanoseconds"
        tq = resolve_timestamp(query, p.query_timestamp, cfg.timestamp_tolerance_ns, pairs_file, p.line, "query",
                               unit, reference)
        tr = resolve_timestamp(reference, p.reference_timestamp, cfg.timestamp_tolerance_ns, pairs_file, p.line,
                               "reference", unit, query)
        d = float(np.linalg.norm(query.positions[query.index_of(tq)] - reference.positions[reference.index_of(tr)]))
        d = d if comparable or not np.isfinite(d) else float("nan")
        index = len(out)
        out.append(LabelledPair(tq, tr, p.label if p.label is not None else label_for(d, cfg), d))
        if (tq, tr) in first:
            j, line, label = first[(tq, tr)]
            if label is not None and p.label is not None and label != p.label:
                raise InputError(pairs_file, f"lines {line} and {p.line} list the same pair (query {tq} ns, reference "
                                             f"{tr} ns) with labels {label} and {p.label}: one of them is wrong",
                                 line=p.line)
            if label is None and p.label is not None:  # the later line says what the first left open
                out[j] = dataclasses.replace(out[j], label=p.label)
                first[(tq, tr)] = (j, line, p.label)
            skipped[index] = "listed twice (annotated once)"
            repeats.append((p.line, line))
            continue
        first[(tq, tr)] = (index, p.line, p.label)
        if not (query.has_pose(tq) and reference.has_pose(tr)):
            role = "query" if not query.has_pose(tq) else "reference"
            skipped[index] = f"{role} image without a pose (the pose track is split there)"
    if not out:
        raise InputError(pairs_file, "pair list is empty")
    if repeats:
        n = len(repeats)
        log.warning(f"{pairs_file}: {n} line{'s' * (n != 1)} list{'s' * (n == 1)} a pair listed before (line "
                    f"{repeats[0][0]} repeats line {repeats[0][1]}); each pair is annotated once")
    return ResolvedList(out, skipped).limited(cfg)
