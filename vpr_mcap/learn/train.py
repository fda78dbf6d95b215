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
MODEL_FORMAT = "vpr-mcap.linear-svm/2"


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


def load_model(path: str | Path) -> LinearModel:
    """Load a model saved by :meth:`LinearModel.save` (plain JSON; nothing is executed)."""
    path = Path(path)
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not a vpr-mcap model (invalid JSON: {exc})") from None
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise InputError(path, f"not a vpr-mcap model (expected format {MODEL_FORMAT!r})")
    try:
        model = LinearModel(
            method=str(payload["method"]), features=[str(f) for f in payload["features"]],
            mean=[float(v) for v in payload["mean"]], scale=[float(v) for v in payload["scale"]],
            coef=[float(v) for v in payload["coef"]], intercept=float(payload["intercept"]),
            fill={str(k): float(v) for k, v in payload.get("fill", {}).items()},
            summary=dict(payload.get("summary", {})),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"model file is incomplete or malformed ({exc!r})") from None
    n = len(model.features)
    if not (len(model.mean) == len(model.scale) == len(model.coef) == n) or n == 0:
        raise InputError(path, "model's feature list and parameter vectors differ in length")
    return model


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
    """Per ICP column in ``features``: its largest (worst) value among the rows whose ICP succeeded."""
    ok = ~_icp_failed(table)
    fill = {}
    for name in features:
        if name in ICP_COLUMNS and name in table.column_names:
            values = column_as_float(table, name)[ok]
            values = values[np.isfinite(values)]
            if values.size == 0:
                raise InputError(source, f"column {name!r}: ICP succeeded on no training row, nothing to learn from")
            fill[name] = float(values.max())
    return fill


def feature_matrix(table: pa.Table, features: Sequence[str], source: str | Path = "<table>",
                   fill: dict[str, float] | None = None) -> np.ndarray:
    """(N, len(features)) float matrix; a failed ICP's null takes ``fill``; other NaN/null is refused, naming the column."""
    columns = []
    failed = _icp_failed(table)
    for name in features:
        if name == ICP_FAILED_FEATURE:
            status_known = "icp_status" in table.column_names and pc.all(pc.is_valid(table.column("icp_status"))).as_py()
            values = failed.astype(float) if status_known else np.full(table.num_rows, np.nan)
        elif name not in table.column_names:
            raise InputError(source, f"no column {name!r} (feature columns: {', '.join(FEATURE_COLUMNS)}, "
                                     f"{ICP_FAILED_FEATURE})")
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


def trainable_methods(table: pa.Table, features: Sequence[str]) -> list[str]:
    """Methods whose rows all have every feature (e.g. the ``+icp`` variants for the default features)."""
    out = []
    for method in sorted(set(table.column("method").to_pylist())):
        rows = select_rows(table, method)
        try:
            feature_matrix(rows, features, fill=dict.fromkeys(ICP_COLUMNS, 0.0))
        except InputError:
            continue
        out.append(method)
    return out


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
