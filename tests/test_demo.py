"""The demo, smaller: day vs night with the offline default matcher (the full setting); the verifier must beat
chance clearly. The quick setting (SIFT) with its loop drive: loop closures found and decided without matching."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.compute as pc
import pytest
import torch

from vpr_mcap.annotate import PairSelectionConfig
from vpr_mcap.demo import (
    GAP_LIST,
    LOOP_LIST,
    QUICK_MATCHER,
    RAW_INS_SUFFIX,
    TEST_LIST,
    TRAIN_LIST,
    DemoConfig,
    expected_seconds,
    run_demo,
    setting_line,
)
from vpr_mcap.io.reader import read_metadata
from vpr_mcap.learn.schema import read_table
from vpr_mcap.matching import MatchingConfig

torch.set_num_threads(1)


@pytest.mark.slow
def test_small_demo_separates_true_from_false_pairs(tmp_path):
    cfg = DemoConfig(frames=12, pairs=PairSelectionConfig(positive_radius_m=3.0, negative_radius_m=10.0),
                     matching=MatchingConfig(matcher="auto"), loop_frames=0)
    result = run_demo(tmp_path, cfg)
    assert result.annotated.is_file() and result.pr_figure.is_file()
    assert (tmp_path / "report" / "results.md").is_file()
    table = read_table(result.features)
    assert {TRAIN_LIST, TEST_LIST} <= set(table.column("pair_list").to_pylist()) <= {TRAIN_LIST, TEST_LIST, GAP_LIST}
    rows = result.evaluation.results[TEST_LIST]
    method = result.annotate_report.method
    by_method = {r.method: r for r in rows}
    assert {method, method + "+icp", method + "+icp+yolo+ransac"} <= set(by_method)
    assert by_method[method + "+icp"].scored_by == "svm" and by_method[method].scored_by == "n_matches"
    r = by_method[method + "+icp"].scores
    chance = r.n_positive / (r.n_positive + r.n_negative)
    assert r.n_positive > 0 and r.n_negative > 0
    assert r.ap > chance + 0.3, (r.ap, chance)
    full, raw = method + "+icp+yolo+ransac", method + "+icp+yolo+ransac" + RAW_INS_SUFFIX
    assert sorted(p.name for p in (tmp_path / "models").glob("*.json")) == sorted(
        f"{m}.json" for m in (method + "+icp", method + "+icp+yolo", full, raw, method + "+verifier"))
    assert np.isfinite(r.f1)
    verifier = by_method[method + "+verifier"]  # our own features, calibrated logistic regression
    assert verifier.scored_by == "logistic" and verifier.scores.ap > chance + 0.3, verifier.scores
    # the table of the features the paper did not have: defined, in range, and ordered as geometry says
    summary = {name: (same, other) for name, same, other in result.feature_summary}
    assert set(summary) == {"inlier ratio", "ICP RMSE (m)", "matched 3-D points", "depth coverage, query",
                            "depth coverage, reference"}
    for name in ("inlier ratio", "depth coverage, query", "depth coverage, reference"):
        assert all(0 <= v <= 1 for v in summary[name]), (name, summary[name])
    assert summary["matched 3-D points"][0] > summary["matched 3-D points"][1]  # same place: more matches with depth
    # what the INS smoothing changes: the same pairs and matches, ICP on points from the raw INS
    assert by_method[raw].scored_by == "svm"
    rows = {m: table.filter(pc.equal(table.column("method"), m)) for m in (full, raw)}
    assert rows[full].column("n_matches_ransac").to_pylist() == rows[raw].column("n_matches_ransac").to_pylist()
    assert rows[full].column("norm_t_m").to_pylist() != rows[raw].column("norm_t_m").to_pylist()
    assert read_metadata(result.raw_ins_annotated, "vpr_mcap.annotate")["smoothing"] == "none"
    assert read_metadata(result.annotated, "vpr_mcap.annotate")["smoothing"] == "fixed_lag"


def test_the_demo_says_what_it_runs_and_how_long_before_any_work():
    """The demo took about 20 minutes on an AVX2 machine without a word on how long: the quick setting (SIFT) is
    the default, said up front with its expected time under 3 minutes on 2 cores, and the way to the full one."""
    quick = DemoConfig()
    assert quick.matching.matcher == QUICK_MATCHER == "sift"
    assert expected_seconds(quick, "sift") < 180
    line = setting_line(quick, "sift")
    assert line.startswith("demo: sift on two 50-frame drives (day, night) and a 56-frame loop at 320x240: ")
    assert "on 2 cores of an AVX2 CPU" in line and "vpr-mcap demo --matcher auto (about " in line
    full = DemoConfig(matching=MatchingConfig(matcher="auto"))
    assert expected_seconds(full, "aliked-lightglue") > 5 * expected_seconds(quick, "sift")
    assert "--matcher auto" not in setting_line(full, "aliked-lightglue")  # the full setting already
    bigger = DemoConfig(frames=100, image_size=(640, 480))
    assert expected_seconds(bigger, "sift") > 3 * expected_seconds(quick, "sift")  # pixels and frames count


@pytest.mark.slow
def test_the_quick_demo_finds_and_decides_loop_closures_within_one_drive(tmp_path):
    result = run_demo(tmp_path, DemoConfig(frames=12))
    assert result.annotate_report.method == "sift"
    assert LOOP_LIST in set(read_table(result.features).column("pair_list").to_pylist())
    # loop closures within one drive: the loop drive's revisits, scored by the verifier without matching again
    loop = result.loop
    assert loop is not None and loop.scored.is_file() and loop.report.n_positive > 0
    assert LOOP_LIST in result.evaluation.results  # a held-out list: no model trained on it
    assert json.loads(read_metadata(loop.annotated, "vpr_mcap.annotate")["config"])["pairs"]["min_gap_s"] == 5.0
    d = loop.decisions
    assert sum(d.decisions.values()) == loop.report.n_pairs  # every pair decided, none matched again
    assert d.accepted_labels.get(1, 0) > loop.report.n_positive / 2  # most revisits found
    # the summary gives the process's wall time beside the demo's (105 s said where the process took 119 s)
    assert "s since the process started (imports and start-up included)" in result.summary(1.0)
    (line,) = loop.lines()
    assert line.startswith(f"loop closures within one drive: {loop.report.n_pairs} pairs of the loop drive") and \
        f"{loop.report.n_positive} of them revisits" in line
