"""Evaluation protocols on pair lists: train on some lists, test on others.

- ``paper`` (:data:`EE5346_SPLITS`): the paper's. Baselines (methods without a model) are scored by
  match count; each method in ``svm_methods`` gets its own linear SVM trained on the ``easy`` list of
  a traversal pair and is tested on its ``easy`` and ``diff`` lists.
- ``cross`` (:data:`EE5346_CROSS_SPLITS`): train on both lists of one reference traversal, test on
  both lists of the other. Besides the paper's SVMs (trained on the training lists), a verifier is
  chosen by cross-validation inside the training lists only (``vpr_mcap.learn.select``), refitted on
  them and tested under the name ``pp+verifier``. No test list is looked at before its test.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

from vpr_mcap.learn.evaluate import Evaluation, evaluate
from vpr_mcap.learn.schema import column_as_float
from vpr_mcap.learn.select import VERIFIER_GRID, Candidate, CandidateResult, select
from vpr_mcap.learn.train import DEFAULT_FEATURES, TrainConfig, select_rows, table_columns, train
from vpr_mcap.verifier import Verifier
from vpr_mcap.verifier.features import parse_feature

__all__ = ["Split", "VerifierSearch", "ProtocolResult", "run_protocol", "EE5346_SPLITS", "EE5346_CROSS_SPLITS",
           "EE5346_SVM_METHODS", "EE5346_PAPER_FEATURES", "EE5346_VERIFIER"]

EE5346_SVM_METHODS = ("pp+icp", "pp+icp+yolo", "pp+icp+yolo+ransac")
# The paper's SVM input: the three published rows exactly as published (sentinels included).
EE5346_PAPER_FEATURES = ("n_matches", "published_sum_euler", "published_norm_t")


@dataclass(frozen=True)
class Split:
    """Train on ``train_lists``, test on ``test_lists``; ``name`` prefixes the split's model files."""

    name: str
    train_lists: tuple[str, ...]
    test_lists: tuple[str, ...]


EE5346_SPLITS = (
    Split("Night", ("Night-easy",), ("Night-easy", "Night-diff")),
    Split("SunCloud", ("SunCloud-easy",), ("SunCloud-easy", "SunCloud-diff")),
)
EE5346_CROSS_SPLITS = (  # named by the training traversal; ordered so the test lists come out as in the paper
    Split("SunCloud", ("SunCloud-easy", "SunCloud-diff"), ("Night-easy", "Night-diff")),
    Split("Night", ("Night-easy", "Night-diff"), ("SunCloud-easy", "SunCloud-diff")),
)


@dataclass(frozen=True)
class VerifierSearch:
    """Which rows the chosen verifier scores, what tables call it, and the grid it is chosen from."""

    method: str
    name: str
    grid: tuple[Candidate, ...] = VERIFIER_GRID


EE5346_VERIFIER = VerifierSearch("pp+icp+yolo+ransac", "pp+verifier")


@dataclass
class ProtocolResult:
    """Test-list results, the models trained per split (keyed ``(split, name)``) and each split's CV ranking."""

    evaluation: Evaluation = field(default_factory=Evaluation)
    models: dict[tuple[str, str], Verifier] = field(default_factory=dict)
    selections: dict[str, list[CandidateResult]] = field(default_factory=dict)


def _choose(table: pa.Table, split: Split, search: VerifierSearch, source: str | Path) -> tuple[Verifier, list]:
    """Cross-validate the grid on the split's training rows only; refit the winner on all of them."""
    rows = select_rows(table, search.method, list(split.train_lists), labelled=True)
    parsed = [parse_feature(f, source) for c in search.grid for f in c.features]
    y = column_as_float(rows, "label").astype(int)
    groups = rows.column("query_timestamp").to_numpy()
    ranking = select(table_columns(rows, parsed), y, groups, search.grid, source=str(source))
    best = ranking[0].candidate
    model = train(table, best.features, search.method, list(split.train_lists), best.config, source, search.name)
    model.summary["chosen_by"] = {"cv": ranking[0].as_dict(), "n_candidates": len(ranking)}
    return model, ranking


def run_protocol(table: pa.Table, splits: Sequence[Split] = EE5346_SPLITS,
                 svm_methods: Sequence[str] = EE5346_SVM_METHODS, features: Sequence[str] = DEFAULT_FEATURES,
                 config: TrainConfig | None = None, source: str | Path = "<table>",
                 verifier: VerifierSearch | None = None) -> ProtocolResult:
    """Per split: train the SVM of each method (and choose a verifier), then evaluate on the split's test lists."""
    result = ProtocolResult()
    for split in splits:
        models = {m: train(table, features, m, list(split.train_lists), config, source) for m in svm_methods}
        if verifier is not None:
            models[verifier.name], result.selections[split.name] = _choose(table, split, verifier, source)
        result.models.update({(split.name, name): model for name, model in models.items()})
        # a split whose test lists are its training lists (the paper's easy lists) is in-sample by design: labelled
        evaluation = evaluate(table, models, pair_lists=list(split.test_lists), source=source, in_sample="label")
        result.evaluation.results.update(evaluation.results)
        result.evaluation.skipped.extend(evaluation.skipped)
    return result
