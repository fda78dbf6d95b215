"""The demo, smaller: day vs night with the offline default matcher; the verifier must beat chance clearly."""

from __future__ import annotations

import numpy as np
import pyarrow.compute as pc
import pytest
import torch

from vpr_mcap.annotate import PairSelectionConfig
from vpr_mcap.demo import GAP_LIST, RAW_INS_SUFFIX, TEST_LIST, TRAIN_LIST, DemoConfig, run_demo
from vpr_mcap.io.reader import read_metadata
from vpr_mcap.learn.schema import read_table

torch.set_num_threads(1)


@pytest.mark.slow
def test_small_demo_separates_true_from_false_pairs(tmp_path):
    cfg = DemoConfig(frames=12, pairs=PairSelectionConfig(positive_radius_m=3.0, negative_radius_m=10.0))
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
