"""The paper's fusion step: a linear SVM on [n_matches, Sum(Euler), Norm(t)], with feature scaling.

scikit-learn's ``SVC(kernel="linear")`` (libsvm) is used rather than ``LinearSVC`` (liblinear): it
solves the standard hinge-loss SVM with an unregularised intercept, the textbook formulation, and is
exact (no convergence warnings) at the few hundred pairs of a pair list. ``StandardScaler`` in the same
Pipeline puts counts, degrees and metres on one scale.

ICP failures are null in the table (``icp_status`` says why). The SVM sees a failed ICP's pose feature
as the worst value of that feature among the training rows where ICP succeeded (``fill``, stored with
the model), and may add the failure itself as a 0/1 feature ``icp_failed``; see ``docs/learn.md``.

A model is saved as JSON (scaler mean/scale, weights, intercept, feature list, fill, training summary),
never as a pickle, so loading a model from a stranger cannot run code. :class:`LinearModel` computes
the decision value from those numbers, and the same code runs before saving and after loading, so a
reloaded model gives bit-identical scores.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import sklearn
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from vpr_mcap.errors import InputError
from vpr_mcap.io.atomic import atomic_output
from vpr_mcap.learn import metrics
from vpr_mcap.learn.schema import FEATURE_COLUMNS, ICP_COLUMNS, ICP_OK, column_as_float

__all__ = ["DEFAULT_FEATURES", "ICP_FAILED_FEATURE", "SVMConfig", "LinearModel", "select_rows", "feature_matrix",
           "failure_fill", "trainable_methods", "train", "load_model", "MODEL_FORMAT"]

DEFAULT_FEATURES = ("n_matches", "sum_euler_deg", "norm_t_m")
ICP_FAILED_FEATURE = "icp_failed"  # 1.0 where icp_status is not "ok", 0.0 where it is (derived, not a column)
MODEL_FORMAT = "vpr-mcap.linear-svm/1"  # "fill" is optional: older files have none


@dataclass
class SVMConfig:
    """Linear SVM settings; ``C`` is scikit-learn's default, the paper names none."""

    C: float = 1.0
    class_weight: str | None = None  # "balanced" for unbalanced pair lists


@dataclass
class LinearModel:
    """A trained linear verifier: ``score = ((x - mean) / scale) . coef + intercept``."""

    method: str
    features: list[str]
    mean: list[float]
    scale: list[float]
    coef: list[float]
    intercept: float
    fill: dict[str, float] = field(default_factory=dict)  # ICP column -> value standing in for a failed ICP
    summary: dict = field(default_factory=dict)

    def decision_function(self, x: np.ndarray) -> np.ndarray:
        """Signed distance to the separating plane (higher = more likely the same place)."""
        x = np.asarray(x, dtype=float)
        return ((x - np.asarray(self.mean)) / np.asarray(self.scale)) @ np.asarray(self.coef) + self.intercept

    def score_table(self, table: pa.Table, source: str | Path = "<table>") -> np.ndarray:
        """Decision values of every row of ``table`` (which must hold this model's features)."""
        return self.decision_function(feature_matrix(table, self.features, source, self.fill))

    def save(self, target: str | Path) -> Path:
        """Write the model as JSON, atomically."""
        payload = {"format": MODEL_FORMAT, **asdict(self)}
        with atomic_output(target, "w") as (_tmp, handle):
            json.dump(payload, handle, indent=2)
            handle.write("\n")
        return Path(target)


def read_json(path: str | Path, what: str) -> object:
    """Parse a JSON file; NaN/Infinity literals, bad encoding and deep nesting are one-line InputErrors."""
    path = Path(path)

    def refuse_constant(name: str) -> None:
        raise ValueError(f"non-finite number {name}")

    try:
        return json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse_constant)
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except IsADirectoryError:
        raise InputError(path, f"is a folder, not a {what} file") from None
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        raise InputError(path, f"not a {what} (invalid JSON: {exc})") from None
    except RecursionError:
        raise InputError(path, f"not a {what} (JSON nested too deeply)") from None


def finite_numbers(payload: dict, key: str, n: int | None, path: Path) -> list[float]:
    """``payload[key]`` as a list of ``n`` finite floats (any length when n is None), else an InputError."""
    values = payload.get(key)
    if not isinstance(values, list) or (n is not None and len(values) != n):
        raise InputError(path, f"model field {key!r} must be a list of {n if n is not None else 'some'} numbers")
    return [finite_number(v, f"{key}[{i}]", path) for i, v in enumerate(values)]


def finite_number(value: object, name: str, path: Path) -> float:
    """One finite JSON number (not a bool, string or null), else an InputError naming the field."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise InputError(path, f"model field {name!r} must be a finite number, not {value!r}")
    return float(value)


def load_model(path: str | Path) -> LinearModel:
    """Load and validate a model saved by :meth:`LinearModel.save` (plain JSON; nothing is executed).

    Every number must be finite, the vectors as long as the feature list, every scale positive and
    every feature one ``train`` accepts, so a crafted or damaged file is refused here and not turned
    into NaN or infinite scores later.
    """
    path = Path(path)
    payload = read_json(path, "vpr-mcap model")
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise InputError(path, f"not a vpr-mcap model (expected format {MODEL_FORMAT!r})")
    method, features = payload.get("method"), payload.get("features")
    if not isinstance(method, str) or not method:
        raise InputError(path, "model field 'method' must be a non-empty string")
    if not isinstance(features, list) or not features or not all(isinstance(f, str) for f in features):
        raise InputError(path, "model field 'features' must be a non-empty list of column names")
    for name in features:
        check_feature_name(name, path)
    n = len(features)
    scale = finite_numbers(payload, "scale", n, path)
    if any(v <= 0 for v in scale):
        raise InputError(path, f"model field 'scale' must be positive, found {min(scale)!r}")
    fill = payload.get("fill", {})
    if not isinstance(fill, dict) or any(k not in ICP_COLUMNS for k in fill):
        raise InputError(path, f"model field 'fill' must map ICP columns ({', '.join(ICP_COLUMNS)}) to numbers")
    summary = payload.get("summary", {})
    if not isinstance(summary, dict):
        raise InputError(path, "model field 'summary' must be an object")
    return LinearModel(method=method, features=list(features), mean=finite_numbers(payload, "mean", n, path),
                       scale=scale, coef=finite_numbers(payload, "coef", n, path),
                       intercept=finite_number(payload.get("intercept"), "intercept", path),
                       fill={k: finite_number(v, f"fill.{k}", path) for k, v in fill.items()}, summary=summary)


# Columns that are not measurements of a pair: the answer, what defines it, and who/where the pair is.
NOT_FEATURES = {
    "label": "it is the answer the model is trained to give",
    "distance_m": "it is the ground-truth distance that defines the label",
    "score": "it is a verifier's output",
    "icp_ok": f"use {ICP_FAILED_FEATURE!r}, the 0/1 form of icp_status",
}


def check_feature_name(name: str, source: str | Path) -> None:
    """Refuse anything but a numeric measurement as a feature: the label, ground truth and identifiers."""
    if name in FEATURE_COLUMNS or name == ICP_FAILED_FEATURE:
        return
    if name in NOT_FEATURES:
        raise InputError(source, f"{name!r} cannot be a feature: {NOT_FEATURES[name]}")
    raise InputError(source, f"{name!r} cannot be a feature (an identifier or unknown column); feature columns: "
                             f"{', '.join(FEATURE_COLUMNS)}, {ICP_FAILED_FEATURE}")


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


def _icp_failed(table: pa.Table) -> np.ndarray:
    """(N,) bool: rows whose ICP did not run (icp_status present and not "ok")."""
    if "icp_status" not in table.column_names:
        return np.zeros(table.num_rows, dtype=bool)
    status = table.column("icp_status")
    failed = pc.fill_null(pc.and_(pc.is_valid(status), pc.not_equal(status, ICP_OK)), False)
    return failed.to_numpy(zero_copy_only=False).astype(bool)


def failure_fill(table: pa.Table, features: Sequence[str], source: str | Path = "<table>") -> dict[str, float]:
    """Per ICP column in ``features``: its largest (worst) value among the rows whose ICP succeeded.

    Where ICP succeeded on no training row the column is 0 throughout: a constant, which a model gives
    no weight, so the value (0) cannot matter.
    """
    ok = ~_icp_failed(table)
    fill = {}
    for name in features:
        if name in ICP_COLUMNS and name in table.column_names:
            values = column_as_float(table, name)[ok]
            values = values[np.isfinite(values)]
            fill[name] = float(values.max()) if values.size else 0.0
    return fill


def feature_matrix(table: pa.Table, features: Sequence[str], source: str | Path = "<table>",
                   fill: dict[str, float] | None = None) -> np.ndarray:
    """(N, len(features)) float matrix; a failed ICP's null takes ``fill``; other NaN/null is refused, naming the column."""
    columns = []
    failed = _icp_failed(table)
    for name in features:
        check_feature_name(name, source)
        if name == ICP_FAILED_FEATURE:
            status_known = "icp_status" in table.column_names and pc.all(pc.is_valid(table.column("icp_status"))).as_py()
            values = failed.astype(float) if status_known else np.full(table.num_rows, np.nan)
        elif name not in table.column_names:
            raise InputError(source, f"no column {name!r} in the table")
        else:
            values = column_as_float(table, name)
            if fill and name in fill:
                values = np.where(failed & np.isnan(values), fill[name], values)
        bad = ~np.isfinite(values)
        if bad.any():
            methods = sorted(set(pc.filter(table.column("method"), pa.array(bad)).to_pylist()))
            raise InputError(source, f"column {name!r} has {int(bad.sum())} NaN/null/infinite value(s) "
                                     f"(method {', '.join(methods)}); drop those rows or choose other features")
        columns.append(values)
    return np.column_stack(columns) if columns else np.zeros((table.num_rows, 0))


def _feature_applies(rows: pa.Table, name: str) -> bool:
    """A feature applies to a method unless its column is null on every row (ICP columns of a count-only variant)."""
    column = "icp_status" if name == ICP_FAILED_FEATURE else name
    return column in rows.column_names and rows.column(column).null_count < rows.num_rows


def trainable_methods(table: pa.Table, features: Sequence[str]) -> tuple[list[str], dict[str, list[str]]]:
    """(methods every feature applies to, {method: features that do not apply} for the others).

    Whether a method's values are usable is ``train``'s to check: a NaN there is refused, not skipped.
    """
    for name in features:
        check_feature_name(name, "--features")
    usable, skipped = [], {}
    for method in sorted(set(table.column("method").to_pylist())):
        rows = select_rows(table, method)
        missing = [name for name in features if not _feature_applies(rows, name)]
        if missing:
            skipped[method] = missing
        else:
            usable.append(method)
    return usable, skipped


def train(table: pa.Table, features: Sequence[str] = DEFAULT_FEATURES, method: str | None = None,
          pair_lists: Sequence[str] | None = None, config: SVMConfig | None = None,
          source: str | Path = "<table>") -> LinearModel:
    """Fit scaler + linear SVM on the labelled rows of ``method`` in ``pair_lists``; ``source`` names errors."""
    config = config or SVMConfig()
    if method is None:
        methods = sorted(set(select_rows(table, None, pair_lists, labelled=True).column("method").to_pylist()))
        if len(methods) != 1:
            raise InputError(source, f"choose a method with --method; the table holds {methods or 'none'}")
        method = methods[0]
    rows = select_rows(table, method, pair_lists, labelled=True)
    if rows.num_rows == 0:
        where = f" in pair list(s) {list(pair_lists)}" if pair_lists else ""
        raise InputError(source, f"no labelled rows of method {method!r}{where}")
    fill = failure_fill(rows, features, source)
    x = feature_matrix(rows, features, source, fill)
    y = column_as_float(rows, "label").astype(int)
    n_pos, n_neg = int((y == 1).sum()), int((y == 0).sum())
    if n_pos == 0 or n_neg == 0:
        raise InputError(source, f"column 'label' has one class only ({n_pos} positive, {n_neg} negative rows "
                                 f"of method {method!r}); an SVM needs both")
    pipeline = make_pipeline(StandardScaler(), SVC(kernel="linear", C=config.C, class_weight=config.class_weight))
    pipeline.fit(x, y)
    scaler, svm = pipeline[0], pipeline[1]
    model = LinearModel(
        method=method, features=list(features),
        mean=scaler.mean_.tolist(), scale=scaler.scale_.tolist(),
        coef=svm.coef_[0].tolist(), intercept=float(svm.intercept_[0]), fill=fill,
    )
    train_scores = metrics.score(y, model.decision_function(x))
    model.summary = {
        "source": str(source),
        "pair_lists": sorted(set(rows.column("pair_list").to_pylist())),
        "n_positive": n_pos,
        "n_negative": n_neg,
        "n_support_vectors": int(svm.n_support_.sum()),
        "train_accuracy": float((pipeline.predict(x) == y).mean()),
        "train_f1": train_scores.f1,
        "train_ap": train_scores.ap,
        "train_r_at_100p": train_scores.r_at_100p,
        "estimator": "StandardScaler + sklearn.svm.SVC(kernel='linear')",
        "C": config.C,
        "class_weight": config.class_weight,
        "sklearn_version": sklearn.__version__,
    }
    if not all(math.isfinite(v) for v in model.coef + [model.intercept]):
        raise InputError(source, "SVM training produced non-finite weights")
    return model
