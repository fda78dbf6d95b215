"""annotate's results equal those of the code before the streaming pass (``tests/annotate_golden.py``)."""

from __future__ import annotations

import json
import os

import pytest
import torch

from annotate_golden import GOLDEN, scenario

torch.set_num_threads(1)
pytestmark = pytest.mark.slow  # every test reads one scenario that takes ~50 s to run (2 cores, loaded)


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


def _features_as_before(now_pair: dict, before_pair: dict) -> dict:
    """The fields recorded before (a field added since, e.g. by the verifier, is not compared)."""
    return {k: now_pair["features"].get(k) for k in before_pair["features"]}


@pytest.mark.parametrize("run", ["cross", "same_drive"])
@pytest.mark.slow
def test_pairs_equal_the_previous_output(now, before, run):
    got, want = now[run]["pairs"], before[run]["pairs"]
    assert len(got) == len(want) > 5
    for i, (g, w) in enumerate(zip(got, want, strict=True)):
        assert _features_as_before(g, w) == w["features"], f"pair {i}"
        assert g["match_points"] == w["match_points"], f"pair {i}: match points by fate"
        assert g["legend"] == w["legend"], f"pair {i}"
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
        assert g["/vpr/detections"] == w["/vpr/detections"], t
        (gn, gf, *gm), (wn, wf, *wm) = g["/vpr/submap"].split(), w["/vpr/submap"].split()
        assert (gn, gf) == (wn, wf) and max(abs(float(a) - float(b)) for a, b in zip(gm, wm, strict=True)) <= 0.002, t
    got, want = now[run]["parquet"], before[run]["parquet"]
    assert int(want["rows"]) > 20
    assert {k: got.get(k) for k in want} == want  # a column added since is not compared


def test_scores_and_demo_table_equal_the_previous_output(now, before):
    assert now["scored"] == before["scored"] and len(set(now["scored"])) > 5
    assert now["scored_decisions"] == before["scored_decisions"]  # the model's two-way decision, written since 21
    assert now["demo"] == before["demo"]
