"""``annotate``: from one or two drives and a pair list to an annotated MCAP (docs/annotate.md).

1. Tracks: image times + INS positions of each drive; pairs from a file or drawn automatically.
2. Frame pass: each drive read once, each needed frame prepared once (features, boxes, 3-D points; cached).
3. Pair pass: match, filter, matched ICP per stage, features, optional verifier score / probability / decision.
4. Output (atomic): every query-drive message copied unchanged, plus the ``/vpr/*`` channels.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from vpr_mcap import __version__
from vpr_mcap.annotate import draw
from vpr_mcap.annotate.candidates import (
    LabelledPair,
    PairSelectionConfig,
    automatic_pairs,
    pairs_from_list,
    read_track,
)
from vpr_mcap.annotate.features import matched_points, pair_features
from vpr_mcap.annotate.frames import Drive, FramePass, FrameStore, open_drive
from vpr_mcap.contract import (
    METADATA_ANNOTATE,
    METADATA_PROVENANCE,
    TOPIC_DETECTIONS,
    TOPIC_MATCHES,
    TOPIC_PAIR_FEATURES,
    TOPIC_PAIR_IMAGE,
    TOPIC_SUBMAP,
)
from vpr_mcap.errors import InputError
from vpr_mcap.geometry.depth import DepthConfig
from vpr_mcap.io.download import user_cache_dir
from vpr_mcap.io.provenance import provenance_record
from vpr_mcap.io.reader import copy_messages
from vpr_mcap.io.sync import SyncConfig
from vpr_mcap.io.writer import McapWriter
from vpr_mcap.matching import FrameCache, FrameMatchingStage, MatchingConfig
from vpr_mcap.pairs import read_pairs
from vpr_mcap.verifier import assess_pair, load_verifier


# progress(step, done, total): step is "pairs", "frames <drive>", "pairs matched" or "copy"
Progress = Callable[[str, int, int | None], None]


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/vpr-mcap/frames`` (default ``~/.cache/vpr-mcap/frames``)."""
    return user_cache_dir("frames")


@dataclass
class AnnotateConfig:
    """Everything that shapes an annotate run (recorded in the output's metadata)."""

    matching: MatchingConfig = field(default_factory=MatchingConfig)
    pairs: PairSelectionConfig = field(default_factory=PairSelectionConfig)
    sync: SyncConfig = field(default_factory=SyncConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)
    cache_dir: Path | None = None  # None: default_cache_dir(); the in-memory cache is FrameCache(None)
    submap_max_points: int = 20000  # /vpr/submap thinned to this many points per annotated frame (0: none)
    pair_images: bool = True  # write /vpr/pair_image
    frame_lru_size: int = 64  # frames held at once in the pair pass (disk cache; the in-memory cache holds all)


@dataclass
class AnnotateReport:
    """What a run did: pair counts, per-frame work actually done, cache use, wall time per step."""

    output: Path
    n_pairs: int
    n_positive: int
    n_negative: int
    n_frames: int  # distinct frames the pairs need
    extractions: int  # feature extractions computed (cache misses)
    depth_lookups: int
    cache_hits: int
    cache_misses: int
    seconds: dict[str, float] = field(default_factory=dict)
    method: str = ""
    frame_loads: int = 0  # frames loaded back from the disk cache in the pair pass (LRU misses)

    @property
    def pairs_per_s(self) -> float:
        return self.n_pairs / max(self.seconds.get("pairs", 0.0), 1e-9)


def select_pairs(query_path: Path, reference_path: Path, same_drive: bool, pairs_file: Path | None,
                 cfg: PairSelectionConfig, image_topic: str, pose_topic: str) -> list[LabelledPair]:
    """The run's pairs, resolved to image timestamps and labelled."""
    query = read_track(query_path, image_topic, pose_topic)
    reference = query if same_drive else read_track(reference_path, image_topic, pose_topic)
    if pairs_file is not None:
        return pairs_from_list(read_pairs(pairs_file), query, reference, cfg, Path(pairs_file))
    pairs = automatic_pairs(query, reference, cfg, same_drive)
    if not pairs:
        raise InputError(query_path, f"no automatic pairs: no frames within {cfg.positive_radius_m} m or beyond "
                                     f"{cfg.negative_radius_m} m of each other (change the radii or give --pairs)")
    return pairs


def _config_record(cfg: AnnotateConfig, query: Path, reference: Path, pairs_file: Path | None, model: Path | None,
                   method: str, n_pairs: int) -> dict[str, str]:
    def flat(obj) -> str:
        return json.dumps(dataclasses.asdict(obj), sort_keys=True, default=str)

    return {"query": str(query), "reference": str(reference), "pairs_file": str(pairs_file or ""),
            "pairs": "file" if pairs_file else "automatic", "n_pairs": str(n_pairs), "model": str(model or ""),
            "matcher": method, "matching": flat(cfg.matching), "pair_selection": flat(cfg.pairs),
            "sync": flat(cfg.sync), "depth": flat(cfg.depth), "cache_dir": str(cfg.cache_dir or "")}


def _frame_pass(frames: FramePass, pairs: list[LabelledPair], query_drive: Drive, reference_drive: Drive,
                same_drive: bool, cfg: AnnotateConfig, writer: McapWriter, tick: Progress) -> FrameStore:
    """Prepare every needed frame once (writing the query frames' detections and submaps) into a store."""
    store = FrameStore(frames, cfg.frame_lru_size, with_image=cfg.pair_images)
    query_times = {p.query_timestamp for p in pairs}
    needs = [(query_drive, query_times | ({p.reference_timestamp for p in pairs} if same_drive else set()))]
    if not same_drive:
        needs.append((reference_drive, {p.reference_timestamp for p in pairs}))
    for drive, times in needs:
        step = f"frames {drive.name}"
        tick(step, 0, len(times))
        for frame, raw in frames.run(drive, times, lambda d, n, s=step: tick(s, d, n)):
            store.add(frame)
            if drive is query_drive and frame.timestamp_ns in query_times:
                writer.write(TOPIC_DETECTIONS, draw.detections_annotation(frame), frame.timestamp_ns)
                if cfg.submap_max_points:
                    cloud = draw.submap_cloud(raw.submap_camera, frame.timestamp_ns, raw.camera_frame_id,
                                              cfg.submap_max_points)
                    writer.write(TOPIC_SUBMAP, cloud, frame.timestamp_ns)
    return store


def annotate(query_path: str | Path, output: str | Path, reference_path: str | Path | None = None,
             pairs_file: str | Path | None = None, model_path: str | Path | None = None,
             config: AnnotateConfig | None = None, progress: Progress | None = None,
             stage: FrameMatchingStage | None = None) -> AnnotateReport:
    """Annotate ``query_path`` against ``reference_path`` (default: itself, revisits) into ``output``."""
    cfg = config or AnnotateConfig()
    tick = progress or (lambda *_: None)
    query_path, output = Path(query_path), Path(output)
    reference_path = Path(reference_path) if reference_path is not None else query_path
    for p in (query_path, reference_path):
        if not p.is_file():
            raise InputError(p, "no such MCAP file")
    if output.resolve() in (query_path.resolve(), reference_path.resolve()):
        raise InputError(output, "output would overwrite an input file")
    same_drive = query_path.resolve() == reference_path.resolve()
    model = load_verifier(model_path) if model_path is not None else None
    seconds: dict[str, float] = {}

    t0 = time.perf_counter()
    tick("pairs", 0, None)
    pairs = select_pairs(query_path, reference_path, same_drive, Path(pairs_file) if pairs_file else None,
                         cfg.pairs, cfg.sync.image_topic, cfg.sync.pose_topic)
    seconds["select"] = time.perf_counter() - t0
    tick("pairs", len(pairs), len(pairs))

    if stage is None:
        cache_dir = cfg.cache_dir if cfg.cache_dir is not None else default_cache_dir()
        try:
            stage = FrameMatchingStage(cfg.matching, FrameCache(cache_dir))
        except ValueError as exc:  # unknown matcher or detector name, bad options
            raise InputError("--matcher", str(exc)) from None
    method = stage.method.name
    if model is not None and not model.method.startswith(method):
        raise InputError(model_path, f"model is for method {model.method!r}, this run's matcher is {method!r}")
    frames = FramePass(stage, cfg.sync, cfg.depth)
    query_drive, reference_drive = open_drive(query_path), open_drive(reference_path)

    with McapWriter(output) as writer:
        t0 = time.perf_counter()
        store = _frame_pass(frames, pairs, query_drive, reference_drive, same_drive, cfg, writer, tick)
        seconds["frames"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        tick("pairs matched", 0, len(pairs))
        # grouped by query frame (stable, so equal-time messages keep the pair-list order) for LRU hits
        order = sorted(range(len(pairs)), key=lambda i: pairs[i].query_timestamp)
        features: list = [None] * len(pairs)
        for done, i in enumerate(order, start=1):
            pair = pairs[i]
            q = store.get(query_drive.drive_id, pair.query_timestamp)
            r = store.get(reference_drive.drive_id, pair.reference_timestamp)
            match = stage.match_frames(q.result, r.result)
            msg = pair_features(q, r, match, method, pair.label, pair.distance_m, pair_index=i)
            if model is not None:
                try:
                    msg.score, msg.probability, msg.accepted = assess_pair(model, msg)
                except (KeyError, ValueError, InputError) as exc:
                    raise InputError(model_path, f"cannot score with this model: {exc}") from None
                msg.scored_method = model.method
            fates = draw.match_fates(match, matched_points(q, r, match)[2])  # the depth test ICP used
            writer.write(TOPIC_MATCHES, draw.matches_annotation(q, match, fates), q.timestamp_ns)
            if cfg.pair_images:
                caption = (f"{pair.distance_m:.1f} m  label {pair.label}  kept {msg.n_matches}/{len(match.matches)}"
                           + ("" if math.isnan(msg.score) else f"  score {msg.score:.2f}")
                           + ("" if math.isnan(msg.probability) else f"  p {msg.probability:.2f}")
                           + {1: "  accepted", 0: "  rejected"}.get(msg.accepted, ""))
                writer.write(TOPIC_PAIR_IMAGE, draw.pair_image(q, r, match, fates, caption), q.timestamp_ns)
            features[i] = msg
            del q, r
            tick("pairs matched", done, len(pairs))
        for pair, msg in zip(pairs, features):  # small messages, written in pair-list order (export rows)
            writer.write(TOPIC_PAIR_FEATURES, msg, pair.query_timestamp)
        seconds["pairs"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        tick("copy", 0, None)
        copy_messages(query_path, writer)
        writer.add_metadata(METADATA_ANNOTATE, _config_record(cfg, query_path, reference_path,
                                                          Path(pairs_file) if pairs_file else None,
                                                          Path(model_path) if model_path else None, method, len(pairs)))
        writer.add_metadata(METADATA_PROVENANCE, provenance_record({
            "query": (query_path, True), "reference": (reference_path, True),
            "pairs_file": (Path(pairs_file) if pairs_file else None, False),
            "model": (Path(model_path) if model_path else None, False)}, __version__))
        seconds["copy"] = time.perf_counter() - t0
        tick("copy", 1, 1)

    labels = [p.label for p in pairs]
    return AnnotateReport(
        output=output, n_pairs=len(pairs), n_positive=labels.count(1), n_negative=labels.count(0),
        n_frames=len(store), extractions=stage.extractions, depth_lookups=frames.depth_lookups,
        cache_hits=stage.cache.stats.hits, cache_misses=stage.cache.stats.misses, seconds=seconds, method=method,
        frame_loads=store.loads,
    )
