"""Evaluation protocols on pair lists: train on some lists, test on others.

- ``paper`` (:data:`EE5346_SPLITS`): the paper's. Baselines (methods without a model) are scored by
  match count; each method in ``svm_methods`` gets its own linear SVM trained on the ``easy`` list of
  a traversal pair and is tested on its ``easy`` and ``diff`` lists.
- ``cross`` (:data:`EE5346_CROSS_SPLITS`): train on both lists of one reference traversal, test on
  both lists of the other. Besides the paper's SVMs (trained on the training lists), each verifier
  search (:data:`EE5346_VERIFIERS`: ``pp+verifier`` on the paper's PP features, ``pp+crayon+verifier``
  also on the published counts of the ``crayon`` source) is chosen by cross-validation inside the
  training lists only (``vpr_mcap.learn.select``); its decision rule (accept / reject / undecided,
  ``vpr_mcap.learn.decision``) by leaving one training list out; then it is refitted on all training
  lists. No test list is looked at before its test.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

from vpr_mcap.choices import Protocol
from vpr_mcap.learn.decision import (
    DECISION_RULES,
    DecisionRule,
    RuleCheck,
    RuleChoice,
    check_rule,
    choose_rule,
    fold_spread,
    rule_thresholds,
    write_rule_choices,
)
from vpr_mcap.learn.evaluate import Evaluation, evaluate, write_report
from vpr_mcap.learn.schema import column_as_float
from vpr_mcap.learn.select import (
    VERIFIER_GRID,
    Candidate,
    CandidateResult,
    fused_feature_sets,
    grid,
    select,
    write_selection,
)
from vpr_mcap.learn.train import (
    DEFAULT_FEATURES,
    TrainConfig,
    fold_scores,
    grouped_folds,
    select_rows,
    table_columns,
    train,
)
from vpr_mcap.verifier import Verifier
from vpr_mcap.verifier.features import parse_feature

__all__ = ["Split", "VerifierSearch", "ProtocolResult", "run_protocol", "leave_one_list_out", "EE5346_SPLITS",
           "EE5346_CROSS_SPLITS", "EE5346_SVM_METHODS", "EE5346_PAPER_FEATURES", "EE5346_VERIFIER",
           "EE5346_COUNT_METHODS", "EE5346_FUSED_VERIFIER", "EE5346_VERIFIERS", "Reproduction", "reproduce_ee5346"]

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
    """Which rows the chosen verifier scores, what tables call it, the grid it is chosen from and the
    decision rules its thresholds are chosen from (empty: the two-way operating threshold)."""

    method: str
    name: str
    grid: tuple[Candidate, ...] = VERIFIER_GRID
    rules: tuple[DecisionRule, ...] = DECISION_RULES


EE5346_VERIFIER = VerifierSearch("pp+icp+yolo+ransac", "pp+verifier")
# The counts published by the crayon source (vpr_mcap.importers.ee5346_sources) beside the paper's features.
EE5346_COUNT_METHODS = ("crayon:sift", "crayon:orb", "crayon:aspanformer", "crayon:aspanformer-removeego",
                        "crayon:aspanformer-removeego-bgmask")
EE5346_FUSED_VERIFIER = VerifierSearch("pp+icp+yolo+ransac", "pp+crayon+verifier",
                                       grid(fused_feature_sets(EE5346_COUNT_METHODS)))
EE5346_VERIFIERS = (EE5346_VERIFIER, EE5346_FUSED_VERIFIER)


@dataclass
class ProtocolResult:
    """Test-list results, the models trained per split (keyed ``(split, name)``) and each split's CV ranking."""

    evaluation: Evaluation = field(default_factory=Evaluation)
    models: dict[tuple[str, str], Verifier] = field(default_factory=dict)
    selections: dict[str, list[CandidateResult]] = field(default_factory=dict)  # "<split>" or "<split> <name>"
    rules: dict[tuple[str, str], RuleChoice] = field(default_factory=dict)


def leave_one_list_out(table: pa.Table, candidate: Candidate, method: str, lists: Sequence[str],
                       rules: Sequence[DecisionRule], source: str | Path = "<table>") -> list[RuleCheck]:
    """Every rule checked on each list of ``lists`` by ``candidate`` fitted on each other list alone."""
    parsed = [parse_feature(f, source) for f in candidate.features]
    checks = []
    for fitted_on in lists:
        model = train(table, candidate.features, method, [fitted_on], candidate.config, source)
        rows = select_rows(table, method, [fitted_on], labelled=True)
        y = column_as_float(rows, "label").astype(int)
        folds = grouped_folds(y, rows.column("query_timestamp").to_numpy(), candidate.config.folds,
                              candidate.config.seed)
        oof = fold_scores(table_columns(rows, parsed, table), y, parsed, candidate.config, folds, source)
        spread = fold_spread(oof, y, folds)
        for held_out in (name for name in lists if name != fitted_on):
            test = select_rows(table, method, [held_out], labelled=True)
            scores = model.score(table_columns(test, parsed, table), source)
            labels = column_as_float(test, "label").astype(int)
            for rule in rules:
                thresholds = rule_thresholds(rule, oof, y, model.calibration, spread)
                checks.append(check_rule(rule, f"{fitted_on} -> {held_out}", scores, labels, thresholds))
    return checks


def _choose(table: pa.Table, split: Split, search: VerifierSearch,
            source: str | Path) -> tuple[Verifier, list, RuleChoice | None]:
    """Cross-validate the grid on the split's training rows only, choose the decision rule by leaving one
    training list out, and refit the winner on all of them."""
    rows = select_rows(table, search.method, list(split.train_lists), labelled=True)
    parsed = [parse_feature(f, source) for c in search.grid for f in c.features]
    y = column_as_float(rows, "label").astype(int)
    groups = rows.column("query_timestamp").to_numpy()
    ranking = select(table_columns(rows, parsed, table), y, groups, search.grid, source=str(source))
    best = ranking[0].candidate
    choice = None
    if search.rules and len(split.train_lists) > 1:
        choice = choose_rule(leave_one_list_out(table, best, search.method, split.train_lists, search.rules, source),
                             search.rules)
    model = train(table, best.features, search.method, list(split.train_lists), best.config, source, search.name,
                  rule=choice.rule if choice else None)
    model.summary["chosen_by"] = {"cv": ranking[0].as_dict(), "n_candidates": len(ranking)}
    if choice:
        model.summary["decision_rule"] = choice.as_dict()
    model.summary["inputs"] = model.inputs
    return model, ranking, choice


def run_protocol(table: pa.Table, splits: Sequence[Split] = EE5346_SPLITS,
                 svm_methods: Sequence[str] = EE5346_SVM_METHODS, features: Sequence[str] = DEFAULT_FEATURES,
                 config: TrainConfig | None = None, source: str | Path = "<table>",
                 verifiers: Sequence[VerifierSearch] = ()) -> ProtocolResult:
    """Per split: train the SVM of each method (and choose each verifier), then evaluate on the split's test lists."""
    result = ProtocolResult()
    for split in splits:
        models = {m: train(table, features, m, list(split.train_lists), config, source) for m in svm_methods}
        for search in verifiers:
            key = split.name if search is verifiers[0] else f"{split.name} {search.name}"
            models[search.name], result.selections[key], choice = _choose(table, split, search, source)
            if choice:
                result.rules[(split.name, search.name)] = choice
        result.models.update({(split.name, name): model for name, model in models.items()})
        # a split whose test lists are its training lists (the paper's easy lists) is in-sample by design: labelled
        evaluation = evaluate(table, models, pair_lists=list(split.test_lists), source=source, in_sample="label")
        result.evaluation.results.update(evaluation.results)
        result.evaluation.skipped.extend(evaluation.skipped)
    return result


@dataclass
class Reproduction:
    """The test-list results of a reproduction and every file it wrote (models, report, CV ranking)."""

    evaluation: Evaluation
    written: list[Path]


def reproduce_ee5346(table: pa.Table, out_dir: str | Path, protocol: Protocol = Protocol.PAPER,
                     config: TrainConfig | None = None, source: str | Path = "<table>",
                     progress: Callable[[str, int, int | None], None] | None = None) -> Reproduction:
    """The EE5346 pair lists (``table``: the published features, imported) under ``protocol``, written into
    ``out_dir``: ``models/<split>_<name>.json``, the report (``results.md``, PR figures) and, for ``cross``, the
    verifiers' cross-validation (``cv.json``, ``cv.md``) and decision rules. ``progress(step, done, total)``: the
    protocol, 0 then 1."""
    out_dir = Path(out_dir)
    cross = protocol == Protocol.CROSS
    tick = progress or (lambda *_: None)
    tick(f"{protocol} protocol", 0, None)
    result = run_protocol(table, EE5346_CROSS_SPLITS if cross else EE5346_SPLITS, features=EE5346_PAPER_FEATURES,
                          config=config, source=source, verifiers=EE5346_VERIFIERS if cross else ())
    written = [model.save(out_dir / "models" / f"{split}_{name}.json")
               for (split, name), model in result.models.items()]
    title = ("EE5346: cross-traversal protocol on the published features" if cross
             else "EE5346: the paper's protocol on its published features")
    written += write_report(result.evaluation, out_dir, title=title)
    if result.selections:
        written += write_selection(result.selections, out_dir)
    if result.rules:
        written += write_rule_choices(result.rules, out_dir)
    tick(f"{protocol} protocol", 1, 1)
    return Reproduction(result.evaluation, written)
