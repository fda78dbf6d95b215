"""``vpr-mcap demo``: the whole pipeline on a synthetic street, offline, in a few minutes.

Synthesise a day and a night traversal of one street (different seeds, the night one driven 2 m to the
right), convert both, annotate day (query) against night (reference) with automatic pairs and the demo's
matcher (SIFT: the quick setting; ``--matcher auto`` for the best one available offline, the full setting),
export, train the linear SVMs and a verifier on our own pipeline's features (``M+verifier``:
calibrated logistic regression on log counts, ICP pose and RMSE, inlier ratio, matched 3-D points and
depth coverage) on the pairs of the first part of the street, and evaluate every method on the pairs of
the rest (held out). The features the paper did not have are also summarised per class.

Loop closures within one drive: a third traversal drives a loop (``synth --loop-m``) and comes back past where
it started; it is annotated against itself (frames at least :data:`LOOP_MIN_GAP_S` apart), its pairs are a
further held-out list (``loop``) of the table, and the verifier trained on day against night scores them
without matching again (:func:`vpr_mcap.score.score_file`): how many revisits it accepted, and whether rightly.

Before any work it says what it will run and about how long that takes on 2 cores of an AVX2 CPU
(:func:`expected_seconds`, from measured costs); the progress lines give the time left of each step.

What the INS smoothing changes: a second annotate run with raw INS (``smoothing="none"``) reuses the
first run's matches (they depend on the images only), so only the 3-D points and ICP differ; its full
variant is evaluated beside the others as ``<matcher>+icp+yolo+ransac@raw-ins``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute

from vpr_mcap.annotate import AnnotateConfig, AnnotateReport, PairSelectionConfig, annotate
from vpr_mcap.annotate.config import ExecutorConfig
from vpr_mcap.annotate.executor_choice import make_executor
from vpr_mcap.choices import Smoothing, VerifierKind
from vpr_mcap.config import check, setting
from vpr_mcap.contract import STAGE_METHOD_SUFFIX, TOPIC_PAIR_IMAGE
from vpr_mcap.errors import InputError
from vpr_mcap.io.atomic import atomic_path
from vpr_mcap.io.codecs import decode_image
from vpr_mcap.io.plugins import ConvertConfig, convert
from vpr_mcap.io.reader import iter_messages
from vpr_mcap.io.sync import SyncConfig
from vpr_mcap.io.synthesizers import synthesizer, synthetic_check, synthetic_config
from vpr_mcap.learn.evaluate import Evaluation, write_report
from vpr_mcap.learn.export import ExportConfig, export_table
from vpr_mcap.learn.heldout import split_by_place
from vpr_mcap.learn.plots import pr_figure_path
from vpr_mcap.learn.protocol import Split, VerifierSearch, run_protocol
from vpr_mcap.learn.schema import column_as_float, write_table
from vpr_mcap.learn.select import Candidate
from vpr_mcap.learn.train import TrainConfig, select_rows, table_columns
from vpr_mcap.matching import FrameCache, FrameMatchingStage, FrameResult, MatchingConfig, PairMatchResult
from vpr_mcap.matching.pipeline import announce
from vpr_mcap.score import ScoreReport, score_file
from vpr_mcap.text import NOTICE, count
from vpr_mcap.timing import Timer, process_seconds
from vpr_mcap.verifier.columns import ACCEPT
from vpr_mcap.verifier.features import feature_values, parse_feature
from vpr_mcap.view.layout import how_to_open, write_foxglove_layout

pc: Any = pyarrow.compute  # Arrow makes its compute functions at import: pyarrow's stubs name none of them
log = logging.getLogger(__name__)

Progress = Callable[[str, int, int | None], None]
TRAIN_LIST, TEST_LIST, GAP_LIST, LOOP_LIST = "street-start", "street-end", "street-gap", "loop"
QUICK_MATCHER = "sift"  # the quick setting's matcher: OpenCV on any CPU, no network, seconds a drive
LOOP_M = 40.0  # the loop drive's circuit: 40 m out, 40 m back (a lap 91 m, 11.4 s at 8 m/s)
LOOP_MIN_GAP_S = 5.0  # its pairs: frames at least this far apart in time (a revisit, not the frame before)
PAIR_PICTURES = 3  # held-out query frames whose pair images the demo writes as PNG
RAW_INS_SUFFIX = "@raw-ins"  # method suffix of the raw-INS comparison variant

# The demo's verifier: the paper's three numbers, log-scaled, plus what only our pipeline measures.
VERIFIER_FEATURES = ("log1p(n_matches)", "log1p(sum_euler_deg)", "log1p(norm_t_m)", "icp_failed",
                     "n_matches_ransac/n_matches_dynamic", "log1p(icp_rmse_m)", "log1p(n_points_3d)",
                     "depth_coverage_query", "depth_coverage_reference")
# What the feature table shows: (heading, feature spec), on the full variant's held-out rows.
SUMMARY_FEATURES = (("inlier ratio", "n_matches_ransac/n_matches_dynamic"), ("ICP RMSE (m)", "icp_rmse_m"),
                    ("matched 3-D points", "n_points_3d"), ("depth coverage, query", "depth_coverage_query"),
                    ("depth coverage, reference", "depth_coverage_reference"))


@dataclass
class DemoConfig:
    """Size of the demo world and the annotate settings it uses."""

    frames: int = setting(50, ge=8, le=10_000, help="camera frames per synthetic traversal (2 m apart)")
    image_size: tuple[int, int] = setting((320, 240), check=synthetic_check("image_size"),
                                          help="WxH of the synthetic camera")
    # annotate's method, RANSAC, device, precision; the quick setting's matcher (matcher "auto": the full setting)
    matching: MatchingConfig = field(default_factory=lambda: MatchingConfig(matcher=QUICK_MATCHER))
    sync: SyncConfig = field(default_factory=SyncConfig)  # annotate's INS smoothing under the submap
    workers: int = setting(1, ge=1, help="processes running annotate's frame and pair passes, each with its own model "
                                         "and cores/N torch threads (same output)")  # annotate/executors.py
    day_seed: int = setting(1, check=synthetic_check("seed"))
    night_seed: int = setting(2, check=synthetic_check("seed"))
    night_lateral_offset_m: float = 2.0  # a viewpoint change on top of the illumination change
    train_fraction: float = setting(0.5, gt=0, lt=1)  # pairs whose query lies in this first part train the SVMs
    compare_raw_ins: bool = True  # also evaluate the full variant with raw INS (a cheap second pass)
    loop_frames: int = setting(56, ge=0, help="camera frames of the loop drive (0: none), 2 m apart: 56 drive its "
                                              "91 m circuit once and 21 m of it again")
    loop_seed: int = setting(3, check=synthetic_check("seed"))
    # Positives up to 4 m apart, hard negatives from 8 m on the same street: close enough that the views
    # overlap and match counts alone confuse them, which is what the geometric features are for. (With
    # negatives >= 10 m every method scores 100 % on this street and the table says nothing.)
    pairs: PairSelectionConfig = field(default_factory=lambda: PairSelectionConfig(
        positive_radius_m=4.0, negative_radius_m=8.0, positives=3, hard_negatives=2))

    def __post_init__(self) -> None:
        check(self)


@dataclass
class DemoResult:
    """Paths of what the demo wrote, its evaluation on the held-out pairs, and wall time per step."""

    out_dir: Path
    annotated: Path
    features: Path
    report_files: list[Path]
    pr_figure: Path
    evaluation: Evaluation
    annotate_report: AnnotateReport
    seconds: dict[str, float]
    feature_summary: list[tuple[str, float, float]] = field(default_factory=list)  # (feature, median same, median not)
    raw_ins_annotated: Path | None = None
    choices: list[str] = field(default_factory=list)  # the method and detector it ran, and why (matching.choice_lines)
    pair_pictures: list[Path] = field(default_factory=list)  # a few held-out frames' pair images, PNG, in report/
    layout: Path | None = None  # the Foxglove layout (view/layout.py), beside the annotated MCAP
    loop: LoopClosures | None = None  # the loop drive's pairs and what the verifier decided on them

    def summary(self, seconds: float) -> str:
        """What the demo did and where to look (``seconds``: the whole run, wall; and since the process started,
        which adds the imports and start-up)."""
        a = self.annotate_report
        lines = ["3-D points from the fixed-lag-smoothed INS (annotate's default); @raw-ins: the same pairs and "
                 "matches with raw INS (--smoothing none)"] if self.raw_ins_annotated is not None else []
        steps = ", ".join(f"{k} {v:.0f} s" for k, v in self.seconds.items())
        lines = list(self.choices) + lines  # what produced these numbers (said at the start too, long scrolled away)
        annotated = self.annotated.resolve()
        rrd = annotated.with_name("day-night.rrd")
        lines += [f"{count(a.n_pairs, 'pair')} ({a.n_positive}+ / {a.n_negative}-) with {a.method}; SVMs and verifier "
                  f"trained on the first half of the street, evaluated on the rest; {seconds:.0f} s in all ({steps}; "
                  f"annotate {a.pairs_per_s:.2f} pairs/s), {process_seconds():.0f} s since the process started "
                  "(imports and start-up included)"]
        if self.loop is not None:
            lines += self.loop.lines()
        lines.append(f"annotated MCAP: {annotated}")
        if self.layout is not None:
            lines.append(f"  in Foxglove:  open it, then Layouts > Import from file: {self.layout.resolve()}")
        lines += [f"  in Rerun:     vpr-mcap view {annotated} -o {rrd} && {how_to_open(rrd)}",
                  f"PR figure:      {self.pr_figure.resolve()}"]
        if self.pair_pictures:
            lines.append(f"pair images:    {', '.join(str(p.resolve()) for p in self.pair_pictures)}")
        lines.append(f"report:         {(self.out_dir / 'report' / 'results.md').resolve()}")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        """What was written and measured, as JSON values."""
        a = self.annotate_report
        loop = [] if self.loop is None else [str(self.loop.annotated), str(self.loop.scored)]
        return {"written": [str(self.annotated), str(self.features), *map(str, self.report_files), *loop],
                "output": str(self.out_dir), "n_pairs": a.n_pairs, "method": a.method, "seconds": self.seconds,
                "pairs_per_s": a.pairs_per_s, "feature_summary": self.feature_summary,
                "loop": None if self.loop is None else self.loop.as_dict(), **self.evaluation.as_dict()}


@dataclass
class LoopClosures:
    """The loop drive annotated against itself, and the verifier's decisions on its pairs (scored without matching
    again): the revisits found (labelled the same place by the INS) and how many of them it accepted."""

    annotated: Path
    scored: Path
    report: AnnotateReport
    decisions: ScoreReport
    radius_m: float  # positives within this INS distance

    def lines(self) -> list[str]:
        d, a = self.decisions, self.report
        accepted, right = d.decisions.get(ACCEPT, 0), d.accepted_labels.get(1, 0)
        return [f"loop closures within one drive: {count(a.n_pairs, 'pair')} of the loop drive at least "
                f"{LOOP_MIN_GAP_S:g} s apart, {a.n_positive} of them revisits (within "
                f"{self.radius_m:g} m by the INS); the verifier accepted {accepted}, {right} of them revisits "
                f"({'all right' if accepted == right else f'{accepted - right} wrong'}), found {right} of the "
                f"{a.n_positive}; scored without matching again: {self.scored.resolve()}"]

    def as_dict(self) -> dict[str, Any]:
        return {"annotated": str(self.annotated), "scored": str(self.scored), "pairs": self.report.n_pairs,
                "revisits": self.report.n_positive, **self.decisions.as_dict()}


@dataclass(frozen=True)
class StepCosts:
    """What a matcher's annotate costs, wall seconds on 2 cores of an AVX2 CPU: per frame (features, submap,
    depth) and per pair (match, RANSAC, ICP), at the demo's 320x240."""

    frame_s: float
    pair_s: float


# Measured on 2 cores capped at AVX2 (tests/cpu_emulation.py), 320x240, with two other jobs running (load 2.5 to
# 3.7): the demo's own step times with SIFT (41 s in all), and annotate --matcher aliked-lightglue --max-pairs 40
# on the demo's day and night drives (63 frames in 17 s, 40 pairs in 23 s of work). ORB is not measured: as SIFT.
SYNTH_S_PER_FRAME = 0.14  # synthesise and convert one 320x240 frame with its scans (scales with the pixels)
STEP_COSTS = {"sift": StepCosts(0.12, 0.01), "orb": StepCosts(0.12, 0.01),
              "aliked-lightglue": StepCosts(0.27, 0.60)}
UNMEASURED = StepCosts(0.27, 0.60)  # a matcher not measured (superpoint-superglue, disk-lightglue): as ALIKED
RAW_INS_SHARE = 0.15  # the raw-INS pass reuses the matches: depth and ICP only (2 s of the 13 s annotate)
LEARN_S = 5.0  # export, train, evaluate, report, pictures, scoring the loop; and the process's start-up


def expected_pairs(frames: int, pairs: PairSelectionConfig, revisits: float = 1.0) -> int:
    """About how many automatic pairs ``frames`` query frames give: each its positives (the fraction ``revisits``
    of the frames has a same place to pair with) and negatives."""
    return int(frames * (revisits * pairs.positives + pairs.hard_negatives + pairs.random_negatives))


def expected_seconds(cfg: DemoConfig, method: str) -> float:
    """About how long the demo takes on 2 cores of an AVX2 CPU with nothing else running, from measured costs."""
    costs = STEP_COSTS.get(method, UNMEASURED)
    pixels = cfg.image_size[0] * cfg.image_size[1] / (320 * 240)
    frames = 2 * cfg.frames + cfg.loop_frames
    annotate = cfg.frames * 2 * costs.frame_s + expected_pairs(cfg.frames, cfg.pairs) * costs.pair_s
    raw_ins = RAW_INS_SHARE * annotate if cfg.compare_raw_ins else 0.0
    lap_frames = (2 * LOOP_M + 11.0) / 2.0  # frames 2 m apart; the second lap's frames revisit the first's
    revisits = max(cfg.loop_frames - lap_frames, 0) * 2 / max(cfg.loop_frames, 1)
    loop = (cfg.loop_frames * costs.frame_s + expected_pairs(cfg.loop_frames, cfg.pairs, revisits) * costs.pair_s
            if cfg.loop_frames else 0.0)
    return pixels * (SYNTH_S_PER_FRAME * frames + annotate + raw_ins + loop) + LEARN_S


def minutes(seconds: float) -> str:
    """``about 2 min`` (``under a minute`` below 60 s)."""
    return "under a minute" if seconds < 60 else f"about {max(1, round(seconds / 60))} min"


def setting_line(cfg: DemoConfig, method: str) -> str:
    """What the demo will run and about how long it takes, said before any work; and the other setting."""
    size = f"{cfg.image_size[0]}x{cfg.image_size[1]}"
    loop = f" and a {cfg.loop_frames}-frame loop" if cfg.loop_frames else ""
    line = (f"demo: {method} on two {cfg.frames}-frame drives (day, night){loop} at {size}: "
            f"{minutes(expected_seconds(cfg, method))} on 2 cores of an AVX2 CPU with nothing else running "
            "(the progress lines say the time left)")
    if method == QUICK_MATCHER and cfg.matching.matcher == QUICK_MATCHER:
        line += ("; the quick setting. The full setting, the best matcher available offline: vpr-mcap demo "
                 f"--matcher auto ({minutes(expected_seconds(cfg, 'aliked-lightglue'))} with aliked-lightglue)")
    return line


class ReusedMatches(FrameMatchingStage):
    """A matching stage that matches each pair of frames once: annotate runs that differ only in the
    geometry (here the INS smoothing) get the same matches, which depend on the images alone."""

    def __init__(self, config: MatchingConfig, cache: FrameCache) -> None:
        super().__init__(config, cache)
        self._matches: dict[tuple[str, int, str, int], PairMatchResult] = {}

    def match_frames(self, frame_a: FrameResult, frame_b: FrameResult) -> PairMatchResult:
        key = (frame_a.drive_id, frame_a.timestamp_ns, frame_b.drive_id, frame_b.timestamp_ns)
        if key not in self._matches:
            self._matches[key] = super().match_frames(frame_a, frame_b)
        return self._matches[key]


def raw_ins_rows(table: pa.Table, method: str) -> pa.Table:
    """The full variant's rows of a raw-INS run, renamed ``<method>@raw-ins`` to sit beside the others."""
    rows = table.filter(pc.equal(table.column("method"), method))
    field = table.schema.field("method")
    renamed = pa.array([method + RAW_INS_SUFFIX] * rows.num_rows, type=field.type)
    return rows.set_column(rows.schema.get_field_index("method"), field, renamed)


def split_pair_lists(table: pa.Table, fraction: float) -> pa.Table:
    """Name each row's pair list by place (:func:`vpr_mcap.learn.heldout.split_by_place`): the pairs of the first
    ``fraction`` of the query frames train (``street-start``), those of the rest are held out (``street-end``), and
    the pairs of the first part that use a place of the held-out part (the frames at the cut) do neither
    (``street-gap``), so no place is on both sides."""
    split = split_by_place(table, 1 - fraction)
    names = np.where(split.test, TEST_LIST, np.where(split.train, TRAIN_LIST, GAP_LIST))
    return table.set_column(table.schema.get_field_index("pair_list"), "pair_list", pa.array(names.tolist()))


def write_pair_pictures(annotated: Path, folder: Path, query_times: Sequence[int],
                        n: int = PAIR_PICTURES) -> list[Path]:
    """The pair images (:data:`~vpr_mcap.contract.TOPIC_PAIR_IMAGE`) of ``n`` of the ``query_times`` frames, spread
    evenly along them, as ``pairs_<k>.png`` in ``folder``: what a person looks at first."""
    times = np.unique(np.asarray(query_times, dtype=np.int64))
    wanted = {int(times[i]) for i in np.unique(np.linspace(0, len(times) - 1, min(n, len(times))).round().astype(int))}
    written = []
    for _topic, log_time, msg in iter_messages(annotated, [TOPIC_PAIR_IMAGE]):
        if log_time in wanted:
            target = folder / f"pairs_{len(written) + 1}.png"
            with atomic_path(target, suffix=".png") as tmp:
                if not cv2.imwrite(str(tmp), cv2.cvtColor(decode_image(msg), cv2.COLOR_RGB2BGR)):
                    raise OSError(f"cannot write {target}")
            written.append(target)
    return written


def summarise_features(table: pa.Table, method: str, pair_list: str) -> list[tuple[str, float, float]]:
    """Median of each :data:`SUMMARY_FEATURES` over the same-place and the other pairs (where it is defined)."""
    rows = select_rows(table, method, [pair_list], labelled=True)
    labels = column_as_float(rows, "label")
    out = []
    for heading, spec in SUMMARY_FEATURES:
        feature = parse_feature(spec)
        values = feature_values(table_columns(rows, [feature]), feature)
        medians = [float(np.nanmedian(v)) if np.isfinite(v).any() else math.nan
                   for v in (values[labels == 1], values[labels == 0])]
        out.append((heading, *medians))
    return out


def run_demo(out_dir: str | Path, config: DemoConfig | None = None, progress: Progress | None = None) -> DemoResult:
    """Run the demo into ``out_dir`` (recreated traversals; the frame cache under it is reused)."""
    cfg = config or DemoConfig()
    tick = progress or (lambda *_: None)
    out = Path(out_dir)
    seconds: dict[str, float] = {}
    acfg = AnnotateConfig(matching=cfg.matching, pairs=cfg.pairs, cache_dir=out / "cache", sync=cfg.sync)
    try:  # first: a missing extra or an unknown name fails before any work, and the run says what it will use
        stage = ReusedMatches(acfg.matching, FrameCache(out / "cache"))
    except ValueError as exc:  # unknown matcher or detector name
        raise InputError("--matcher", str(exc)) from None
    announce(stage)

    log.log(NOTICE, setting_line(cfg, stage.method.name))

    clock = Timer()
    drives, street = {}, synthesizer()
    traversals = [("day", cfg.frames, dict(condition="day", seed=cfg.day_seed)),
                  ("night", cfg.frames, dict(condition="night", seed=cfg.night_seed,
                                             lateral_offset=cfg.night_lateral_offset_m))]
    if cfg.loop_frames:
        traversals.append(("loop", cfg.loop_frames, dict(condition="day", seed=cfg.loop_seed, loop_m=LOOP_M)))
    for name, frames, options in traversals:
        synth = synthetic_config(frames=frames, image_size=cfg.image_size, **options)
        tick(f"synth {name}", 0, frames)
        folder = street.write(out / "traversals", synth, lambda d, n, s=f"synth {name}": tick(s, d, n), overwrite=True)
        drives[name] = out / f"{name}.mcap"
        tick(f"convert {name}", 0, None)
        convert(folder, drives[name], ConvertConfig(), None, lambda d, n, s=f"convert {name}": tick(s, d, n))
    seconds["synth+convert"] = clock.lap()

    annotated = out / "day-night.vpr.mcap"
    with make_executor(ExecutorConfig(workers=cfg.workers)) as passes:  # inline: the raw-INS run reuses the matches
        report = annotate(drives["day"], annotated, drives["night"], config=acfg, progress=tick, stage=stage,
                          executor=passes)
    seconds["annotate"] = clock.lap()
    raw_annotated = None
    if cfg.compare_raw_ins:
        raw_annotated = out / "day-night.raw-ins.vpr.mcap"
        raw_cfg = dataclasses.replace(acfg, sync=dataclasses.replace(cfg.sync, smoothing=Smoothing.NONE),
                                      submap_max_points=0, processors=[p for p in acfg.processors if p != "pair-image"])
        with make_executor(ExecutorConfig(workers=cfg.workers)) as passes:
            annotate(drives["day"], raw_annotated, drives["night"], config=raw_cfg, progress=tick, stage=stage,
                     executor=passes)
        seconds["annotate raw INS"] = clock.lap()

    loop_annotated = None
    if cfg.loop_frames:  # loop closures: the loop drive against itself, revisits only
        loop_annotated = out / "loop.vpr.mcap"
        loop_cfg = dataclasses.replace(acfg, pairs=dataclasses.replace(cfg.pairs, min_gap_s=LOOP_MIN_GAP_S))
        with make_executor(ExecutorConfig(workers=cfg.workers)) as passes:
            loop_report = annotate(drives["loop"], loop_annotated, None, config=loop_cfg, progress=tick, stage=stage,
                                   executor=passes)
        seconds["annotate loop"] = clock.lap()

    tick("export, train, evaluate", 0, 1)
    table = export_table([annotated])
    full = report.method + STAGE_METHOD_SUFFIX["ransac"]
    if raw_annotated is not None:
        table = pa.concat_tables([table, raw_ins_rows(export_table([raw_annotated]), full)])
    table = split_pair_lists(table, cfg.train_fraction)
    if loop_annotated is not None:  # a further held-out list: no model sees it in training
        loop_rows = export_table([loop_annotated], ExportConfig(pair_list=LOOP_LIST))
        table = pa.concat_tables([table, loop_rows.select(table.column_names).cast(table.schema)])
    features = write_table(table, out / "features.parquet")
    geometric = [report.method + suffix for suffix in STAGE_METHOD_SUFFIX.values()]
    geometric += [full + RAW_INS_SUFFIX] if raw_annotated is not None else []
    verifier = VerifierSearch(full, report.method + "+verifier",
                              (Candidate("demo", VERIFIER_FEATURES, TrainConfig(kind=VerifierKind.LOGISTIC)),))
    tests = (TEST_LIST, LOOP_LIST) if loop_annotated is not None else (TEST_LIST,)
    result = run_protocol(table, [Split("demo", (TRAIN_LIST,), tests)], geometric, source=features,
                          verifiers=(verifier,))
    models_dir = out / "models"
    shutil.rmtree(models_dir, ignore_errors=True)
    for (_split, name), model in result.models.items():
        model.save(models_dir / f"{name}.json")
    files = write_report(result.evaluation, out / "report", title="vpr-mcap demo: day vs night, held-out pairs")
    held_out = select_rows(table, None, [TEST_LIST]).column("query_timestamp").to_numpy()
    pictures = write_pair_pictures(annotated, out / "report", held_out)
    layout = write_foxglove_layout(out / "foxglove-layout.json")
    tick("export, train, evaluate", 1, 1)
    seconds["learn"] = clock.lap()
    loop = None
    if loop_annotated is not None:  # the verifier's decisions on the loop's pairs, without matching them again
        scored = out / "loop.scored.vpr.mcap"
        decisions = score_file(loop_annotated, models_dir / f"{verifier.name}.json", scored)
        loop = LoopClosures(loop_annotated, scored, loop_report, decisions, cfg.pairs.positive_radius_m)
        seconds["score loop"] = clock.lap()
    return DemoResult(out, annotated, features, files + pictures + [layout], pr_figure_path(out / "report", TEST_LIST),
                      result.evaluation, report, seconds, summarise_features(table, full, TEST_LIST), raw_annotated,
                      stage.choices, pictures, layout, loop)
