"""The paper's evaluation protocol: train the SVM of each geometric method on one pair list, test on others.

Baselines (methods without a model) are scored by match count; each method in ``svm_methods`` gets its
own linear SVM trained on ``train_list`` and is scored by its decision value on every ``test_lists``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

from vpr_mcap.learn.evaluate import Evaluation, evaluate
from vpr_mcap.learn.train import DEFAULT_FEATURES, LinearModel, SVMConfig, train

__all__ = ["Split", "ProtocolResult", "run_protocol", "EE5346_SPLITS", "EE5346_SVM_METHODS", "EE5346_PAPER_FEATURES"]

EE5346_SVM_METHODS = ("pp+icp", "pp+icp+yolo", "pp+icp+yolo+ransac")
# The paper's SVM input: the three published rows exactly as published (sentinels included).
EE5346_PAPER_FEATURES = ("n_matches", "published_sum_euler", "published_norm_t")


@dataclass(frozen=True)
class Split:
    """Train on ``train_list``, test on ``test_lists`` (the train list itself usually among them)."""

    name: str
    train_list: str
    test_lists: tuple[str, ...]


EE5346_SPLITS = (
    Split("Night", "Night-easy", ("Night-easy", "Night-diff")),
    Split("SunCloud", "SunCloud-easy", ("SunCloud-easy", "SunCloud-diff")),
)


@dataclass
class ProtocolResult:
    """All test-list results, plus the models trained for each split (keyed ``(split, method)``)."""

    evaluation: Evaluation = field(default_factory=Evaluation)
    models: dict[tuple[str, str], LinearModel] = field(default_factory=dict)


def run_protocol(table: pa.Table, splits: Sequence[Split] = EE5346_SPLITS,
                 svm_methods: Sequence[str] = EE5346_SVM_METHODS, features: Sequence[str] = DEFAULT_FEATURES,
                 config: SVMConfig | None = None, source: str | Path = "<table>") -> ProtocolResult:
    """Train per split and method, then evaluate every method on the split's test lists."""
    result = ProtocolResult()
    for split in splits:
        models = {m: train(table, features, m, [split.train_list], config, source) for m in svm_methods}
        result.models.update({(split.name, m): model for m, model in models.items()})
        evaluation = evaluate(table, models, pair_lists=list(split.test_lists), source=source)
        result.evaluation.results.update(evaluation.results)
        result.evaluation.skipped.extend(evaluation.skipped)
    return result
