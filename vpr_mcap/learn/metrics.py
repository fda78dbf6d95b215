"""Verification metrics exactly as ``shared/docs/metrics.md``: PR curve, step-wise AP, max-F1, R@100P.

Every number is computed at the distinct score thresholds, so tied pairs enter or leave together.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from sklearn.metrics import average_precision_score, precision_recall_curve

__all__ = ["PRCurve", "Scores", "pr_curve", "max_f1", "recall_at_100_precision", "score"]


@dataclass(frozen=True)
class PRCurve:
    """Precision and recall at each distinct threshold (highest recall first, as scikit-learn gives)."""

    precision: np.ndarray
    recall: np.ndarray
    thresholds: np.ndarray


@dataclass(frozen=True)
class Scores:
    """The three summary numbers of one method on one pair list, as fractions in [0, 1]."""

    f1: float
    ap: float
    r_at_100p: float
    n_positive: int
    n_negative: int

    def as_dict(self) -> dict:
        return asdict(self)


def _check(labels: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    labels = np.asarray(labels).astype(int).ravel()
    scores = np.asarray(scores, dtype=float).ravel()
    if labels.shape != scores.shape:
        raise ValueError(f"{labels.size} labels but {scores.size} scores")
    if not np.isin(labels, (0, 1)).all():
        raise ValueError("labels must be 0 or 1")
    if not (labels == 1).any():
        raise ValueError("no positive pairs: precision and recall are undefined")
    if not np.isfinite(scores).all():
        raise ValueError("scores contain NaN or infinity")
    return labels, scores


def pr_curve(labels: np.ndarray, scores: np.ndarray) -> PRCurve:
    """The PR curve at every distinct threshold; drops scikit-learn's appended (P=1, R=0) end point."""
    labels, scores = _check(labels, scores)
    precision, recall, thresholds = precision_recall_curve(labels, scores)
    # The last (precision 1, recall 0) entry belongs to no threshold: it is only there to close the plot.
    return PRCurve(precision=precision[:-1], recall=recall[:-1], thresholds=thresholds)


def max_f1(curve: PRCurve) -> float:
    """Maximum over thresholds of 2PR/(P+R) (0 where P+R = 0)."""
    p, r = curve.precision, curve.recall
    denominator = p + r
    f1 = np.divide(2 * p * r, denominator, out=np.zeros_like(p), where=denominator > 0)
    return float(f1.max()) if f1.size else 0.0


def recall_at_100_precision(curve: PRCurve) -> float:
    """Largest recall among thresholds whose precision is exactly 1.0; 0 when there is none."""
    perfect = curve.precision == 1.0
    return float(curve.recall[perfect].max()) if perfect.any() else 0.0


def score(labels: np.ndarray, scores: np.ndarray) -> Scores:
    """F1, AP (step-wise, ``average_precision_score``) and R@100P of one score list."""
    labels, scores = _check(labels, scores)
    curve = pr_curve(labels, scores)
    return Scores(
        f1=max_f1(curve),
        ap=float(average_precision_score(labels, scores)),
        r_at_100p=recall_at_100_precision(curve),
        n_positive=int((labels == 1).sum()),
        n_negative=int((labels == 0).sum()),
    )
