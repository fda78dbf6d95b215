"""A trained verifier as plain numbers: load (validated), score, calibrated probability, accept/reject, save.

No scikit-learn here: ``annotate`` scores pairs with this module alone, and ``train`` builds a
:class:`Verifier` from a fitted estimator and scores with the same code, so a model reloaded from its
JSON gives bit-identical scores (JSON floats round-trip exactly).

- ``linear`` scorer (the paper's linear SVM, logistic regression): ``((x - mean) / scale) . coef + intercept``.
- ``trees`` scorer (gradient-boosted trees): ``baseline + sum of the leaf value each tree reaches``; a
  node sends ``x[feature] <= threshold`` left. Nodes are stored in pre-order (children after their
  parent), which the loader checks, so a crafted file cannot loop.
- ``probability = 1 / (1 + exp(-(a * score + b)))`` (Platt scaling fitted out of fold), and
  ``accepted = score >= threshold`` (chosen out of fold for a target precision, or by the decision rule
  that held across training lists: ``vpr_mcap.learn.decision``). With a ``reject_threshold`` (<= the
  threshold) the decision has three outcomes: ``accept`` (score >= threshold), ``reject`` (score <
  reject_threshold) and ``undecided`` between them; without one, accept or reject. A model without a
  threshold (the old ``vpr-mcap.linear-svm/1`` format) scores only.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal, overload

import numpy as np

from vpr_mcap.choices import VerifierKind
from vpr_mcap.config import parse_json
from vpr_mcap.errors import InputError
from vpr_mcap.io.atomic import atomic_output
from vpr_mcap.io.inputs import MiB, read_input
from vpr_mcap.verifier.columns import ACCEPT, ICP_COLUMNS, REJECT, UNDECIDED
from vpr_mcap.verifier.features import Columns, Feature, design_matrix, parse_feature, split_method

__all__ = ["FORMAT", "LEGACY_FORMAT", "KINDS", "Linear", "Trees", "Calibration", "Assessment", "Verifier",
           "load_verifier", "load_models", "read_json"]

FORMAT = "vpr-mcap.verifier/1"
MODEL_FILE_LIMIT = 256 * MiB  # a model records its training pairs: about 10 bytes a pair, 25 million pairs
LEGACY_FORMAT = "vpr-mcap.linear-svm/1"  # linear SVM without probability or threshold
KINDS = tuple(k.value for k in VerifierKind)  # the estimator that was trained; the scorer type follows from it


@dataclass
class Linear:
    """``((x - mean) / scale) . coef + intercept``."""

    mean: list[float]
    scale: list[float]
    coef: list[float]
    intercept: float

    def score(self, x: np.ndarray) -> np.ndarray:
        return ((x - np.asarray(self.mean)) / np.asarray(self.scale)) @ np.asarray(self.coef) + self.intercept


@dataclass
class Trees:
    """Additive trees; per tree parallel node lists, a leaf has ``feature`` -1."""

    baseline: float
    trees: list[dict[str, list]]  # each {"feature", "threshold", "left", "right", "value"}

    def score(self, x: np.ndarray) -> np.ndarray:
        total = np.full(len(x), self.baseline)
        rows = np.arange(len(x))
        for tree in self.trees:
            feature, threshold = np.asarray(tree["feature"]), np.asarray(tree["threshold"], dtype=float)
            left, right, value = (np.asarray(tree["left"]), np.asarray(tree["right"]),
                                  np.asarray(tree["value"], dtype=float))
            node = np.zeros(len(x), dtype=int)
            while True:
                inner = feature[node] >= 0
                if not inner.any():
                    break
                go_left = x[rows, np.maximum(feature[node], 0)] <= threshold[node]
                node = np.where(inner, np.where(go_left, left[node], right[node]), node)
            total = total + value[node]
        return total


@dataclass
class Calibration:
    """Platt scaling: ``probability = sigmoid(a * score + b)``, ``a > 0``."""

    a: float
    b: float

    def probability(self, score: np.ndarray) -> np.ndarray:
        z = self.a * np.asarray(score, dtype=float) + self.b
        return 0.5 * (1.0 + np.tanh(0.5 * z))  # = 1/(1+exp(-z)), without overflow for large |z|


@dataclass
class Assessment:
    """Per pair: the score, the calibrated probability (NaN without calibration), accepted (None without a
    threshold) and the decision (``accept`` / ``reject`` / ``undecided``; None without a threshold)."""

    score: np.ndarray
    probability: np.ndarray
    accepted: np.ndarray | None
    decision: np.ndarray | None = None


@dataclass
class Verifier:
    """A trained verifier for the rows of one method variant; ``name`` is how tables call it."""

    method: str
    kind: str
    features: list[str]
    scorer: Linear | Trees
    fill: dict[str, float] = field(default_factory=dict)  # ICP column -> value standing in for a failed ICP
    calibration: Calibration | None = None
    threshold: float | None = None  # accepted = score >= threshold
    target_precision: float | None = None
    reject_threshold: float | None = None  # rejected = score < reject_threshold (<= threshold); None: two-way
    decision_rule: str = ""  # how the thresholds were chosen (vpr_mcap.learn.decision), for people
    name: str = ""
    summary: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.name = self.name or self.method
        self._parsed = [parse_feature(f) for f in self.features]

    @property
    def parsed_features(self) -> list[Feature]:
        return self._parsed

    @property
    def inputs(self) -> list[str]:
        """Every method of the pair the features read: its own first, then the others by name."""
        return [self.method, *sorted(set().union(*(f.methods for f in self._parsed)) - {self.method})]

    def matrix(self, columns: Columns, source: str | Path = "<table>") -> np.ndarray:
        """The design matrix of ``columns`` for this model (its features, its fill)."""
        return design_matrix(columns, self._parsed, self.fill, source)

    def score_matrix(self, x: np.ndarray) -> np.ndarray:
        """Scores of a design matrix (higher = more likely the same place)."""
        return self.scorer.score(np.asarray(x, dtype=float))

    def score(self, columns: Columns, source: str | Path = "<table>") -> np.ndarray:
        """Scores of every row of ``columns``."""
        return self.score_matrix(self.matrix(columns, source))

    def assess_scores(self, score: np.ndarray) -> Assessment:
        """Probability and decision for given scores."""
        probability = (self.calibration.probability(score) if self.calibration
                       else np.full(len(score), np.nan))
        score = np.asarray(score)
        if self.threshold is None:
            return Assessment(score, probability, None)
        accepted = score >= self.threshold
        decision = np.where(accepted, ACCEPT, REJECT).astype(object)
        if self.reject_threshold is not None:
            decision[~accepted & (score >= self.reject_threshold)] = UNDECIDED
        return Assessment(score, probability, accepted, decision)

    def assess(self, columns: Columns, source: str | Path = "<table>") -> Assessment:
        """Score, probability and accept/reject of every row of ``columns``."""
        return self.assess_scores(self.score(columns, source))

    def to_json(self) -> dict:
        """The JSON payload (what :meth:`save` writes and :func:`load_verifier` reads)."""
        scorer = {"type": "linear" if isinstance(self.scorer, Linear) else "trees", **asdict(self.scorer)}
        three_way = {"reject_threshold": self.reject_threshold, "decision_rule": self.decision_rule}
        return {"format": FORMAT, "method": self.method, "name": self.name, "kind": self.kind,
                "features": list(self.features), "fill": dict(self.fill), "scorer": scorer,
                "calibration": asdict(self.calibration) if self.calibration else None,
                "threshold": self.threshold, "target_precision": self.target_precision,
                **(three_way if self.reject_threshold is not None else {}), "summary": self.summary}

    def save(self, target: str | Path) -> Path:
        """Write the model as JSON, atomically."""
        with atomic_output(target, "w") as (_tmp, handle):
            json.dump(self.to_json(), handle, indent=2)
            handle.write("\n")
        return Path(target)


# ------------------------------------------------------------------ loading and validation


def read_json(path: str | Path, what: str) -> object:
    """Parse a JSON file; NaN/Infinity literals, a key given twice, bad encoding and deep nesting are one-line
    InputErrors."""
    path = Path(path)

    def refuse_constant(name: str) -> None:
        raise ValueError(f"non-finite number {name}")

    data = read_input(path, f"{what} file", MODEL_FILE_LIMIT).data  # read once (a pipe works): provenance hashes it
    try:
        return parse_json(data.decode("utf-8"), parse_constant=refuse_constant)
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        raise InputError(path, f"not a {what} (invalid JSON: {exc})") from None
    except RecursionError:
        raise InputError(path, f"not a {what} (JSON nested too deeply)") from None


class _Fields:
    """Typed reads of one JSON object, each failure an InputError naming the file and the field."""

    def __init__(self, payload: dict, path: Path, prefix: str = "") -> None:
        self.payload, self.path, self.prefix = payload, path, prefix

    def fail(self, key: str, what: str) -> InputError:
        return InputError(self.path, f"model field {self.prefix + key!r} {what}")

    @overload
    def number(self, key: str, value: object = ..., optional: Literal[False] = False) -> float: ...
    @overload
    def number(self, key: str, value: object = ..., optional: bool = ...) -> float | None: ...

    def number(self, key: str, value: object = ..., optional: bool = False) -> float | None:
        value = self.payload.get(key) if value is ... else value
        if value is None and optional:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
            raise self.fail(key, f"must be a finite number, not {value!r}")
        return float(value)

    def numbers(self, key: str, n: int | None) -> list[float]:
        values = self.payload.get(key)
        if not isinstance(values, list) or (n is not None and len(values) != n):
            raise self.fail(key, f"must be a list of {n if n is not None else 'some'} numbers")
        return [self.number(f"{key}[{i}]", v) for i, v in enumerate(values)]

    def integers(self, key: str, n: int, low: int, high: int) -> list[int]:
        values = self.payload.get(key)
        if not isinstance(values, list) or len(values) != n or not all(
                isinstance(v, int) and not isinstance(v, bool) and low <= v < high for v in values):
            raise self.fail(key, f"must be a list of {n} integers in [{low}, {high})")
        return values

    def text(self, key: str) -> str:
        value = self.payload.get(key)
        if not isinstance(value, str) or not value:
            raise self.fail(key, "must be a non-empty string")
        return value

    @overload
    def obj(self, key: str, optional: Literal[False] = False) -> dict: ...
    @overload
    def obj(self, key: str, optional: bool = ...) -> dict | None: ...

    def obj(self, key: str, optional: bool = False) -> dict | None:
        value = self.payload.get(key)
        if value is None and optional:
            return None
        if not isinstance(value, dict):
            raise self.fail(key, "must be an object")
        return value


def _linear(f: _Fields, n: int) -> Linear:
    scale = f.numbers("scale", n)
    if any(v <= 0 for v in scale):
        raise f.fail("scale", f"must be positive, found {min(scale)!r}")
    return Linear(mean=f.numbers("mean", n), scale=scale, coef=f.numbers("coef", n), intercept=f.number("intercept"))


def _trees(f: _Fields, n_features: int) -> Trees:
    trees = f.payload.get("trees")
    if not isinstance(trees, list) or not trees:
        raise f.fail("trees", "must be a non-empty list")
    out = []
    for i, tree in enumerate(trees):
        if not isinstance(tree, dict) or not isinstance(tree.get("value"), list) or not tree["value"]:
            raise f.fail(f"trees[{i}]", "must be an object with non-empty node lists")
        t = _Fields(tree, f.path, f"{f.prefix}trees[{i}].")
        n = len(tree["value"])
        feature = t.integers("feature", n, -1, n_features)
        left, right = t.integers("left", n, 0, n), t.integers("right", n, 0, n)
        for node in range(n):
            if feature[node] >= 0 and not (left[node] > node and right[node] > node):
                raise t.fail("left", f"node {node}: children must come after their parent (pre-order)")
        out.append({"feature": feature, "threshold": t.numbers("threshold", n), "left": left, "right": right,
                    "value": t.numbers("value", n)})
    return Trees(baseline=f.number("baseline"), trees=out)


def _from_legacy(payload: dict) -> dict:
    """The old linear-SVM JSON as the current payload (no calibration, no threshold)."""
    scorer = {"type": "linear", **{k: payload.get(k) for k in ("mean", "scale", "coef", "intercept")}}
    return {**payload, "kind": "svm", "scorer": scorer, "calibration": None, "threshold": None}


def load_verifier(path: str | Path) -> Verifier:
    """Load and validate a model JSON (plain numbers; nothing is executed).

    Every number must be finite, vectors as long as the feature list, every scale positive, tree
    nodes in pre-order, the calibration slope positive, and every feature one ``train`` accepts; a
    crafted or damaged file is refused here, not turned into NaN or infinite scores later.
    """
    path = Path(path)
    payload = read_json(path, "vpr-mcap model")
    if isinstance(payload, dict) and payload.get("format") == LEGACY_FORMAT:
        payload = _from_legacy(payload)
    if not isinstance(payload, dict) or payload.get("format") not in (FORMAT, LEGACY_FORMAT):
        raise InputError(path, f"not a vpr-mcap model (expected format {FORMAT!r})")
    f = _Fields(payload, path)
    method, kind = f.text("method"), f.text("kind")
    if kind not in KINDS:
        raise f.fail("kind", f"must be one of {', '.join(KINDS)}, not {kind!r}")
    features = payload.get("features")
    if not isinstance(features, list) or not features or not all(isinstance(x, str) for x in features):
        raise f.fail("features", "must be a non-empty list of feature specs")
    for spec in features:
        parse_feature(spec, path)
    scorer_payload = f.obj("scorer")
    s = _Fields(scorer_payload, path, "scorer.")
    scorer = {"linear": lambda: _linear(s, len(features)), "trees": lambda: _trees(s, len(features))}.get(
        str(scorer_payload.get("type")))
    if scorer is None:
        raise s.fail("type", "must be 'linear' or 'trees'")
    fill = payload.get("fill", {})
    if not isinstance(fill, dict) or any(split_method(k)[0] not in ICP_COLUMNS for k in fill):
        raise f.fail("fill", f"must map ICP columns ({', '.join(ICP_COLUMNS)}) to numbers")
    calibration = f.obj("calibration", optional=True)
    if calibration is not None:
        c = _Fields(calibration, path, "calibration.")
        calibration = Calibration(a=c.number("a"), b=c.number("b"))
        if calibration.a <= 0:
            raise c.fail("a", "must be positive (a higher score must mean a higher probability)")
    target = f.number("target_precision", optional=True)
    if target is not None and not 0 < target <= 1:
        raise f.fail("target_precision", "must be in (0, 1]")
    summary = payload.get("summary", {})
    if not isinstance(summary, dict):
        raise f.fail("summary", "must be an object")
    name = payload.get("name") or method
    if not isinstance(name, str):
        raise f.fail("name", "must be a string")
    threshold = f.number("threshold", optional=True)
    reject = f.number("reject_threshold", optional=True)
    if reject is not None and (threshold is None or reject > threshold):
        raise f.fail("reject_threshold", f"must be at most the threshold ({threshold!r}), not {reject!r}")
    rule = payload.get("decision_rule") or ""
    if not isinstance(rule, str):
        raise f.fail("decision_rule", "must be a string")
    return Verifier(method=method, kind=kind, features=list(features), scorer=scorer(),
                    fill={k: f.number(f"fill.{k}", v) for k, v in fill.items()}, calibration=calibration,
                    threshold=threshold, target_precision=target, name=name, summary=summary,
                    reject_threshold=reject, decision_rule=rule)


def load_models(paths: Sequence[str | Path]) -> dict[str, tuple[Verifier, Path]]:
    """Every model JSON of ``paths`` (a folder: each ``*.json`` in it), by model name with the file it came from;
    two models of one name are an error."""
    empty = [p for p in map(Path, paths) if p.is_dir() and not any(p.glob("*.json"))]
    if empty:  # else every method would be scored by its match count, as if no --model had been given
        raise InputError(empty[0], "no model files (*.json) in this folder ('vpr-mcap train -o FOLDER' writes them)")
    files = [f for p in map(Path, paths) for f in (sorted(p.glob("*.json")) if p.is_dir() else [p])]
    models: dict[str, tuple[Verifier, Path]] = {}
    for f in files:
        model = load_verifier(f)
        if model.name in models:
            raise InputError(f, f"a second model named {model.name!r} (the first: {models[model.name][1]})")
        models[model.name] = (model, f)
    return models
