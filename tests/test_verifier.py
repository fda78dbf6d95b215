"""The verifier: feature specs, the three kinds, JSON round trip, calibration, threshold, the cross protocol.

Real data: the published EE5346 features; real models: scikit-learn fits; known truth: synthetic 3-D
points with a known rigid motion for the pipeline's new per-pair features.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from shared_data import EE5346
from vpr_mcap.errors import InputError
from vpr_mcap.importers.ee5346 import import_ee5346
from vpr_mcap.learn import protocol as protocol_module
from vpr_mcap.learn.decision import DecisionRule, RuleCheck, check_rule, choose_rule, rule_thresholds
from vpr_mcap.learn.protocol import EE5346_CROSS_SPLITS, VerifierSearch, run_protocol
from vpr_mcap.learn.schema import column_as_float
from vpr_mcap.learn.select import Candidate
from vpr_mcap.learn.train import (
    TrainConfig,
    fold_scores,
    grouped_folds,
    operating_threshold,
    select_rows,
    table_columns,
    train,
)
from vpr_mcap.verifier import Calibration, Linear, Verifier, design_matrix, load_verifier, parse_feature
from vpr_mcap.verifier.features import feature_values

needs_data = pytest.mark.skipif(not EE5346.is_dir(), reason="EE5346 data not present")
LOG = ["log1p(n_matches)", "log1p(sum_euler_deg)", "log1p(norm_t_m)", "icp_failed",
       "n_matches_ransac/n_matches_dynamic"]
METHOD = "pp+icp+yolo+ransac"


@pytest.fixture(scope="module")
def table() -> pa.Table:
    return import_ee5346(EE5346)


def _columns(rows, model):
    return table_columns(rows, model.parsed_features, rows)


def test_feature_specs_compute_what_they_say():
    columns = {"n_matches": np.array([0.0, 9.0, 99.0]), "n_matches_raw": np.array([0.0, 10.0, 100.0]),
               "sum_euler_deg": np.array([np.nan, 2.0, np.nan]),
               "icp_status": np.array(["ok", "ok", "degenerate"], object),
               "method": np.array(["m", "m", "m"], object)}
    ratio = feature_values(columns, parse_feature("n_matches/n_matches_raw"))
    assert ratio.tolist() == [0.0, 0.9, 0.99]  # 0 where the denominator is 0: no matches, no inliers
    assert np.allclose(feature_values(columns, parse_feature("log1p(n_matches)")), np.log1p([0, 9, 99]))
    assert feature_values(columns, parse_feature("icp_failed")).tolist() == [0.0, 0.0, 1.0]
    # a failed ICP is imputed; a missing value where ICP worked is refused, naming column and method
    with pytest.raises(InputError, match=r"column 'sum_euler_deg' has 1 NaN/null/infinite value\(s\) \(method m\)"):
        design_matrix(columns, [parse_feature("sum_euler_deg")], fill={"sum_euler_deg": 30.0})
    columns["icp_status"][0] = "too_few_pairs"
    x = design_matrix(columns, [parse_feature("log1p(sum_euler_deg)")], fill={"sum_euler_deg": 30.0})
    assert np.allclose(x[:, 0], np.log1p([30.0, 2.0, 30.0]))
    for bad, message in (("log1p(label)", "'label' cannot be a feature"), ("n_matches/pair_index", "identifier"),
                         ("exp(n_matches)", "expected column, log1p"), ("log1p(icp_failed)", "0/1 already")):
        with pytest.raises(InputError, match=message):
            parse_feature(bad)


@needs_data
@pytest.mark.parametrize("kind", ["svm", "logistic", "gbm"])
def test_every_kind_reloads_to_bit_identical_scores_probabilities_and_decisions(table, tmp_path, kind):
    config = TrainConfig(kind=kind, max_iter=60, max_depth=3)
    model = train(table, LOG, METHOD, ["Night-easy"], config)
    test = select_rows(table, METHOD, ["Night-diff", "SunCloud-diff"])
    before = model.assess(_columns(test, model))
    again = load_verifier(model.save(tmp_path / f"{kind}.json"))
    after = again.assess(_columns(test, again))
    assert np.array_equal(before.score, after.score) and np.array_equal(before.probability, after.probability)
    assert np.array_equal(before.accepted, after.accepted)
    assert json.loads((tmp_path / f"{kind}.json").read_text())["format"] == "vpr-mcap.verifier/1"
    # the scores are the fitted scikit-learn model's own (the JSON holds its parameters, nothing approximated)
    rows = select_rows(table, METHOD, ["Night-easy"], labelled=True)
    x, y = design_matrix(_columns(rows, model), model.parsed_features, model.fill), column_as_float(rows, "label")
    x_test = design_matrix(_columns(test, model), model.parsed_features, model.fill)
    if kind == "gbm":
        from sklearn.ensemble import HistGradientBoostingClassifier

        reference = HistGradientBoostingClassifier(max_depth=3, max_iter=60, learning_rate=0.1, min_samples_leaf=20,
                                                   l2_regularization=1.0, early_stopping=False,
                                                   monotonic_cst=[1, -1, -1, -1, 1], random_state=0).fit(x, y)
        assert np.array_equal(reference.decision_function(x_test), after.score)  # same sums in the same order
    else:
        from sklearn.linear_model import LogisticRegression
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler
        from sklearn.svm import SVC

        estimator = SVC(kernel="linear") if kind == "svm" else LogisticRegression(max_iter=10_000)
        reference = make_pipeline(StandardScaler(), estimator).fit(x, y)
        assert np.allclose(reference.decision_function(x_test), after.score, rtol=1e-9, atol=1e-9)


@needs_data
def test_boosted_trees_are_monotone_in_the_declared_directions(table):
    model = train(table, ["n_matches", "sum_euler_deg", "norm_t_m"], METHOD, ["SunCloud-easy"],
                  TrainConfig(kind="gbm", max_iter=80))
    rows = select_rows(table, METHOD, ["SunCloud-diff"])
    x = design_matrix(_columns(rows, model), model.parsed_features, model.fill)
    base = model.score_matrix(x)
    for column, direction in ((0, 1), (1, -1), (2, -1)):
        for step in (1.0, 10.0, 100.0):
            moved = x.copy()
            moved[:, column] += step
            change = model.score_matrix(moved) - base
            # more matches never lowers the score; a larger rotation never raises it
            assert (direction * change >= 0).all()
    assert model.summary["estimator"].startswith("gbm depth 3, 80 rounds")


def test_operating_threshold_for_a_target_precision():
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5])
    labels = np.array([1, 1, 0, 1, 0])
    assert operating_threshold(scores, labels, 1.0) == pytest.approx(0.75)  # midway below the last accepted
    assert operating_threshold(scores, labels, 0.75) == pytest.approx(0.55)  # 3 of 4 at 0.6
    top_negative = np.array([0, 1, 1, 1, 0])
    t = operating_threshold(scores, top_negative, 1.0)
    assert t > 0.9 and not (scores >= t).any()  # nothing reaches 100 %: accept nothing seen in training


@needs_data
def test_calibration_and_threshold_come_from_grouped_out_of_fold_scores(table):
    from sklearn.linear_model import LogisticRegression

    config = TrainConfig(kind="logistic", target_precision=1.0)
    model = train(table, LOG, METHOD, ["Night-easy", "Night-diff"], config)
    rows = select_rows(table, METHOD, ["Night-easy", "Night-diff"], labelled=True)
    y = column_as_float(rows, "label").astype(int)
    groups = rows.column("query_timestamp").to_numpy()
    folds = grouped_folds(y, groups, 5, 0)
    for train_index, test_index in folds:  # one query image's pairs never on both sides
        assert not set(groups[train_index]) & set(groups[test_index])
    oof = fold_scores(_columns(rows, model), y, model.parsed_features, config, folds)
    platt = LogisticRegression(C=1e6, max_iter=10_000).fit(oof.reshape(-1, 1), y)
    assert (model.calibration.a == pytest.approx(platt.coef_[0, 0])
            and model.calibration.b == pytest.approx(platt.intercept_[0]))
    assert model.threshold == operating_threshold(oof, y, 1.0)
    accepted = oof >= model.threshold
    assert y[accepted].all() and model.summary["oof_precision_at_threshold"] == 1.0
    assert model.summary["oof_recall_at_threshold"] == accepted[y == 1].mean() > 0.3
    # calibrated: on held-out pairs the predicted probability tracks the observed frequency
    test = select_rows(table, METHOD, ["SunCloud-easy", "SunCloud-diff"], labelled=True)
    p = model.assess(_columns(test, model)).probability
    labels = column_as_float(test, "label")
    assert p[labels == 1].mean() > 0.7 > 0.3 > p[labels == 0].mean()
    assert abs(p.mean() - labels.mean()) < 0.1


FUSED = (*LOG[:4], "log1p(n_matches@crayon:aspanformer-removeego)",
         "log1p(n_matches@crayon:aspanformer-removeego-bgmask)")
FEW_RULES = (DecisionRule("precision", 1.0), DecisionRule("conformal", 0.005), DecisionRule("probability", 0.999),
             DecisionRule("margin", 2.0))


@needs_data
@pytest.mark.slow
def test_the_cross_protocol_never_looks_at_a_test_list(table, monkeypatch):
    """Scrambling every test list's labels and features (the published counts too) changes nothing the
    protocol chooses: features, model, decision rule, thresholds; only the test results move."""
    grid = (Candidate("log", tuple(LOG[:4]), TrainConfig(kind="svm", C=0.1)),
            Candidate("log", tuple(LOG[:4]), TrainConfig(kind="logistic", C=1.0)))
    searches = (VerifierSearch(METHOD, "pp+verifier", grid, FEW_RULES),
                VerifierSearch(METHOD, "pp+crayon+verifier", (
                    Candidate("log+counts", FUSED, TrainConfig(kind="logistic", C=1.0)),
                    Candidate("log", tuple(LOG[:4]), TrainConfig(kind="logistic", C=1.0))), FEW_RULES))
    split = EE5346_CROSS_SPLITS[1]  # train on the Night lists, test on SunCloud's
    first = run_protocol(table, [split], svm_methods=[METHOD], source="t", verifiers=searches)
    rng = np.random.default_rng(0)
    is_test = np.isin(np.array(table.column("pair_list").to_pylist()), split.test_lists)
    scrambled = table
    for name in ("label", "n_matches"):  # the label flipped, every method's match counts shuffled
        values = table.column(name).to_numpy(zero_copy_only=False).copy()
        values[is_test] = rng.permutation(values[is_test]) if name != "label" else 1 - values[is_test]
        scrambled = scrambled.set_column(table.schema.get_field_index(name), name,
                                         pa.array(values, table.schema.field(name).type))
    second = run_protocol(scrambled, [split], svm_methods=[METHOD], source="t", verifiers=searches)
    for key in ("Night", "Night pp+crayon+verifier"):
        assert [r.as_dict() for r in first.selections[key]] == [r.as_dict() for r in second.selections[key]]
    for key in first.rules:
        assert first.rules[key].as_dict() == second.rules[key].as_dict()
    for key in first.models:
        assert first.models[key].to_json() == second.models[key].to_json()
    assert first.evaluation.as_dict() != second.evaluation.as_dict()  # the scrambling did reach the test lists
    rows = first.evaluation.results["SunCloud-diff"]
    assert [r.method for r in rows[-2:]] == ["pp+verifier", "pp+crayon+verifier"]
    fused = first.models[("Night", "pp+crayon+verifier")]
    assert fused.summary["chosen_by"]["cv"]["feature_set"] == "log+counts"  # the published counts help in CV
    assert fused.inputs == [METHOD, "crayon:aspanformer-removeego", "crayon:aspanformer-removeego-bgmask"]
    assert fused.reject_threshold is not None and fused.threshold is not None
    assert fused.reject_threshold <= fused.threshold
    assert fused.decision_rule == first.rules[("Night", fused.name)].rule.label
    d = rows[-1].as_dict()  # the three-way decision's counts on the test list
    assert d["accepted"] + d["undecided"] <= 400 and 0 <= d["false_accepts"] <= d["accepted"]


@needs_data
def test_a_column_of_another_method_is_that_methods_value_on_the_same_pair(table):
    rows = select_rows(table, METHOD, ["SunCloud-diff"])
    features = [parse_feature("log1p(n_matches@crayon:aspanformer-removeego)"), parse_feature("icp_failed@pp+icp"),
                parse_feature("sum_euler_deg@pp+icp")]
    columns = table_columns(rows, features, table)
    published = np.loadtxt(EE5346 / "external_counts" / "Aspanformer_RemoveEgo" /
                           "match_points_cnt_robotcar_qAutumn_dbSunCloud_diff_final.txt")
    assert np.array_equal(columns["n_matches@crayon:aspanformer-removeego"], published)
    icp = select_rows(table, "pp+icp", ["SunCloud-diff"])
    failed = np.array(icp.column("icp_status").to_pylist()) != "ok"
    x = design_matrix(columns, features, {"sum_euler_deg@pp+icp": 99.0})
    assert np.array_equal(x[:, 1], failed.astype(float))
    published = column_as_float(icp, "sum_euler_deg")  # null where pp+icp's ICP failed (a sentinel), not this row's
    assert np.isnan(published).sum() == 20 and np.array_equal(x[:, 2], np.where(np.isnan(published), 99.0, published))
    assert features[0].direction == 1 and features[1].direction == -1
    val = select_rows(table, METHOD, ["Night-val"])  # the source scored no val pairs: refused, naming the column
    with pytest.raises(InputError, match=r"'n_matches@crayon:aspanformer-removeego' has 1600 NaN"):
        design_matrix(table_columns(val, features[:1], table), features[:1])


def test_decision_rules_set_two_thresholds_from_training_scores_only():
    rng = np.random.default_rng(1)
    scores = np.concatenate([rng.normal(2, 1, 200), rng.normal(-2, 1, 200)])
    y = np.r_[np.ones(200, int), np.zeros(200, int)]
    negatives, positives = np.sort(scores[y == 0]), np.sort(scores[y == 1])
    accept, reject = rule_thresholds(DecisionRule("conformal", 0.01), scores, y, None, (0.0, 0.0))
    assert negatives[198] < accept <= negatives[199]  # just above the ceil(0.99 * 201) = 199th smallest negative
    assert positives[0] < reject < positives[1]  # the same bound of the positives from below: one rejected
    accept, reject = rule_thresholds(DecisionRule("conformal", 0.0), scores, y, None, (0.0, 0.0))
    assert accept > negatives[-1] and (scores >= accept).sum() == (positives > negatives[-1]).sum()
    calibration = Calibration(a=2.0, b=0.5)
    accept, reject = rule_thresholds(DecisionRule("probability", 0.999), scores, y, calibration, (0.0, 0.0))
    assert calibration.probability(np.array([accept]))[0] == pytest.approx(0.999)
    assert calibration.probability(np.array([reject]))[0] == pytest.approx(0.001)
    accept, reject = rule_thresholds(DecisionRule("margin", 2.0), scores, y, None, (0.25, 0.5))
    assert accept == pytest.approx(negatives[-1] + 0.5) and reject == pytest.approx(positives[0] - 1.0)
    check = check_rule(DecisionRule("margin", 2.0), "a -> b", scores, y, (accept, reject))
    assert check.false_accepts == 0 and check.accepted == (positives >= accept).sum() and check.holds
    assert check.undecided == ((scores < accept) & (scores >= reject)).sum()


def test_the_rule_kept_is_the_one_that_held_with_the_most_recall():
    strict, loose, bad = DecisionRule("margin", 4.0), DecisionRule("margin", 1.0), DecisionRule("precision", 1.0)
    checks = [RuleCheck(strict, "a", 100, 40, 0, 10), RuleCheck(strict, "b", 100, 50, 0, 10),
              RuleCheck(loose, "a", 100, 101, 1, 0), RuleCheck(loose, "b", 100, 80, 0, 0),  # 1 wrong in 101: holds
              RuleCheck(bad, "a", 100, 99, 1, 0), RuleCheck(bad, "b", 100, 100, 0, 0)]  # 1 wrong in 99: does not
    choice = choose_rule(checks, (bad, loose, strict))
    assert choice.rule == loose and choice.held
    none = choose_rule([RuleCheck(bad, "a", 100, 99, 1, 0), RuleCheck(strict, "a", 100, 90, 3, 0)], (bad, strict))
    assert none.rule == bad and not none.held  # nothing held: the fewest false accepts


def test_a_three_way_model_reloads_and_decides_the_same(tmp_path):
    model = Verifier(method="m", kind="logistic", features=["n_matches"],
                     scorer=Linear(mean=[0.0], scale=[1.0], coef=[1.0], intercept=-5.0), threshold=2.0,
                     reject_threshold=-1.0, decision_rule="margin 2")
    again = load_verifier(model.save(tmp_path / "m.json"))
    decided = again.assess({"n_matches": np.array([8.0, 5.0, 3.0, 1.0]), "method": np.array(["m"] * 4, object)})
    assert decided.decision.tolist() == ["accept", "undecided", "reject", "reject"]  # scores 3, 0, -2, -4 vs 2 and -1
    assert decided.accepted.tolist() == [True, False, False, False] and again.decision_rule == "margin 2"
    payload = json.loads((tmp_path / "m.json").read_text())
    payload["reject_threshold"] = 3.0
    (tmp_path / "bad.json").write_text(json.dumps(payload))
    with pytest.raises(InputError, match="'reject_threshold' must be at most the threshold"):
        load_verifier(tmp_path / "bad.json")


@needs_data
@pytest.mark.slow
def test_reproduce_cross_writes_verifier_rows_its_cv_and_rules(monkeypatch, tmp_path):
    from vpr_mcap.cli import main

    small = (VerifierSearch(METHOD, "pp+verifier", (Candidate("log", tuple(LOG[:4]), TrainConfig(kind="logistic")),),
                            FEW_RULES),
             VerifierSearch(METHOD, "pp+crayon+verifier", (Candidate("f", FUSED, TrainConfig(kind="logistic")),),
                            FEW_RULES))
    monkeypatch.setattr(protocol_module, "EE5346_VERIFIERS", small)
    out = tmp_path / "cross"
    assert main(["reproduce-ee5346", str(EE5346), "-o", str(out), "--protocol", "cross"]) == 0
    results = json.loads((out / "results.json").read_text())["pair_lists"]
    assert list(results) == ["Night-easy", "Night-diff", "SunCloud-easy", "SunCloud-diff"]
    for rows in results.values():
        assert [r["method"] for r in rows[-2:]] == ["pp+verifier", "pp+crayon+verifier"]
        assert {"crayon:aspanformer-removeego-bgmask", "pp"} <= {r["method"] for r in rows}
        for row in rows[-2:]:
            assert row["scored_by"] == "logistic" and {"accepted", "false_accepts", "undecided"} <= set(row)
        assert "accepted" not in rows[0]  # a count baseline decides nothing
    cv = json.loads((out / "cv.json").read_text())
    assert set(cv) == {"SunCloud", "Night", "SunCloud pp+crayon+verifier", "Night pp+crayon+verifier"}
    assert cv["Night"][0]["n_folds"] == 10
    rules = json.loads((out / "rules.json").read_text())
    assert len(rules["Night pp+crayon+verifier"]["checks"]) == 2 * len(FEW_RULES)  # each rule, both directions
    model = load_verifier(out / "models" / "Night_pp+crayon+verifier.json")
    assert model.summary["pair_lists"] == ["Night-diff", "Night-easy"] and model.decision_rule
    assert "| false accepts |" in (out / "results.md").read_text()
    assert main(["reproduce-ee5346", str(EE5346), "-o", str(tmp_path / "x"), "--protocol", "bogus"]) == 2


def test_pair_features_carry_rmse_3d_points_and_depth_coverage():
    """Synthetic frames with known 3-D points and a known motion: every new number is what it must be."""
    from vpr_mcap.annotate.features import matched_points, pair_features
    from vpr_mcap.annotate.frames import Drive, PreparedFrame
    from vpr_mcap.matching import Detections, Features, FrameResult, PairMatchResult
    from vpr_mcap.verifier import pair_rows

    rng = np.random.default_rng(3)
    n = 40
    query_points = rng.uniform(-10, 10, (n, 3)) + [0, 0, 20]
    query_points[::4] = np.nan  # a quarter of the query keypoints without LiDAR
    angle = np.radians(5.0)
    R = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    t = np.array([0.5, -1.0, 2.0])
    noise = rng.normal(0, 0.01, (n, 3))
    reference_points = query_points @ R.T + t + noise
    reference_points[1::5] = np.nan

    def frame(points, name):
        drive = Drive(Path(f"{name}.mcap"), name, name, {})
        features = Features(rng.uniform(0, 100, (n, 2)), np.zeros((n, 4), np.float32), np.ones(n), (100, 100))
        result = FrameResult(name, 1, np.eye(3), (100, 100), 0, (1.0, 1.0), features,
                             Detections(np.zeros((0, 4)), [], []))
        return PreparedFrame(drive, result, points, np.zeros(n, np.int8), None, (100, 100), "cam")

    matches = np.column_stack([np.arange(n), np.arange(n)])
    keep_dynamic = np.ones(n, bool)
    keep_dynamic[-5:] = False
    keep_ransac = keep_dynamic.copy()
    keep_ransac[:3] = False
    match = PairMatchResult(matches, np.ones(n), keep_dynamic, keep_ransac, np.array(["kept"] * n), np.zeros((n, 2)),
                            np.zeros((n, 2)))
    q, r = frame(query_points, "q"), frame(reference_points, "r")
    msg = pair_features(q, r, match, matched_points(q, r, match), "m", 1, 2.0, pair_index=7)
    # query: rows 0, 4, ..., 36 missing (10); reference: those (it is built from them) plus 1, 6, ..., 36
    # (8, two shared)
    assert msg.depth_coverage_query == pytest.approx(30 / 40) and msg.depth_coverage_reference == pytest.approx(24 / 40)
    both = np.isfinite(query_points).all(1) & np.isfinite(reference_points).all(1)
    for stage, keep in zip(msg.stages, (np.ones(n, bool), keep_dynamic, keep_ransac), strict=True):
        use = keep & both
        assert stage.n_with_depth == use.sum()
        # the residual of the best rigid fit of these points: the noise, less what the fit absorbs (6 dof)
        expected = np.sqrt((noise[use] ** 2).sum(1).mean() * (use.sum() - 2) / use.sum())
        assert stage.icp_rmse_m == pytest.approx(expected, rel=0.15)
    rows = {r["method"]: r for r in pair_rows(msg)}
    final = rows["m+icp+yolo+ransac"]
    assert final["n_points_3d"] == (keep_ransac & both).sum() and final["icp_rmse_m"] == msg.stages[-1].icp_rmse_m
    assert final["depth_coverage_query"] == 0.75 and rows["m"].get("n_points_3d") is None and final["pair_index"] == 7


def test_annotate_scores_with_other_variants_of_its_matcher_and_refuses_another_matchers():
    """assess_pair (what annotate --model runs per pair) joins the variants of the pair's own message."""
    from vpr_mcap.messages import PairFeatures, StageFeatures
    from vpr_mcap.verifier import assess_pair

    stages = [StageFeatures(stage=name, n_matches=n, n_with_depth=n, icp_ok=True, icp_status="ok", sum_euler_deg=2.0,
                            norm_t_m=0.5, icp_rmse_m=0.1)
              for name, n in (("matches", 90), ("dynamic", 70), ("ransac", 40))]
    msg = PairFeatures(method="m", n_matches_raw=100, n_matches_dynamic=70, n_matches_ransac=40, stages=stages,
                       label=1, pair_index=3)
    model = Verifier(method="m+icp+yolo+ransac", kind="logistic", features=["log1p(n_matches)", "n_matches@m+icp"],
                     scorer=Linear(mean=[0.0, 0.0], scale=[1.0, 1.0], coef=[1.0, 0.01], intercept=-4.0), threshold=0.5,
                     reject_threshold=0.0, decision_rule="margin 2")
    score, probability, accepted, decision = assess_pair(model, msg)
    assert score == pytest.approx(np.log1p(40) + 0.9 - 4.0) and (accepted, decision) == (1, "accept")
    assert np.isnan(probability)  # no calibration
    model.threshold = 0.7  # 0.61 lies between the two thresholds
    assert assess_pair(model, msg)[2:] == (0, "undecided")
    other = Verifier(method="m+icp+yolo+ransac", kind="logistic", features=["log1p(n_matches@sift)"],
                     scorer=Linear(mean=[0.0], scale=[1.0], coef=[1.0], intercept=0.0))
    with pytest.raises(ValueError, match=r"reads methods \['sift'\] of other matchers"):
        assess_pair(other, msg)


@needs_data
def test_train_command_makes_a_three_way_model(tmp_path, capsys):
    from vpr_mcap.cli import main
    from vpr_mcap.learn.schema import write_table

    features = write_table(import_ee5346(EE5346), tmp_path / "t.parquet")
    out = tmp_path / "m.json"
    assert main(["train", str(features), "-o", str(out), "--method", METHOD, "--pair-lists", "Night-easy,Night-diff",
                 "--kind", "logistic", "--features", ",".join(FUSED), "--decision-rule", "margin 2"]) == 0
    model = load_verifier(out)
    assert model.reject_threshold is not None and model.threshold is not None
    assert model.decision_rule == "margin 2" and model.reject_threshold < model.threshold
    assert model.inputs[1:] == ["crayon:aspanformer-removeego", "crayon:aspanformer-removeego-bgmask"]
    for bad in ("margin", "median 2", "probability 1.5"):
        assert main(["train", str(features), "-o", str(tmp_path / "x.json"), "--method", METHOD,
                     "--decision-rule", bad]) == 2
        assert "--decision-rule" in capsys.readouterr().err and not (tmp_path / "x.json").exists()
