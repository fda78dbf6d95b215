"""Feature specs and the design matrix: from per-pair columns to the numbers a verifier scores.

A feature is a column (``n_matches``), ``log1p(column)``, a ratio ``a/b`` (0 where ``b`` is 0: no
matches, no inliers), or ``icp_failed`` (1 where ``icp_status`` is not ``ok``). Any column may name
another method of the same pair, ``column@method`` (``log1p(n_matches@crayon:aspanformer-removeego)``,
``icp_failed@pp+icp``): the evidence of every matcher the pair went through, joined on the pair.
A pose feature of a pair whose ICP did not run is null; it is imputed with the model's ``fill`` (the
worst value of that column among the training rows where ICP worked, :func:`failure_fill`) before any
transform. Any other missing or non-finite value is refused, naming the column and the method.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vpr_mcap.errors import InputError
from vpr_mcap.verifier.columns import (
    DIRECTION,
    FEATURE_COLUMNS,
    ICP_COLUMNS,
    ICP_FAILED_FEATURE,
    ICP_OK,
    NOT_FEATURES,
)

__all__ = ["Columns", "Feature", "parse_feature", "check_feature_name", "split_method", "icp_failed", "failure_fill",
           "feature_values", "design_matrix", "columns_of_rows"]

# name -> (N,) array: numeric columns as float64 with NaN for null; "icp_status" and "method" as object arrays.
Columns = Mapping[str, np.ndarray]

_COLUMN = r"\w+(?:@[\w+.:-]+)?"  # a column, optionally of another method of the pair (no "/" in method names)
_SPEC = re.compile(rf"^(?:log1p\((?P<log>{_COLUMN})\)|(?P<num>{_COLUMN})/(?P<den>{_COLUMN})|(?P<col>{_COLUMN}))$")


def split_method(name: str) -> tuple[str, str]:
    """``"n_matches@crayon:sift"`` -> ``("n_matches", "@crayon:sift")``; the row's own column has suffix ``""``."""
    column, at, method = name.partition("@")
    return column, at + method


@dataclass(frozen=True)
class Feature:
    """One parsed feature spec: how to compute it and which columns it reads."""

    spec: str
    transform: str  # "column", "log1p", "ratio" or "icp_failed"
    columns: tuple[str, ...]

    @property
    def direction(self) -> int:
        """+1 / -1 / 0: whether a larger value means more likely the same place (log1p and ratio follow the
        first column)."""
        base = ICP_FAILED_FEATURE if self.transform == "icp_failed" else split_method(self.columns[0])[0]
        return DIRECTION.get(base, 0)

    @property
    def methods(self) -> set[str]:
        """The other methods of the pair this feature reads (empty: the row's own)."""
        return {split_method(c)[1][1:] for c in self.columns if "@" in c}


def check_feature_name(name: str, source: str | Path) -> None:
    """Refuse anything but a measurement column or ``icp_failed``: the label, ground truth, outputs, identifiers."""
    if name in FEATURE_COLUMNS or name == ICP_FAILED_FEATURE:
        return
    if name in NOT_FEATURES:
        raise InputError(source, f"{name!r} cannot be a feature: {NOT_FEATURES[name]}")
    raise InputError(source, f"{name!r} cannot be a feature (an identifier or unknown column); feature columns: "
                             f"{', '.join(FEATURE_COLUMNS)}, {ICP_FAILED_FEATURE}, log1p(column), column/column")


def parse_feature(spec: str, source: str | Path = "--features") -> Feature:
    """Parse ``column``, ``log1p(column)``, ``a/b`` or ``icp_failed``; unknown columns and non-features refused."""
    m = _SPEC.match(spec.replace(" ", ""))
    if m is None:
        raise InputError(source, f"feature {spec!r}: expected column, log1p(column) or column/column")
    if m["log"]:
        feature = Feature(m.group(0), "log1p", (m["log"],))
    elif m["num"]:
        feature = Feature(m.group(0), "ratio", (m["num"], m["den"]))
    elif split_method(m["col"])[0] == ICP_FAILED_FEATURE:
        return Feature(m.group(0), "icp_failed", ("icp_status" + split_method(m["col"])[1],))
    else:
        feature = Feature(m.group(0), "column", (m["col"],))
    for name in feature.columns:
        if split_method(name)[0] == ICP_FAILED_FEATURE:
            raise InputError(source, f"feature {spec!r}: {ICP_FAILED_FEATURE} is 0/1 already, use it alone")
        check_feature_name(split_method(name)[0], source)
    return feature


def icp_failed(columns: Columns, method: str = "") -> np.ndarray:
    """(N,) bool: rows whose ICP did not run (icp_status present and not "ok"); ``method``: ``"@m"`` for method m's."""
    status = columns.get("icp_status" + method)
    if status is None:
        n = len(next(iter(columns.values()))) if columns else 0
        return np.zeros(n, dtype=bool)
    return np.array([s is not None and s != ICP_OK for s in status], dtype=bool)


def failure_fill(columns: Columns, features: Sequence[Feature]) -> dict[str, float]:
    """Per ICP column the features read: its largest (worst) value among the rows whose ICP succeeded.

    Where ICP succeeded on no training row the column is 0 throughout: a constant, which a model gives
    no weight, so the value (0) cannot matter.
    """
    fill = {}
    for name in dict.fromkeys(c for f in features for c in f.columns if split_method(c)[0] in ICP_COLUMNS):
        ok = ~icp_failed(columns, split_method(name)[1])
        values = np.asarray(columns[name], dtype=float)[ok] if name in columns else np.zeros(0)
        values = values[np.isfinite(values)]
        fill[name] = float(values.max()) if values.size else 0.0
    return fill


def _column(columns: Columns, name: str, fill: Mapping[str, float], source) -> np.ndarray:
    if name not in columns:
        raise InputError(source, f"no column {name!r} in the table")
    values = np.asarray(columns[name], dtype=float)
    if name in fill:
        values = np.where(icp_failed(columns, split_method(name)[1]) & np.isnan(values), fill[name], values)
    return values


def feature_values(columns: Columns, feature: Feature, fill: Mapping[str, float] | None = None,
                   source: str | Path = "<table>") -> np.ndarray:
    """(N,) values of one feature, failed-ICP nulls imputed with ``fill``; NaN where an input is missing."""
    if feature.transform == "icp_failed":
        status = columns.get(feature.columns[0])
        failed = icp_failed(columns, split_method(feature.columns[0])[1])
        known = status is not None and all(s is not None for s in status)
        return failed.astype(float) if known else np.full(len(failed), np.nan)
    raw = [_column(columns, name, fill or {}, source) for name in feature.columns]
    with np.errstate(invalid="ignore", divide="ignore"):
        if feature.transform == "log1p":
            return np.log1p(raw[0])
        if feature.transform == "ratio":
            return np.where(raw[1] == 0, 0.0, raw[0] / np.where(raw[1] == 0, 1.0, raw[1]))
    return raw[0]


def _culprit(columns: Columns, feature: Feature, bad: np.ndarray) -> str:
    """The input column missing where the feature is bad, else the feature itself (e.g. log1p of a negative)."""
    for name in feature.columns:
        if (name in columns and not name.startswith("icp_status")
                and not np.isfinite(np.asarray(columns[name], dtype=float)[bad]).all()):
            return name
    return feature.spec


def design_matrix(columns: Columns, features: Sequence[Feature], fill: Mapping[str, float] | None = None,
                  source: str | Path = "<table>") -> np.ndarray:
    """(N, len(features)) float64; failed-ICP nulls imputed with ``fill``; any other NaN/inf refused, naming
    column and method."""
    out = []
    for feature in features:
        values = feature_values(columns, feature, fill, source)
        bad = ~np.isfinite(values)
        if bad.any():
            name = _culprit(columns, feature, bad)
            methods = (sorted({str(m) for m in np.asarray(columns["method"], dtype=object)[bad]})
                       if "method" in columns else [])
            where = f" (method {', '.join(methods)})" if methods else ""
            raise InputError(source, f"column {name!r} has {int(bad.sum())} NaN/null/infinite value(s){where}; "
                                     "drop those rows or choose other features")
        out.append(values)
    return np.column_stack(out) if out else np.zeros((len(icp_failed(columns)), 0))


def columns_of_rows(rows: Sequence[Mapping[str, Any]], names: Sequence[str]) -> dict[str, np.ndarray]:
    """Columns (as :data:`Columns`) of dict rows such as :func:`vpr_mcap.verifier.rows.pair_rows` makes."""
    out: dict[str, np.ndarray] = {}
    for name in names:
        values = [row.get(name) for row in rows]
        if split_method(name)[0] in ("icp_status", "method"):
            out[name] = np.array(values, dtype=object)
        else:
            out[name] = np.array([np.nan if v is None else float(v) for v in values], dtype=float)
    return out
