"""Metrics against answers computed by hand (shared/docs/metrics.md), ties included."""

import numpy as np
import pytest

from vpr_mcap.learn import metrics


def test_ties_enter_together():
    # thresholds: >=0.9 P=1 R=1/3; >=0.8 (one pos, one neg tied) P=2/3 R=2/3; >=0.3 P=3/4 R=1; >=0.1 P=3/5 R=1
    s = metrics.score([1, 1, 0, 1, 0], [0.9, 0.8, 0.8, 0.3, 0.1])
    assert s.ap == pytest.approx(1 / 3 * 1 + 1 / 3 * 2 / 3 + 1 / 3 * 3 / 4)  # 29/36, step-wise
    assert s.f1 == pytest.approx(6 / 7)  # at >=0.3: 2*0.75*1/1.75
    # breaking the 0.8 tie positive-first would give 2/3; ties must not be broken
    assert s.r_at_100p == pytest.approx(1 / 3)
    assert (s.n_positive, s.n_negative) == (3, 2)


def test_no_threshold_with_precision_one():
    # >=0.9 P=0 R=0; >=0.5 P=1/2 R=1/2; >=0.2 P=2/3 R=1
    s = metrics.score([0, 1, 1], [0.9, 0.5, 0.2])
    assert s.r_at_100p == 0.0  # scikit-learn's appended (P=1, R=0) end point is not a threshold
    assert s.ap == pytest.approx(0.5 * 0.5 + 0.5 * 2 / 3)
    assert s.f1 == pytest.approx(0.8)


def test_tie_at_the_top_gives_no_perfect_precision():
    s = metrics.score([1, 0, 1], [1.0, 1.0, 0.0])
    assert s.r_at_100p == 0.0
    assert s.ap == pytest.approx(0.5 * 0.5 + 0.5 * 2 / 3)


def test_perfect_separation_and_monotone_rescaling():
    labels = np.array([1, 1, 0, 1, 0, 0])
    counts = np.array([50, 40, 10, 35, 9, 2])
    s = metrics.score(labels, counts)
    assert (s.f1, s.ap, s.r_at_100p) == (1.0, 1.0, 1.0)
    mixed = np.array([50, 8, 10, 35, 9, 2])  # one positive below two negatives
    a, b = metrics.score(labels, mixed), metrics.score(labels, mixed / mixed.max())
    assert a == b
    assert a.r_at_100p == pytest.approx(2 / 3)


def test_pr_curve_thresholds_are_the_distinct_scores():
    curve = metrics.pr_curve([1, 1, 0, 1, 0], [0.9, 0.8, 0.8, 0.3, 0.1])
    order = np.argsort(curve.thresholds)
    assert curve.thresholds[order].tolist() == [0.1, 0.3, 0.8, 0.9]
    assert curve.precision[order] == pytest.approx([3 / 5, 3 / 4, 2 / 3, 1.0])
    assert curve.recall[order] == pytest.approx([1.0, 1.0, 2 / 3, 1 / 3])


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="no positive"):
        metrics.score([0, 0], [1.0, 2.0])
    with pytest.raises(ValueError, match="NaN"):
        metrics.score([0, 1], [1.0, float("nan")])


def test_wilson_interval_of_a_handful_of_pairs():
    """6 of 6 found is not 100 +- 0: its 95 % interval is 61-100 % (Wilson: (p + z^2/2n) / (1 + z^2/n) +- ...)."""
    from vpr_mcap.learn.report import wilson_interval

    low, high = wilson_interval(6, 6)
    assert low == pytest.approx(0.6097, abs=1e-4) and high == pytest.approx(1.0)
    low, high = wilson_interval(37, 74)  # half of 74: symmetric about 0.5, +-11 points
    assert low == pytest.approx(1 - high) and high - low == pytest.approx(0.2222, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(0, 10)[1] == pytest.approx(0.2775, abs=1e-4)


@pytest.mark.slow  # builds the tiny drives (about 15 s) where no other test of this worker has
def test_evaluate_on_a_handful_of_pairs_warns_with_the_interval(tmp_path_factory, tmp_path, capsys):
    from tests.tiny_drives import tiny_drives
    from vpr_mcap.cli import main

    drives = tiny_drives(tmp_path_factory)  # 8 pairs
    model = tmp_path / "m.json"
    assert main(["train", str(drives.parquet), "-o", str(model), "--method", "sift+icp", "-q"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(drives.parquet), "--model", str(model), "-o", str(tmp_path / "r"), "--in-sample"]) == 0
    captured = capsys.readouterr()
    warned = [line for line in captured.err.splitlines() if line.startswith("warning: tiny: only ")]
    assert len(warned) == 1 and "(under 30 of either): one same-place pair is " in warned[0], captured.err
    assert "with 95 % confidence (Wilson)" in warned[0]
    assert "FEW PAIRS: under 30 of a class" in captured.out  # the table says so too


def test_a_curve_that_draws_the_line_of_another_is_marked_whatever_its_thresholds():
    """Two scores ranking the pairs alike, one with a tie inside a run of same-place pairs: the tie drops a
    threshold, not a corner of the line, so the PR figure draws one over the other; it says so (= M)."""
    from types import SimpleNamespace

    from vpr_mcap.learn.plots import coinciding, drawn_corners

    labels = np.array([1, 1, 1, 0, 1, 0])
    tied = metrics.pr_curve(labels, np.array([6.0, 5.0, 5.0, 4.0, 3.0, 2.0]))
    distinct = metrics.pr_curve(labels, np.array([6.0, 5.5, 5.0, 4.0, 3.0, 2.0]))
    other = metrics.pr_curve(labels, np.array([6.0, 5.5, 3.5, 4.0, 3.0, 2.0]))  # a negative above a positive
    assert len(tied.recall) != len(distinct.recall)  # the old test (same arrays) missed this one
    assert np.array_equal(drawn_corners(tied), drawn_corners(distinct))
    results = [SimpleNamespace(curve=c, method=m) for c, m in ((distinct, "a"), (other, "b"), (tied, "c"))]
    assert coinciding(results) == {2: 0}


def test_a_cross_drive_list_is_titled_by_its_drives_not_its_query_file(tmp_path):
    """A day-vs-night run's list is named after its query file (``day``): the report titled it 'PR curves, day'.
    The drives come from the rows (query vs reference), a list within one drive says so."""
    import pyarrow as pa

    from vpr_mcap.learn.evaluate import evaluate, write_report
    from vpr_mcap.learn.report import evaluation_tables

    labels = [1, 0, 1, 0, 1, 0]
    rows = {"pair_list": ["day"] * 6 + ["loop"] * 6, "method": ["sift"] * 12, "label": labels * 2,
            "n_matches": [90, 10, 80, 30, 70, 20] * 2, "query_drive": ["day"] * 6 + ["loop"] * 6,
            "reference_drive": ["night"] * 6 + ["loop"] * 6}
    evaluation = evaluate(pa.table(rows))
    assert evaluation.drives == {"day": "day vs night", "loop": "loop, within one drive"}
    assert evaluation.title("day") == "day vs night (pair list day)"
    assert [t.title for t in evaluation_tables(evaluation)] == [
        "day vs night (pair list day): 3+ / 3-, percent", "loop, within one drive (pair list loop): 3+ / 3-, percent"]
    write_report(evaluation, tmp_path)
    md = (tmp_path / "results.md").read_text()
    assert "**day** (day vs night; 3 positive, 3 negative pairs)" in md
    assert evaluation.as_dict()["drives"]["day"] == "day vs night"
