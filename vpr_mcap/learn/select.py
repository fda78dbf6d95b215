"""Choosing a verifier by cross-validation inside the training lists only (the cross-traversal protocol).

The candidate grid (:data:`VERIFIER_GRID`) and the criterion are fixed here, in code, before any test
list is scored: every candidate (feature set x kind x hyper-parameters) is scored by grouped,
stratified k-fold cross-validation on the training rows (folds grouped by query image, repeated with
several seeds), and the one with the best mean of (AP + R@100P) / 2 over all folds wins; ties go to the
earlier, simpler candidate. The winner is then refitted on all training rows (``train``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vpr_mcap.choices import VerifierKind
from vpr_mcap.io.atomic import atomic_output
from vpr_mcap.learn import metrics
from vpr_mcap.learn.train import TrainConfig, fold_scores, grouped_folds
from vpr_mcap.verifier import Columns
from vpr_mcap.verifier.features import parse_feature

__all__ = ["Candidate", "CandidateResult", "FEATURE_SETS", "VERIFIER_GRID", "fused_feature_sets", "grid",
           "cross_validate", "select", "write_selection"]

# Named feature sets on the rows of the full variant (M+icp+yolo+ransac): its RANSAC count and ICP,
# plus the counts of the earlier stages that every row carries.
FEATURE_SETS = {
    "paper": ("n_matches", "sum_euler_deg", "norm_t_m"),
    "paper+failed": ("n_matches", "sum_euler_deg", "norm_t_m", "icp_failed"),
    "log": ("log1p(n_matches)", "log1p(sum_euler_deg)", "log1p(norm_t_m)", "icp_failed"),
    "log+stages": ("log1p(n_matches)", "log1p(sum_euler_deg)", "log1p(norm_t_m)", "icp_failed",
                   "log1p(n_matches_raw)", "n_matches_ransac/n_matches_dynamic", "n_matches_dynamic/n_matches_raw"),
}


@dataclass(frozen=True)
class Candidate:
    """One point of the grid: a named feature set and a training configuration."""

    feature_set: str
    features: tuple[str, ...]
    config: TrainConfig

    @property
    def label(self) -> str:
        return f"{self.feature_set}, {self.config.describe()}"


def fused_feature_sets(count_methods: Sequence[str],
                       stage_methods: Sequence[str] = ("sift", "orb")) -> dict[str, tuple[str, ...]]:
    """Feature sets with the evidence of other methods of the pair: ``log`` and ``log+stages`` each plus
    log1p of every ``count_methods`` count, and ``counts``: log1p of every count the pair has (the full
    variant's stages, ``stage_methods`` and ``count_methods``)."""
    others = tuple(f"log1p(n_matches@{m})" for m in count_methods)
    stages = ("log1p(n_matches)", "log1p(n_matches_raw)", "log1p(n_matches_dynamic)",
              *(f"log1p(n_matches@{m})" for m in stage_methods))
    return {"log+counts": FEATURE_SETS["log"] + others, "log+stages+counts": FEATURE_SETS["log+stages"] + others,
            "counts": stages + others}


def grid(feature_sets: dict[str, tuple[str, ...]]) -> tuple[Candidate, ...]:
    """Every feature set with each estimator: svm and logistic at C 0.01-10, three monotone boosted settings."""
    configs = ([TrainConfig(kind=VerifierKind.SVM, C=c) for c in (0.01, 0.1, 1.0, 10.0)]
               + [TrainConfig(kind=VerifierKind.LOGISTIC, C=c) for c in (0.01, 0.1, 1.0, 10.0)]
               + [TrainConfig(kind=VerifierKind.GBM, max_depth=d, max_iter=n, learning_rate=lr)
                  for d, n, lr in ((2, 100, 0.1), (3, 100, 0.05), (3, 300, 0.05))])
    return tuple(Candidate(name, features, config) for name, features in feature_sets.items() for config in configs)


VERIFIER_GRID = grid(FEATURE_SETS)
CV_FOLDS, CV_SEEDS = 5, (0, 1)


@dataclass
class CandidateResult:
    """A candidate's per-fold AP and R@100P and the criterion they give."""

    candidate: Candidate
    fold_ap: list[float] = field(default_factory=list)
    fold_r_at_100p: list[float] = field(default_factory=list)

    @property
    def criterion(self) -> float:
        return float((np.mean(self.fold_ap) + np.mean(self.fold_r_at_100p)) / 2)

    def as_dict(self) -> dict:
        c = self.candidate
        return {"feature_set": c.feature_set, "features": list(c.features), "estimator": c.config.describe(),
                "cv_ap": float(np.mean(self.fold_ap)), "cv_r_at_100p": float(np.mean(self.fold_r_at_100p)),
                "criterion": self.criterion, "n_folds": len(self.fold_ap)}


def cross_validate(candidate: Candidate, columns: Columns, y: np.ndarray, groups: np.ndarray,
                   folds: Sequence[tuple[np.ndarray, np.ndarray]], source: str = "<table>") -> CandidateResult:
    """Score one candidate on every fold: AP and R@100P of each held-out fold's own model scores."""
    features = [parse_feature(f, source) for f in candidate.features]
    result = CandidateResult(candidate)
    for fold in folds:
        scores = fold_scores(columns, y, features, candidate.config, [fold], source)
        test = fold[1]
        s = metrics.score(y[test], scores[test])
        result.fold_ap.append(s.ap)
        result.fold_r_at_100p.append(s.r_at_100p)
    return result


def select(columns: Columns, y: np.ndarray, groups: np.ndarray, grid: Sequence[Candidate] = VERIFIER_GRID,
           n_folds: int = CV_FOLDS, seeds: Sequence[int] = CV_SEEDS, source: str = "<table>") -> list[CandidateResult]:
    """Every candidate cross-validated on the same folds; the best first (stable: ties keep grid order)."""
    folds = [fold for seed in seeds for fold in grouped_folds(y, groups, n_folds, seed)]
    results = [cross_validate(c, columns, y, groups, folds, source) for c in grid]
    return sorted(results, key=lambda r: -r.criterion)


def write_selection(selections: dict[str, list[CandidateResult]], out_dir: str | Path, top: int = 10) -> list[Path]:
    """``cv.json`` (every candidate's CV numbers per split) and ``cv.md`` (the best ``top`` per split)."""
    out_dir = Path(out_dir)
    with atomic_output(out_dir / "cv.json", "w") as (_tmp, handle):
        json.dump({split: [r.as_dict() for r in ranking] for split, ranking in selections.items()}, handle, indent=2)
        handle.write("\n")
    lines = [f"# Verifier chosen by cross-validation inside the training lists\n\n{CV_FOLDS}-fold, grouped by "
             f"query image, stratified, seeds {', '.join(map(str, CV_SEEDS))}; criterion mean (AP + R@100P) / 2 "
             "over the folds; percent.\n"]
    for split, ranking in selections.items():
        traversal, _, name = split.partition(" ")
        title = f"{name or 'pp+verifier'}, trained on the {traversal} lists"
        lines += [f"\n**{title}** ({len(ranking)} candidates, best {min(top, len(ranking))}):\n",
                  "| rank | features | estimator | CV AP | CV R@100P | criterion |", "|---:|---|---|---:|---:|---:|"]
        for rank, r in enumerate(ranking[:top], start=1):
            d = r.as_dict()
            lines.append(f"| {rank} | {d['feature_set']} | {d['estimator']} | {100 * d['cv_ap']:.1f} | "
                         f"{100 * d['cv_r_at_100p']:.1f} | {100 * d['criterion']:.1f} |")
    with atomic_output(out_dir / "cv.md", "w") as (_tmp, handle):
        handle.write("\n".join(lines) + "\n")
    return [out_dir / "cv.json", out_dir / "cv.md"]
