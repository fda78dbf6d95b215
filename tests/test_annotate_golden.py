"""annotate's results equal those of the code before the streaming pass (``tests/annotate_golden.py``)."""

from __future__ import annotations

import json
import os

import pytest
import torch

from annotate_golden import GOLDEN, PIXEL_ATOL, RTOL, assert_same, scenario

torch.set_num_threads(1)
# every test that reads the scenario is slow: it takes ~50 s to run (2 cores, loaded)


@pytest.fixture(scope="module")
def now(tmp_path_factory):
    result = json.loads(json.dumps(scenario(tmp_path_factory.mktemp("golden"))))  # as stored: JSON types
    if os.environ.get("VPR_MCAP_WRITE_GOLDEN"):
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    return result


@pytest.fixture(scope="module")
def before():
    return json.loads(GOLDEN.read_text())


@pytest.mark.parametrize("run", ["cross", "same_drive"])
@pytest.mark.slow
def test_pairs_equal_the_previous_output(now, before, run):
    got, want = now[run]["pairs"], before[run]["pairs"]
    assert len(got) == len(want) > 5
    for i, (g, w) in enumerate(zip(got, want, strict=True)):
        assert_same(g["features"], w["features"], f"{run} pair {i}")  # a field added since is not compared
        assert g["legend"] == w["legend"], f"pair {i}"  # counts by fate: exact
        assert list(g["match_points"]) == list(w["match_points"]), f"pair {i}: fates"
        assert_same(g["match_points"], w["match_points"], f"{run} pair {i} match points", rtol=0, atol=PIXEL_ATOL)
        # the pair image is JPEG-compressed: block means agree to JPEG noise, a wrong picture differs by far more
        got_img, want_img = (list(map(float, p["pair_image"].split())) for p in (g, w))
        diff = max(abs(a - b) for a, b in zip(got_img, want_img, strict=True))
        assert len(got_img) == len(want_img) and diff < 1.5, f"pair {i}: pair image off by {diff}"


@pytest.mark.parametrize("run", ["cross", "same_drive"])
@pytest.mark.slow
def test_query_frames_and_parquet_rows_equal_the_previous_output(now, before, run):
    got, want = now[run]["frames"], before[run]["frames"]  # detections and submap per query frame
    assert sorted(got) == sorted(want) and len(want) > 5
    for t, w in want.items():
        g = got[t]
        assert_same(g["/vpr/detections"], w["/vpr/detections"], f"{run} detections at {t}")
        (gn, gf, *gm), (wn, wf, *wm) = g["/vpr/submap"].split(), w["/vpr/submap"].split()
        assert (gn, gf) == (wn, wf) and max(abs(float(a) - float(b)) for a, b in zip(gm, wm, strict=True)) <= 0.002, t
    got, want = now[run]["parquet"], before[run]["parquet"]
    assert int(want["rows"]) > 20
    assert_same(got, want, f"{run} parquet")  # a column added since is not compared


@pytest.mark.slow
def test_scores_and_demo_table_equal_the_previous_output(now, before):
    assert len(set(before["scored"])) > 5
    assert_same(now["scored"], before["scored"], "scores")
    assert now["scored_decisions"] == before["scored_decisions"]  # the model's two-way decision, written since 21
    assert_same(now["demo"], before["demo"], "demo table")  # AP, F1, R@100P: ratios of counts, to RTOL


def test_the_comparison_fails_a_value_moved_beyond_its_tolerance(before):
    """The tolerance is no blanket: each kind of recorded value, moved by 10 times what it allows, fails
    (and moved by a tenth of it, passes). Reads only the recorded file."""
    pair = before["cross"]["pairs"][0]
    features = pair["features"]
    for name in ("icp_rmse_m", "sum_euler_deg", "norm_t_m", "distance_m"):
        value = features[name]
        assert_same({**features, name: value * (1 + RTOL / 10)}, features)
        with pytest.raises(AssertionError, match=name):
            assert_same({**features, name: value * (1 + 10 * RTOL)}, features)
    rotation = list(features["rotation"])
    rotation[1] += 10 * RTOL * max(abs(rotation[1]), 1e-3) + 1e-11
    with pytest.raises(AssertionError, match="rotation"):
        assert_same({**features, "rotation": rotation}, features)
    for name, changed in (("n_matches", features["n_matches"] + 1), ("label", 1 - features["label"]),
                          ("icp_status", "failed")):
        with pytest.raises(AssertionError, match=name):
            assert_same({**features, name: changed}, features)
    fate, points = next(iter(pair["match_points"].items()))
    moved = {fate: [[points[0][0] + 10 * PIXEL_ATOL, points[0][1]], *points[1:]]}
    with pytest.raises(AssertionError, match="match points"):
        assert_same(moved, {fate: points}, "match points", rtol=0, atol=PIXEL_ATOL)
    scores = before["scored"]
    with pytest.raises(AssertionError, match="scores"):
        assert_same([scores[0] * (1 + 10 * RTOL), *scores[1:]], scores, "scores")
