"""Training verifiers: the paper's linear SVM, a calibrated logistic regression, monotone gradient-boosted trees.

Each kind is fitted with scikit-learn on the labelled rows of one method variant and turned into a
:class:`~vpr_mcap.verifier.Verifier` (plain numbers, saved as JSON, never a pickle, so loading a model
from a stranger cannot run code). The verifier module scores with the same code before saving and
after loading, so a reloaded model gives bit-identical scores.

- ``svm``: ``StandardScaler`` + ``SVC(kernel="linear")`` (libsvm), the paper's fusion step. ``SVC``
  rather than ``LinearSVC`` solves the standard hinge-loss SVM with an unregularised intercept,
  exactly, at the few hundred pairs of a pair list. Score: the decision value.
- ``logistic``: ``StandardScaler`` + ``LogisticRegression`` (L2, lbfgs). Score: the log-odds.
- ``gbm``: ``HistGradientBoostingClassifier`` with each feature constrained monotone in the direction
  its column declares (``vpr_mcap.verifier.columns.DIRECTION``: more matches never lowers the score,
  a larger rotation never raises it). Score: the raw log-odds.

Every kind then gets, from **out-of-fold** scores on its own training rows (folds grouped by query
image, so one image's pairs never sit on both sides, stratified by label): a Platt calibration
(``probability = sigmoid(a * score + b)``) and an operating threshold for a target precision (default
1.0, the loop-closure use). ICP failures are imputed as ``vpr_mcap.verifier.features`` describes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute
import sklearn

from vpr_mcap.choices import ClassWeight, VerifierKind
from vpr_mcap.config import check, setting
from vpr_mcap.errors import InputError
from vpr_mcap.learn import metrics
from vpr_mcap.learn.decision import DecisionRule, fold_spread, operating_threshold, rule_thresholds
from vpr_mcap.learn.heldout import split_by_place, training_record
from vpr_mcap.learn.schema import column_as_float, read_table
from vpr_mcap.verifier import Calibration, Columns, Feature, Linear, Trees, Verifier, design_matrix, failure_fill
from vpr_mcap.verifier.features import parse_feature, split_method

pc: Any = pyarrow.compute  # Arrow makes its compute functions at import: pyarrow's stubs name none of them

__all__ = ["DEFAULT_FEATURES", "TrainConfig", "select_rows", "table_columns", "trainable_methods", "skip_reason",
           "grouped_folds", "fold_scores", "fit_verifier", "train", "operating_threshold", "TrainedModels", "to_folder",
           "train_models"]

DEFAULT_FEATURES = ("n_matches", "sum_euler_deg", "norm_t_m")


@dataclass(frozen=True)
class TrainConfig:
    """How to train one verifier; ``C`` (svm, logistic) is scikit-learn's default, the paper names none."""

    kind: VerifierKind = setting(VerifierKind.SVM, help="svm (the paper's linear SVM), logistic, or gbm (monotone "
                                 "boosted trees)")
    C: float = setting(1.0, gt=0, help="regularisation C (svm, logistic)")
    class_weight: ClassWeight | None = None  # balanced, for unbalanced pair lists
    max_depth: int = setting(3, ge=1, le=64, help="tree depth (gbm)")
    max_iter: int = setting(100, ge=1, le=100_000, help="boosting rounds (gbm)")
    learning_rate: float = setting(0.1, gt=0, help="learning rate (gbm)")
    min_samples_leaf: int = setting(20, ge=1)  # gbm
    l2_regularization: float = setting(1.0, ge=0)  # gbm
    target_precision: float = setting(1.0, gt=0, le=1, help="precision the accept threshold aims at, out of fold on "
                                      "the training rows")
    # out-of-fold scores for calibration and threshold (fewer when the data are smaller)
    folds: int = setting(5, ge=2, le=100)
    seed: int = setting(0, ge=0, le=2**32 - 1)  # scikit-learn's random_state holds 32 bits
    holdout: float | None = setting(None, gt=0, lt=1, help="hold out this fraction of each pair list by place, the "
                                    "end of its query route, for evaluate to score")  # learn/heldout.py; None: none

    def __post_init__(self) -> None:
        check(self)

    def describe(self) -> str:
        """One line: kind and the hyper-parameters that matter for it."""
        if self.kind == "gbm":
            return (f"gbm depth {self.max_depth}, {self.max_iter} rounds, lr {self.learning_rate}, "
                    f"leaf >= {self.min_samples_leaf}, l2 {self.l2_regularization}")
        return f"{self.kind} C {self.C}" + (f", {self.class_weight}" if self.class_weight else "")


def select_rows(table: pa.Table, method: str | None = None, pair_lists: Sequence[str] | None = None,
                labelled: bool = False) -> pa.Table:
    """Rows of one method and some pair lists (all when None); ``labelled`` keeps labels 0/1 only."""
    mask = pc.is_valid(table.column("method"))
    if method is not None:
        mask = pc.and_(mask, pc.equal(table.column("method"), method))
    if pair_lists:
        mask = pc.and_(mask, pc.is_in(table.column("pair_list"), value_set=pa.array(list(pair_lists))))
    if labelled:
        mask = pc.and_(mask, pc.is_in(table.column("label"), value_set=pa.array([0, 1], pa.int8())))
    return table.filter(mask)


def table_columns(table: pa.Table, features: Sequence[Feature], full: pa.Table | None = None) -> dict[str, np.ndarray]:
    """The columns ``features`` read, as the verifier's :data:`~vpr_mcap.verifier.Columns` (nulls as NaN / None).

    A column of another method of the pair (``n_matches@crayon:sift``) comes from that method's row of the
    same pair (pair list and index) in ``full`` (the whole table; default ``table``); NaN where it has none.
    """
    out: dict[str, np.ndarray] = {}
    for name in ("method", "icp_status"):
        if name in table.column_names:
            out[name] = np.array(table.column(name).to_pylist(), dtype=object)
    wanted = {c for f in features for c in f.columns}
    for name in {c for c in wanted if "@" not in c} - set(out):
        if name in table.column_names:
            out[name] = column_as_float(table, name)
    by_method: dict[str, set[str]] = {}
    for name in wanted - set(out):
        column, method = split_method(name)
        by_method.setdefault(method[1:], set()).add(column)
    for method, names in by_method.items():
        out.update(_joined(table, full if full is not None else table, method, names | {"icp_status"}))
    return out


def _joined(rows: pa.Table, full: pa.Table, method: str, names: set[str]) -> dict[str, np.ndarray]:
    """``column@method`` for each of ``names``: method's value on each row's pair (NaN / None where absent)."""
    other = select_rows(full, method, sorted(set(rows.column("pair_list").to_pylist())))
    index = {key: i for i, key in enumerate(zip(other.column("pair_list").to_pylist(),
                                                other.column("pair_index").to_pylist(), strict=True))}
    where = np.array([index.get(key, -1) for key in zip(rows.column("pair_list").to_pylist(),
                                                         rows.column("pair_index").to_pylist(), strict=True)],
                     dtype=int)
    found = where >= 0
    out: dict[str, np.ndarray] = {}
    for name in names:
        if name not in other.column_names:
            continue
        if name == "icp_status":
            values = np.array(other.column(name).to_pylist() + [None], dtype=object)
        else:
            values = np.append(column_as_float(other, name), np.nan)
        out[f"{name}@{method}"] = values[np.where(found, where, len(values) - 1)]
    return out


def _feature_applies(rows: pa.Table, feature: Feature) -> bool:
    """A feature applies to a method unless a column it reads is null on every row (ICP columns of a
    count-only variant)."""
    return all("@" in c or (c in rows.column_names and rows.column(c).null_count < rows.num_rows)
               for c in feature.columns)


def trainable_methods(table: pa.Table, features: Sequence[str]) -> tuple[list[str], dict[str, list[str]]]:
    """(methods every feature applies to, {method: features that do not apply} for the others).

    Whether a method's values are usable is ``train``'s to check: a NaN there is refused, not skipped.
    """
    parsed = [parse_feature(f) for f in features]
    usable, skipped = [], {}
    for method in sorted(set(table.column("method").to_pylist())):
        rows = select_rows(table, method)
        missing = [f.spec for f in parsed if not _feature_applies(rows, f)]
        if missing:
            skipped[method] = missing
        else:
            usable.append(method)
    return usable, skipped


def skip_reason(table: pa.Table, method: str, missing: Sequence[str]) -> str:
    """Why ``train`` makes no model for ``method``: a match-count variant has no geometry by design (the
    baseline, scored by its count); any other lacks a column a feature needs."""
    rows = select_rows(table, method)
    if "icp_status" in rows.column_names and rows.column("icp_status").null_count == rows.num_rows:
        return f"{method}: a match count, no model to train (evaluate scores it by n_matches)"
    return f"skipped {method}: no {', '.join(missing)} (null on every row)"


def _subset(columns: Columns, index: np.ndarray) -> dict[str, np.ndarray]:
    return {name: values[index] for name, values in columns.items()}


def grouped_folds(y: np.ndarray, groups: np.ndarray, n_folds: int,
                  seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(train, test) index pairs: stratified by label, grouped (a group, e.g. a query image, never split)."""
    from sklearn.model_selection import StratifiedGroupKFold

    n_folds = min(n_folds, int(np.bincount(y).min()), len(np.unique(groups)))
    if n_folds < 2:
        return []
    splitter = StratifiedGroupKFold(n_splits=n_folds, shuffle=True, random_state=seed)
    return list(splitter.split(np.zeros(len(y)), y, groups))


def _fit_scorer(x: np.ndarray, y: np.ndarray, features: Sequence[Feature], config: TrainConfig) -> Linear | Trees:
    """Fit the configured estimator and return its scorer as plain numbers."""
    if config.kind == "gbm":
        from sklearn.ensemble import HistGradientBoostingClassifier
        from threadpoolctl import threadpool_limits

        model = HistGradientBoostingClassifier(
            max_depth=config.max_depth, max_iter=config.max_iter, learning_rate=config.learning_rate,
            min_samples_leaf=config.min_samples_leaf, l2_regularization=config.l2_regularization,
            monotonic_cst=[f.direction for f in features],
            early_stopping=False,  # pyright: ignore[reportArgumentType]  # sklearn's stub says str; it takes a bool
            class_weight=config.class_weight,
            random_state=config.seed)
        with threadpool_limits(1):  # OpenMP threads cost 30x more than they save on a few hundred rows
            model.fit(x, y)
        return _trees_of(model)
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    estimator = (SVC(kernel="linear", C=config.C, class_weight=config.class_weight) if config.kind == "svm" else
                 LogisticRegression(C=config.C, class_weight=config.class_weight, max_iter=10_000))
    pipeline = make_pipeline(StandardScaler(), estimator).fit(x, y)
    scaler: Any = pipeline[0]  # sklearn's stub types an int index of a Pipeline as a Pipeline, not its step
    fitted: Any = pipeline[1]
    return Linear(mean=scaler.mean_.tolist(), scale=scaler.scale_.tolist(), coef=fitted.coef_[0].tolist(),
                  intercept=float(fitted.intercept_[0]))


def _trees_of(model) -> Trees:
    """The fitted trees of a binary HistGradientBoostingClassifier as node lists (pre-order, as it stores them)."""
    trees = []
    for (predictor,) in model._predictors:  # one tree per round for a binary problem
        nodes = predictor.nodes
        leaf = nodes["is_leaf"].astype(bool)
        trees.append({"feature": np.where(leaf, -1, nodes["feature_idx"]).astype(int).tolist(),
                      "threshold": np.where(leaf, 0.0, nodes["num_threshold"]).astype(float).tolist(),
                      "left": np.where(leaf, 0, nodes["left"]).astype(int).tolist(),
                      "right": np.where(leaf, 0, nodes["right"]).astype(int).tolist(),
                      "value": nodes["value"].astype(float).tolist()})
    return Trees(baseline=float(np.ravel(model._baseline_prediction)[0]), trees=trees)


def _scorer_of(columns: Columns, y: np.ndarray, features: Sequence[Feature], config: TrainConfig,
               source: str | Path) -> tuple[Linear | Trees, dict[str, float], np.ndarray]:
    """(scorer, fill, design matrix) fitted on these rows."""
    fill = failure_fill(columns, features)
    x = design_matrix(columns, features, fill, source)
    return _fit_scorer(x, y, features, config), fill, x


def fold_scores(columns: Columns, y: np.ndarray, features: Sequence[Feature], config: TrainConfig,
                folds: Sequence[tuple[np.ndarray, np.ndarray]], source: str | Path = "<table>") -> np.ndarray:
    """Out-of-fold scores: each row scored by a model fitted (fill included) on the other folds."""
    scores = np.full(len(y), np.nan)
    for train_index, test_index in folds:
        scorer, fill, _x = _scorer_of(_subset(columns, train_index), y[train_index], features, config, source)
        scores[test_index] = scorer.score(design_matrix(_subset(columns, test_index), features, fill, source))
    return scores


def _platt(scores: np.ndarray, y: np.ndarray) -> Calibration | None:
    """Platt scaling on out-of-fold scores; None when they do not rank positives higher (slope <= 0)."""
    from sklearn.linear_model import LogisticRegression

    fitted = LogisticRegression(C=1e6, max_iter=10_000).fit(scores.reshape(-1, 1), y)
    a, b = float(fitted.coef_[0, 0]), float(fitted.intercept_[0])
    return Calibration(a=a, b=b) if a > 0 and math.isfinite(a) and math.isfinite(b) else None


def fit_verifier(columns: Columns, y: np.ndarray, groups: np.ndarray, features: Sequence[str], method: str,
                 config: TrainConfig, source: str | Path = "<table>", name: str = "",
                 rule: DecisionRule | None = None) -> Verifier:
    """Fit on these rows; calibrate and set the operating threshold from out-of-fold scores.

    ``rule`` (:mod:`vpr_mcap.learn.decision`) sets an accept and a reject threshold (three outcomes);
    without one the threshold is the operating threshold for ``config.target_precision`` (two outcomes).
    """
    parsed = [parse_feature(f, source) for f in features]
    scorer, fill, x = _scorer_of(columns, y, parsed, config, source)
    model = Verifier(method=method, kind=config.kind, features=[f.spec for f in parsed], scorer=scorer, fill=fill,
                     target_precision=config.target_precision, name=name)
    folds = grouped_folds(y, groups, config.folds, config.seed)
    summary: dict = {"n_folds": len(folds)}
    if folds:
        oof = fold_scores(columns, y, parsed, config, folds, source)
        model.calibration = _platt(oof, y)
        model.threshold = operating_threshold(oof, y, config.target_precision)
        if rule is not None:
            model.threshold, model.reject_threshold = rule_thresholds(rule, oof, y, model.calibration,
                                                                      fold_spread(oof, y, folds))
            model.decision_rule = rule.label
        oof_scores = metrics.score(y, oof)
        accepted = oof >= model.threshold
        summary.update({"oof_ap": oof_scores.ap, "oof_r_at_100p": oof_scores.r_at_100p,
                        "oof_accepted": int(accepted.sum()),
                        "oof_precision_at_threshold": float(y[accepted].mean()) if accepted.any() else None,
                        "oof_recall_at_threshold": float(accepted[y == 1].mean()),
                        "calibration": "platt, out of fold" if model.calibration else "none: out-of-fold scores "
                                       "do not rank same-place pairs higher"})
    train_scores = metrics.score(y, model.score_matrix(x))
    model.summary = {
        "source": str(source), "n_positive": int((y == 1).sum()), "n_negative": int((y == 0).sum()),
        "train_f1": train_scores.f1, "train_ap": train_scores.ap, "train_r_at_100p": train_scores.r_at_100p,
        **summary, "config": asdict(config), "estimator": config.describe(), "sklearn_version": sklearn.__version__,
    }
    return model


def train(table: pa.Table, features: Sequence[str] = DEFAULT_FEATURES, method: str | None = None,
          pair_lists: Sequence[str] | None = None, config: TrainConfig | None = None,
          source: str | Path = "<table>", name: str = "", rule: DecisionRule | None = None) -> Verifier:
    """Fit a verifier on the labelled rows of ``method`` in ``pair_lists`` (with ``config.holdout``, on the part of
    each list before its held-out part, :func:`vpr_mcap.learn.heldout.split_by_place`); ``source`` names errors;
    ``rule``: the decision rule of its thresholds (default: the operating threshold, two outcomes). The model
    records which pairs it was fitted on (``summary["training"]``), so ``evaluate`` can refuse to score it on them."""
    config = config or TrainConfig()
    if method is None:
        methods = sorted(set(select_rows(table, None, pair_lists, labelled=True).column("method").to_pylist()))
        if len(methods) != 1:
            raise InputError(source, f"choose a method with --method; the table holds {methods or 'none'}")
        method = str(methods[0])
    rows = select_rows(table, method, pair_lists, labelled=True)
    if rows.num_rows == 0:
        where = f" in pair list(s) {list(pair_lists)}" if pair_lists else ""
        raise InputError(source, f"no labelled rows of method {method!r}{where}")
    parsed = [parse_feature(f, source) for f in features]
    split = split_by_place(rows, config.holdout) if config.holdout is not None else None
    if split is not None:
        rows = rows.filter(pa.array(split.train))
    y = column_as_float(rows, "label").astype(int)
    n_pos, n_neg = int((y == 1).sum()), int((y == 0).sum())
    if n_pos == 0 or n_neg == 0:
        raise InputError(source, f"column 'label' has one class only ({n_pos} positive, {n_neg} negative rows "
                                 f"of method {method!r}); a verifier needs both")
    groups = rows.column("query_timestamp").to_numpy()
    model = fit_verifier(table_columns(rows, parsed, table), y, groups, features, method, config, source, name, rule)
    model.summary["pair_lists"] = sorted(set(rows.column("pair_list").to_pylist()))
    lists = select_rows(table, None, model.summary["pair_lists"])
    model.summary["training"] = training_record(lists, rows, Path(str(source)).name, split and split.starts,
                                                config.holdout)
    if split is not None:
        model.summary["holdout"] = {"trained": int(split.train.sum()), "held_out": int(split.test.sum()),
                                    "gap": int(split.gap.sum())}
    return model


@dataclass
class TrainedModels:
    """What :func:`train_models` saved (each model with its file) and the methods it left out, with the
    features each lacks."""

    saved: list[tuple[Verifier, Path]]
    skipped: dict[str, list[str]]
    skip_lines: list[str] = field(default_factory=list)  # why each skipped method has no model (skip_reason)

    def as_dict(self) -> dict[str, Any]:
        """The files written, the methods skipped and each model's training summary, as JSON values."""
        return {"written": [str(path) for _, path in self.saved], "skipped": self.skipped,
                "models": [{"method": m.method, "name": m.name, "path": str(p), **m.summary} for m, p in self.saved]}


def to_folder(output: str | Path) -> bool:
    """Whether ``output`` is a folder for one model per method (a folder, or any name but ``*.json``)."""
    return Path(output).is_dir() or Path(output).suffix.lower() != ".json"


def train_models(features_file: str | Path, output: str | Path, features: Sequence[str] = DEFAULT_FEATURES,
                 method: str | None = None, pair_lists: Sequence[str] | None = None, config: TrainConfig | None = None,
                 name: str = "", rule: DecisionRule | None = None) -> TrainedModels:
    """Train on the pair-features table in ``features_file`` and save: the model of ``method`` (default: the
    table's only one) as the file ``output``, or, into the folder ``output`` (:func:`to_folder`), one model per
    method (default: each that every feature applies to), named ``<model name>.json``. All are trained before
    any is written; ``rule``: their decision rule (:func:`train`)."""
    output = Path(output)
    table = read_table(features_file)
    folder = to_folder(output)
    methods, skipped = ([method], {}) if method or not folder else trainable_methods(table, features)
    if not methods:
        raise InputError(features_file, f"no method has every feature {list(features)} (each is null on every row "
                                        f"of {', '.join(skipped)})")
    models = [train(table, features, m, pair_lists, config, features_file, name, rule) for m in methods]
    return TrainedModels([(m, m.save(output / f"{m.name}.json" if folder else output)) for m in models], skipped,
                         [skip_reason(table, m, missing) for m, missing in skipped.items()])
