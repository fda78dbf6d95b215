"""Train and evaluate on real Parquet (the published EE5346 features), through the library and the CLI."""

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from shared_data import EE5346
from vpr_mcap.cli import main
from vpr_mcap.errors import InputError
from vpr_mcap.importers.ee5346 import import_ee5346
from vpr_mcap.learn import metrics
from vpr_mcap.learn.schema import column_as_float, read_table, write_table
from vpr_mcap.learn.train import TrainConfig, select_rows, table_columns, train
from vpr_mcap.verifier import design_matrix, load_verifier, parse_feature

DATA = EE5346
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason="EE5346 data not present")
FEATURES = ["n_matches", "sum_euler_deg", "norm_t_m"]


def scores(model, rows):
    """A model's scores of table rows, as evaluate computes them."""
    return model.score(table_columns(rows, model.parsed_features))


def feature_matrix(rows, features, fill):
    parsed = [parse_feature(f) for f in features]
    return design_matrix(table_columns(rows, parsed), parsed, fill)


@pytest.fixture(scope="module")
def parquet(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("learn") / "published.parquet"
    write_table(import_ee5346(DATA), path)
    return path


def test_trained_svm_reloads_with_identical_decision_values(parquet, tmp_path):
    table = read_table(parquet)
    model = train(table, FEATURES, "pp+icp+yolo+ransac", ["Night-easy"], source=parquet)
    assert (model.summary["n_positive"], model.summary["n_negative"]) == (200, 200)
    test = select_rows(table, "pp+icp+yolo+ransac", ["Night-diff"])
    before = scores(model, test)
    model.save(tmp_path / "m.json")
    after = scores(load_verifier(tmp_path / "m.json"), test)
    assert np.array_equal(before, after)  # bit-identical, not merely close
    # and equal (to rounding) to the scikit-learn pipeline it was extracted from
    train_rows = select_rows(table, "pp+icp+yolo+ransac", ["Night-easy"])
    pipe = make_pipeline(StandardScaler(), SVC(kernel="linear")).fit(
        feature_matrix(train_rows, FEATURES, fill=model.fill), column_as_float(train_rows, "label").astype(int))
    assert np.allclose(pipe.decision_function(feature_matrix(test, FEATURES, fill=model.fill)), after, atol=1e-9)
    assert model.summary["train_ap"] > 0.95  # geometry + counts separate Night-easy well


def test_failed_icp_is_imputed_as_the_worst_successful_value(parquet):
    table = read_table(parquet)
    model = train(table, FEATURES + ["icp_failed"], "pp+icp", ["Night-easy"], source=parquet)
    rows = select_rows(table, "pp+icp", ["Night-easy"])
    ok = np.array(rows.column("icp_status").to_pylist()) == "ok"
    for name in ("sum_euler_deg", "norm_t_m"):
        values = column_as_float(rows, name)
        assert model.fill[name] == np.nanmax(values[ok])  # the worst value where ICP worked
        assert np.isnan(values[~ok]).any()
    x = feature_matrix(rows, model.features, fill=model.fill)
    assert np.isfinite(x).all()
    assert np.array_equal(x[:, 3], (~ok).astype(float))  # the indicator says which rows were imputed
    failed_rows = (~ok) & np.isnan(column_as_float(rows, "sum_euler_deg"))
    assert (x[failed_rows, 1] == model.fill["sum_euler_deg"]).all()


def test_train_and_evaluate_cli(parquet, tmp_path, capsys):
    models = tmp_path / "models"
    assert main(["train", str(parquet), "-o", str(models), "--pair-lists", "SunCloud-easy"]) == 0
    assert sorted(p.name for p in models.glob("*.json")) == [
        "pp+icp+yolo+ransac.json", "pp+icp+yolo.json", "pp+icp.json"]
    capsys.readouterr()
    report = tmp_path / "report"
    code = main(["evaluate", str(parquet), "--model", str(models), "-o", str(report),
                 "--pair-lists", "SunCloud-easy,SunCloud-diff", "--json", "--in-sample"])  # easy trained them
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    rows = {r["method"]: r for r in out["pair_lists"]["SunCloud-diff"]}
    assert rows["pp"]["scored_by"] == "n_matches" and rows["pp+icp"]["scored_by"] == "svm"
    assert rows["pp+icp"]["in_sample_pairs"] == 0  # another list: held out
    easy = {r["method"]: r for r in out["pair_lists"]["SunCloud-easy"]}
    assert easy["pp+icp"]["in_sample_pairs"] == 400 and easy["pp"]["in_sample_pairs"] == 0
    # the count baseline equals the metric computed directly on the published counts
    raw = np.load(DATA / "published_features" / "dbSunCloud_diff.npy", allow_pickle=True).item()
    labels = [int(l.split(",")[2]) for l in (DATA / "pairs" / "robotcar_qAutumn_dbSunCloud_diff_final.txt")
              .read_text().splitlines()]
    direct = metrics.score(labels, raw["sift"])
    assert rows["sift"]["ap"] == pytest.approx(direct.ap) and rows["sift"]["r_at_100p"] == direct.r_at_100p
    assert {p.name for p in report.iterdir()} == {
        "results.json", "results.md", "pr_SunCloud-easy.png", "pr_SunCloud-diff.png"}
    assert (report / "pr_SunCloud-diff.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (report / "results.md").read_text()
    assert f"| AP | {100 * direct.ap:.1f} |" in md


def _write_variant(table: pa.Table, path: Path) -> Path:
    write_table(table, path)
    return path


def test_train_refuses_one_class(parquet, tmp_path, capsys):
    table = read_table(parquet)
    positives = table.filter(pc.equal(table.column("label"), 1))
    bad = _write_variant(positives, tmp_path / "positives.parquet")
    out = tmp_path / "model.json"
    assert main(["train", str(bad), "-o", str(out), "--method", "pp+icp"]) == 2
    err = capsys.readouterr().err
    assert "positives.parquet" in err and "'label' has one class" in err
    assert not out.exists()


def test_train_refuses_nan(parquet, tmp_path, capsys):
    table = select_rows(read_table(parquet), "pp+icp", ["Night-easy"])
    euler = table.column("sum_euler_deg").to_numpy().copy()
    euler[5] = np.nan
    bad = _write_variant(table.set_column(table.schema.get_field_index("sum_euler_deg"), "sum_euler_deg",
                                          pa.array(euler)), tmp_path / "nan.parquet")
    out = tmp_path / "model.json"
    assert main(["train", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "nan.parquet" in err and "'sum_euler_deg'" in err and "NaN" in err
    assert not out.exists()


def test_train_needs_a_method_when_several(parquet, tmp_path, capsys):
    assert main(["train", str(parquet), "-o", str(tmp_path / "m.json")]) == 2
    assert "--method" in capsys.readouterr().err


def test_untrusted_model_file_is_refused(tmp_path, capsys):
    bad = tmp_path / "model.json"
    bad.write_bytes(b"\x80\x04cos\nsystem\n.")  # a pickle, not our JSON format
    with pytest.raises(Exception) as err:
        load_verifier(bad)
    assert "not a vpr-mcap model" in str(err.value)


def test_reproduce_matches_the_papers_count_baseline(tmp_path):
    out = tmp_path / "results"
    assert main(["reproduce-ee5346", str(DATA), "-o", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())["pair_lists"]
    assert list(results) == ["Night-easy", "Night-diff", "SunCloud-easy", "SunCloud-diff"]
    night = {r["method"]: r for r in results["Night-easy"]}
    assert round(100 * night["pp"]["r_at_100p"], 1) == 56.0  # the number the paper reports
    assert night["pp+icp+yolo+ransac"]["r_at_100p"] > night["pp"]["r_at_100p"]  # geometry helps here
    assert len(list((out / "models").glob("*.json"))) == 6
    assert load_verifier(out / "models" / "Night_pp+icp.json").summary["pair_lists"] == ["Night-easy"]


def test_paper_protocol_numbers_equal_the_committed_results(tmp_path):
    """The paper-protocol reproduction must not move: every number equals docs/results/results.json."""
    committed = json.loads((Path(__file__).parents[1] / "docs" / "results" / "results.json").read_text())
    out = tmp_path / "results"
    assert main(["reproduce-ee5346", str(DATA), "-o", str(out)]) == 0
    fresh = json.loads((out / "results.json").read_text())
    assert fresh["pair_lists"] == committed["pair_lists"]  # floats compared exactly


@pytest.fixture(scope="module")
def good_models(parquet, tmp_path_factory) -> dict[str, str]:
    """The saved JSON of a small SVM and gradient-boosted model, trained once for the cases that break them."""
    out = {}
    for kind in ("svm", "gbm"):
        model = train(read_table(parquet), FEATURES, "pp+icp", ["Night-easy"],
                      TrainConfig(kind=kind, max_iter=5, max_depth=2))
        out[kind] = model.save(tmp_path_factory.mktemp(kind) / "good.json").read_text()
    return out


def _break(payload: dict, case: str) -> str:
    """The JSON text of ``payload`` damaged as ``case`` says."""
    scorer = payload["scorer"]
    edits = {
        "scale_zero": lambda: scorer["scale"].__setitem__(1, 0.0),
        "short_coef": lambda: scorer.__setitem__("coef", scorer["coef"][:2]),
        "string_coef": lambda: scorer["coef"].__setitem__(1, "1.0"),
        "label_feature": lambda: payload["features"].__setitem__(2, "label"),
        "bad_fill": lambda: payload.__setitem__("fill", {"n_matches": 3}),
        "calibration_slope": lambda: payload["calibration"].__setitem__("a", -1.0),
        "tree_loop": lambda: scorer["trees"][0]["left"].__setitem__(0, 0),
        "tree_feature": lambda: scorer["trees"][0]["feature"].__setitem__(0, 7),
        "unknown_kind": lambda: payload.__setitem__("kind", "pickle"),
    }
    if case in edits:
        edits[case]()
    text = json.dumps(payload)
    if case == "nan_mean":
        text = text.replace(repr(scorer["mean"][0]), "NaN", 1)
    elif case in ("inf_intercept", "huge_intercept"):
        text = text.replace(repr(scorer["intercept"]), "Infinity" if case == "inf_intercept" else "1e999", 1)
    elif case == "deep":
        text = "[" * 200_000 + "]" * 200_000
    return text


@pytest.mark.parametrize("case, expect", [
    ("scale_zero", "'scorer.scale' must be positive"),
    ("nan_mean", "non-finite number NaN"),
    ("inf_intercept", "non-finite number Infinity"),
    ("huge_intercept", "'scorer.intercept' must be a finite number"),
    ("short_coef", "'scorer.coef' must be a list of 3 numbers"),
    ("string_coef", r"'scorer.coef\[1\]' must be a finite number"),
    ("label_feature", "'label' cannot be a feature"),
    ("deep", "nested too deeply"),
    ("bad_fill", "'fill' must map ICP columns"),
    ("calibration_slope", "'calibration.a' must be positive"),
    ("unknown_kind", "'kind' must be one of svm, logistic, gbm"),
    ("tree_loop", "children must come after their parent"),
    ("tree_feature", r"'scorer.trees\[0\].feature' must be a list of \d+ integers in \[-1, 3\)"),
])
def test_model_json_is_validated_at_load(parquet, good_models, tmp_path, capsys, case, expect):
    payload = json.loads(good_models["gbm" if case.startswith("tree") else "svm"])
    bad = tmp_path / "bad.json"
    bad.write_text(_break(payload, case))
    with pytest.raises(InputError, match=expect):
        load_verifier(bad)
    capsys.readouterr()
    report = tmp_path / "report"
    assert main(["evaluate", str(parquet), "--model", str(bad), "-o", str(report)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.json" in err[0] and not report.exists()
    # annotate loads the model before any work: refused the same way, nothing written
    drive = tmp_path / "drive.mcap"
    drive.write_bytes(b"")
    out = tmp_path / "out.vpr.mcap"
    assert main(["annotate", str(drive), "-o", str(out), "--model", str(bad)]) == 2
    assert "bad.json" in capsys.readouterr().err and not out.exists()


def test_a_model_of_the_older_linear_svm_format_still_scores(parquet, tmp_path):
    table = read_table(parquet)
    model = train(table, FEATURES, "pp+icp", ["Night-easy"])
    legacy = {"format": "vpr-mcap.linear-svm/1", "method": "pp+icp", "features": FEATURES, **{
        k: model.scorer.__dict__[k] for k in ("mean", "scale", "coef", "intercept")}, "fill": model.fill}
    (tmp_path / "old.json").write_text(json.dumps(legacy))
    old = load_verifier(tmp_path / "old.json")
    rows = select_rows(table, "pp+icp", ["Night-diff"])
    assert np.array_equal(scores(old, rows), scores(model, rows))
    assessed = old.assess(table_columns(rows, old.parsed_features))
    assert assessed.accepted is None and np.isnan(assessed.probability).all()  # it has neither


def test_train_to_a_folder_refuses_nan_naming_method_and_column(parquet, tmp_path, capsys):
    table = read_table(parquet)
    norm_t = column_as_float(table, "norm_t_m")
    target = np.flatnonzero((np.array(table.column("method").to_pylist()) == "pp+icp+yolo") & np.isfinite(norm_t))[7]
    norm_t[target] = np.nan  # a NaN on a row whose ICP succeeded: not a failure, a hole
    values = pa.array(norm_t, mask=np.isnan(norm_t) & (np.arange(len(norm_t)) != target))  # NaN stays NaN
    bad = _write_variant(table.set_column(table.schema.get_field_index("norm_t_m"), "norm_t_m", values),
                         tmp_path / "hole.parquet")
    models = tmp_path / "models"
    assert main(["train", str(bad), "-o", str(models), "--pair-lists", "Night-easy,Night-diff"]) == 2
    err = capsys.readouterr().err
    assert "hole.parquet" in err and "'norm_t_m'" in err and "pp+icp+yolo)" in err
    assert not models.exists() or list(models.iterdir()) == []  # no model of the other methods either
    # the clean table: the three geometric variants, and the count-only ones skipped out loud
    assert main(["train", str(parquet), "-o", str(models)]) == 0
    err = capsys.readouterr().err
    # the count-only variants are the baselines they are by design, not a failure (issue 19 item 10)
    assert "pp: a match count, no model to train (evaluate scores it by n_matches)" in err and "sift: a match" in err
    assert "skipped" not in err
    assert len(list(models.glob("*.json"))) == 3


@pytest.mark.parametrize("feature, why", [
    ("label", "it is the answer"), ("distance_m", "ground-truth distance"), ("pair_index", "identifier"),
    ("query_timestamp", "identifier"), ("reference_drive", "identifier"), ("method", "identifier"),
])
def test_train_refuses_the_label_and_identifiers_as_features(parquet, tmp_path, capsys, feature, why):
    out = tmp_path / "m.json"
    assert main(["train", str(parquet), "-o", str(out), "--method", "pp+icp",
                 "--features", f"n_matches,{feature}"]) == 2
    err = capsys.readouterr().err
    assert f"'{feature}' cannot be a feature" in err and why in err and not out.exists()
    models = tmp_path / "models"
    assert main(["train", str(parquet), "-o", str(models), "--features", f"n_matches,{feature}"]) == 2
    assert not models.exists()
