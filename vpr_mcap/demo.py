"""``vpr-mcap demo``: the whole pipeline on a synthetic street, offline, in a few minutes.

Synthesise a day and a night traversal of one street (different seeds, the night one driven 2 m to the
right), convert both, annotate day (query) against night (reference) with automatic pairs and the default
matcher, export, train the linear SVMs and a verifier on our own pipeline's features (``M+verifier``:
calibrated logistic regression on log counts, ICP pose and RMSE, inlier ratio, matched 3-D points and
depth coverage) on the pairs of the first part of the street, and evaluate every method on the pairs of
the rest (held out). The features the paper did not have are also summarised per class.

What the INS smoothing changes: a second annotate run with raw INS (``smoothing="none"``) reuses the
first run's matches (they depend on the images only), so only the 3-D points and ICP differ; its full
variant is evaluated beside the others as ``<matcher>+icp+yolo+ransac@raw-ins``.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from converters.synthetic import SynthConfig, write_traversal
from vpr_mcap.contract import STAGE_METHOD_SUFFIX
from vpr_mcap.annotate import AnnotateConfig, AnnotateReport, PairSelectionConfig, annotate
from vpr_mcap.annotate.executors import ExecutorConfig, make_executor
from vpr_mcap.errors import InputError
from vpr_mcap.io.plugins import ConvertConfig, convert
from vpr_mcap.io.sync import SyncConfig
from vpr_mcap.learn.evaluate import Evaluation, write_report
from vpr_mcap.learn.export import export_table
from vpr_mcap.learn.plots import pr_figure_path
from vpr_mcap.learn.protocol import Split, VerifierSearch, run_protocol
from vpr_mcap.learn.schema import column_as_float, write_table
from vpr_mcap.learn.select import Candidate
from vpr_mcap.learn.train import TrainConfig, select_rows, table_columns
from vpr_mcap.matching import FrameCache, FrameMatchingStage, FrameResult, MatchingConfig, PairMatchResult
from vpr_mcap.verifier.features import feature_values, parse_feature

Progress = Callable[[str, int, int | None], None]
TRAIN_LIST, TEST_LIST = "street-start", "street-end"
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

    frames: int = 50  # camera frames per traversal (2 m apart)
    image_size: tuple[int, int] = (320, 240)
    matcher: str = "auto"
    ransac_method: str = MatchingConfig.ransac_method  # essential-matrix estimator (matching/ransac.py)
    device: str = MatchingConfig.device  # where the networks run (matching/runtime.py)
    precision: str = MatchingConfig.precision  # the matcher's precision (matching/runtime.py)
    workers: int = 1  # processes running annotate's frame and pair passes (annotate/executors.py); same output
    day_seed: int = 1
    night_seed: int = 2
    night_lateral_offset_m: float = 2.0  # a viewpoint change on top of the illumination change
    train_fraction: float = 0.5  # pairs whose query lies in this first part of the street train the SVMs
    smoothing: str = "fixed_lag"  # INS smoothing under the submap (annotate's default)
    compare_raw_ins: bool = True  # also evaluate the full variant with raw INS (a cheap second pass)
    # Positives up to 4 m apart, hard negatives from 8 m on the same street: close enough that the views
    # overlap and match counts alone confuse them, which is what the geometric features are for. (With
    # negatives >= 10 m every method scores 100 % on this street and the table says nothing.)
    pairs: PairSelectionConfig = field(default_factory=lambda: PairSelectionConfig(
        positive_radius_m=4.0, negative_radius_m=8.0, positives=3, hard_negatives=2))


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
    """Name each row's pair list by where its query frame lies: the first ``fraction`` of the queries or the rest."""
    t = table.column("query_timestamp").to_numpy()
    unique = np.unique(t)
    cut = unique[min(int(len(unique) * fraction), len(unique) - 1)]
    names = pa.array(np.where(t < cut, TRAIN_LIST, TEST_LIST))
    return table.set_column(table.schema.get_field_index("pair_list"), "pair_list", names)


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

    t0 = time.perf_counter()
    drives = {}
    for name, seed, condition, offset in (("day", cfg.day_seed, "day", 0.0),
                                          ("night", cfg.night_seed, "night", cfg.night_lateral_offset_m)):
        synth = SynthConfig(frames=cfg.frames, condition=condition, seed=seed, lateral_offset=offset,
                            image_size=cfg.image_size)
        tick(f"synth {name}", 0, cfg.frames)
        folder = write_traversal(out / "traversals", synth, lambda d, n, s=f"synth {name}": tick(s, d, n), overwrite=True)
        drives[name] = out / f"{name}.mcap"
        tick(f"convert {name}", 0, None)
        convert(folder, drives[name], ConvertConfig(), None, lambda d, n, s=f"convert {name}": tick(s, d, n))
    seconds["synth+convert"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    annotated = out / "day-night.vpr.mcap"
    matching = MatchingConfig(matcher=cfg.matcher, ransac_method=cfg.ransac_method, device=cfg.device,
                              precision=cfg.precision)
    acfg = AnnotateConfig(matching=matching, pairs=cfg.pairs, cache_dir=out / "cache", sync=SyncConfig(smoothing=cfg.smoothing))
    try:
        stage = ReusedMatches(acfg.matching, FrameCache(out / "cache"))
    except ValueError as exc:  # unknown matcher or detector name
        raise InputError("--matcher", str(exc)) from None
    with make_executor(ExecutorConfig(workers=cfg.workers)) as passes:  # inline: the raw-INS run reuses the matches
        report = annotate(drives["day"], annotated, drives["night"], config=acfg, progress=tick, stage=stage,
                          executor=passes)
    seconds["annotate"] = time.perf_counter() - t0
    raw_annotated = None
    if cfg.compare_raw_ins:
        t0 = time.perf_counter()
        raw_annotated = out / "day-night.raw-ins.vpr.mcap"
        raw_cfg = dataclasses.replace(acfg, sync=SyncConfig(smoothing="none"), submap_max_points=0,
                                      processors=[p for p in acfg.processors if p != "pair-image"])
        with make_executor(ExecutorConfig(workers=cfg.workers)) as passes:
            annotate(drives["day"], raw_annotated, drives["night"], config=raw_cfg, progress=tick, stage=stage,
                     executor=passes)
        seconds["annotate raw INS"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    tick("export, train, evaluate", 0, 1)
    table = export_table([annotated])
    full = report.method + STAGE_METHOD_SUFFIX["ransac"]
    if raw_annotated is not None:
        table = pa.concat_tables([table, raw_ins_rows(export_table([raw_annotated]), full)])
    table = split_pair_lists(table, cfg.train_fraction)
    features = write_table(table, out / "features.parquet")
    geometric = [report.method + suffix for suffix in STAGE_METHOD_SUFFIX.values()]
    geometric += [full + RAW_INS_SUFFIX] if raw_annotated is not None else []
    verifier = VerifierSearch(full, report.method + "+verifier",
                              (Candidate("demo", VERIFIER_FEATURES, TrainConfig(kind="logistic")),))
    result = run_protocol(table, [Split("demo", (TRAIN_LIST,), (TEST_LIST,))], geometric, source=features,
                          verifiers=(verifier,))
    models_dir = out / "models"
    shutil.rmtree(models_dir, ignore_errors=True)
    for (_split, name), model in result.models.items():
        model.save(models_dir / f"{name}.json")
    files = write_report(result.evaluation, out / "report", title="vpr-mcap demo: day vs night, held-out pairs")
    tick("export, train, evaluate", 1, 1)
    seconds["learn"] = time.perf_counter() - t0
    return DemoResult(out, annotated, features, files, pr_figure_path(out / "report", TEST_LIST), result.evaluation,
                      report, seconds, summarise_features(table, full, TEST_LIST), raw_annotated)
