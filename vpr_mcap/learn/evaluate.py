"""Score every method on every pair list: F1, AP, R@100P, PR curves; tables in percent, one decimal.

A method with a trained model (``train``) is scored by the model (the SVM decision value, or another
verifier's score); any other method by its ``n_matches`` (the paper's baselines). Unlabelled rows (label -1)
are left out; a pair list with no labelled rows is skipped and named in ``skipped``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from vpr_mcap.errors import InputError
from vpr_mcap.io.atomic import atomic_output
from vpr_mcap.learn import heldout, metrics
from vpr_mcap.learn.labels import column_label
from vpr_mcap.learn.schema import column_as_float, read_table
from vpr_mcap.learn.train import select_rows, table_columns
from vpr_mcap.verifier import Verifier
from vpr_mcap.verifier.columns import ACCEPT, UNDECIDED
from vpr_mcap.verifier.model import load_models

log = logging.getLogger(__name__)

__all__ = ["DecisionCounts", "MethodResult", "Evaluation", "baseline_column", "evaluate", "markdown_tables",
           "write_report", "as_percent_rows", "METRIC_NAMES", "IN_SAMPLE_POLICIES", "column_label", "list_heading",
           "load_models", "EvaluationReport", "evaluate_files"]

METRIC_NAMES = {"f1": "F1", "ap": "AP", "r_at_100p": "R@100P"}
DECISION_NAMES = {"accepted": "accepted", "false_accepts": "false accepts", "undecided": "undecided"}


@dataclass(frozen=True)
class DecisionCounts:
    """What a verifier with a decision rule decided on one list: pairs accepted, of them wrong, undecided."""

    accepted: int
    false_accepts: int
    undecided: int

    @classmethod
    def of(cls, decision: np.ndarray, labels: np.ndarray) -> DecisionCounts:
        accepted = decision == ACCEPT
        return cls(int(accepted.sum()), int((accepted & (labels == 0)).sum()), int((decision == UNDECIDED).sum()))


IN_SAMPLE_POLICIES = ("refuse", "label")


@dataclass
class MethodResult:
    """One method on one pair list."""

    method: str
    pair_list: str
    scored_by: str  # the model's kind ("svm", "logistic", "gbm"), "n_matches" or "pair_score"
    scores: metrics.Scores
    curve: metrics.PRCurve
    decisions: DecisionCounts | None = None  # a verifier with a decision rule (three outcomes)
    in_sample: int = 0  # pairs scored that its model was trained on (in_sample="label" only; else none)

    def as_dict(self) -> dict:
        out = {"method": self.method, "pair_list": self.pair_list, "scored_by": self.scored_by,
               "in_sample_pairs": self.in_sample, **self.scores.as_dict()}
        return {**out, **asdict(self.decisions)} if self.decisions else out


@dataclass
class Evaluation:
    """Results per pair list, methods in table order; ``held_out``: the lists scored on the part a model's
    ``train --holdout`` held out (list -> pairs scored, pairs of the list)."""

    results: dict[str, list[MethodResult]] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    held_out: dict[str, tuple[int, int]] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"pair_lists": {name: [r.as_dict() for r in rows] for name, rows in self.results.items()},
                "skipped_pair_lists": self.skipped,
                "held_out": {name: {"pairs": n, "of": total} for name, (n, total) in self.held_out.items()}}

    @property
    def in_sample(self) -> bool:
        return any(r.in_sample for rows in self.results.values() for r in rows)


def _ordered_unique(values: list) -> list:
    return list(dict.fromkeys(v for v in values if v is not None))


def _held_out_part(models: Mapping[str, Verifier], rows: pa.Table, pair_list: str,
                   source: str | Path) -> pa.Table | None:
    """The rows of one pair list in the part the models' ``train --holdout`` held out, or None when no model
    held out part of this list; models that disagree on where it starts are refused."""
    found = {}
    for name, model in models.items():
        mask = heldout.holdout_rows(model.summary.get("training"), rows)
        if mask is not None:
            found[name] = mask
    if not found:
        return None
    first, *others = found.values()
    if any(not np.array_equal(first, other) for other in others):
        raise InputError(source, f"the models {sorted(found)} held out different parts of pair list {pair_list!r} "
                                 "(trained with different --holdout): evaluate them separately")
    return rows.filter(pa.array(first))


def _in_sample_error(source: str | Path, name: str, pair_list: str, n: int, total: int) -> InputError:
    return InputError(source, f"model {name!r} was trained on {n} of the {total} labelled pairs of pair list "
                              f"{pair_list!r}, so scores there are its fit, not a test; evaluate lists it was not "
                              "trained on (--pair-lists), train with --holdout, or pass --in-sample to score them "
                              "marked in-sample")


def evaluate(table: pa.Table, models: Mapping[str, Verifier] | None = None,
             methods: list[str] | None = None, pair_lists: list[str] | None = None,
             source: str | Path = "<table>", in_sample: str = "refuse") -> Evaluation:
    """Evaluate ``methods`` (default: all, in file order) and every model on ``pair_lists`` (default: all).

    ``models`` are keyed by their name: a model named like a method scores that method's rows in its
    place (the paper's SVMs); any other (``pp+verifier``) is an extra entry, after the methods, scoring
    the rows of its own ``method``.

    No model is scored on the pairs it was trained on without saying so (:mod:`vpr_mcap.learn.heldout`): a list
    that a model's ``train --holdout`` split is scored on its held-out part only (every method, so the columns
    compare); any other pair a model was fitted on is refused (``in_sample="refuse"``, an :class:`InputError`
    naming the model, the list and the way out) or scored and counted in ``MethodResult.in_sample``
    (``"label"``: the paper's protocol tests on its training lists).
    """
    if in_sample not in IN_SAMPLE_POLICIES:
        raise ValueError(f"in_sample must be one of {IN_SAMPLE_POLICIES}, not {in_sample!r}")
    models = dict(models or {})
    for name, model in models.items():
        if "training" not in model.summary:
            log.warning("model %r records no training pairs (trained by an older vpr-mcap): whether it is scored on "
                        "pairs it was trained on cannot be checked; train it again", name)
    methods = methods or _ordered_unique(table.column("method").to_pylist())
    pair_lists = pair_lists or _ordered_unique(table.column("pair_list").to_pylist())
    unknown = sorted({m.method for m in models.values()} - set(methods))
    if unknown:
        raise InputError(source, f"model(s) for method(s) {unknown} but the table holds {methods}")
    entries = [(method, models.get(method)) for method in methods]
    entries += [(name, model) for name, model in models.items() if name not in methods]
    out = Evaluation()
    for pair_list in pair_lists:
        list_rows = select_rows(table, None, [pair_list])
        part = _held_out_part(models, list_rows, pair_list, source)
        if part is not None:
            out.held_out[pair_list] = (len(np.unique(heldout.pair_keys(part))),
                                       len(np.unique(heldout.pair_keys(list_rows))))
            list_rows = part
        rows_of_list = []
        for name, model in entries:
            rows = select_rows(list_rows, model.method if model else name, labelled=True)
            if rows.num_rows == 0:
                continue
            labels = column_as_float(rows, "label").astype(int)
            if not (labels == 1).any():
                raise InputError(source, f"pair list {pair_list!r} has no positive pairs for method {name!r}")
            trained = int(heldout.trained_mask(model.summary.get("training"), rows).sum()) if model else 0
            if trained and in_sample == "refuse":
                raise _in_sample_error(source, name, pair_list, trained, rows.num_rows)
            if model:
                scored_by = model.kind
                values = model.score(table_columns(rows, model.parsed_features, table), source)
            else:
                scored_by = baseline_column(rows)
                values = column_as_float(rows, scored_by)
            decisions = None
            if model is not None and model.reject_threshold is not None:
                decision = model.assess_scores(values).decision
                decisions = DecisionCounts.of(decision, labels) if decision is not None else None
            rows_of_list.append(MethodResult(
                method=name, pair_list=pair_list, scored_by=scored_by,
                scores=metrics.score(labels, values), curve=metrics.pr_curve(labels, values), decisions=decisions,
                in_sample=trained,
            ))
        if rows_of_list:
            out.results[pair_list] = rows_of_list
        else:
            out.skipped.append(pair_list)
    return out


def list_heading(evaluation: Evaluation, pair_list: str) -> str:
    """``night (30+ / 30- pairs)``, with the held-out part and the in-sample columns said."""
    rows = evaluation.results[pair_list]
    n_pos, n_neg = rows[0].scores.n_positive, rows[0].scores.n_negative
    notes = [f"{n_pos} positive, {n_neg} negative pairs"]
    if pair_list in evaluation.held_out:
        n, total = evaluation.held_out[pair_list]
        notes.append(f"the {n} of {total} pairs held out from training by train --holdout")
    marked = [f"{r.method} on {r.in_sample} of its training pairs" for r in rows if r.in_sample]
    if marked:
        notes.append("in-sample: " + ", ".join(marked))
    return f"{pair_list} (" + "; ".join(notes) + ")"


def baseline_column(rows: pa.Table) -> str:
    """What scores a method without a model: its published ``pair_score`` where it has one, else ``n_matches``."""
    if "pair_score" in rows.column_names and rows.column("pair_score").null_count == 0:
        return "pair_score"
    return "n_matches"


def markdown_tables(evaluation: Evaluation) -> str:
    """One Markdown table per pair list: rows F1/AP/R@100P, one column per method, percent with one decimal."""
    parts = []
    for pair_list, rows in evaluation.results.items():
        header = "| " + pair_list + " | " + " | ".join(column_label(r) for r in rows) + " |"
        rule = "|---|" + "---:|" * len(rows)
        head, _, rest = list_heading(evaluation, pair_list).partition(" (")
        lines = [f"**{head}** ({rest}", "", header, rule]
        lines += [f"| {name} | " + " | ".join(values) + " |" for name, values in as_percent_rows(rows)]
        if any(r.decisions for r in rows):
            lines += [f"| {label} | " + " | ".join(str(getattr(r.decisions, key)) if r.decisions else "–"
                                                   for r in rows) + " |" for key, label in DECISION_NAMES.items()]
        parts.append("\n".join(lines))
    return "\n\n".join(parts) + "\n"


def write_report(evaluation: Evaluation, out_dir: str | Path, title: str = "Verification results") -> list[Path]:
    """Write ``results.json``, ``results.md`` and one ``pr_<pair list>.png`` per pair list into ``out_dir``."""
    from vpr_mcap.learn.plots import figure_paths, save_pr_figure

    out_dir = Path(out_dir)
    written = []
    with atomic_output(out_dir / "results.json", "w") as (_tmp, handle):
        json.dump(evaluation.as_dict(), handle, indent=2)
        handle.write("\n")
    written.append(out_dir / "results.json")
    figures = []
    paths = figure_paths(out_dir, list(evaluation.results))
    for pair_list, rows in evaluation.results.items():
        path = paths[pair_list]
        save_pr_figure(rows, path, title=f"PR curves, {pair_list}")
        figures.append(path)
    with atomic_output(out_dir / "results.md", "w") as (_tmp, handle):
        handle.write(f"# {title}\n\nPercent, one decimal. Scored by: "
                     + ", ".join(_ordered_unique([f"{r.method} = {r.scored_by}" for rows in evaluation.results.values()
                                                  for r in rows])) + ".\n\n")
        handle.write(markdown_tables(evaluation))
        for path in figures:
            handle.write(f"\n![{path.stem}]({path.name})\n")
    written.append(out_dir / "results.md")
    return written + figures


def as_percent_rows(rows: list[MethodResult]) -> list[tuple[str, list[str]]]:
    """(metric name, per-method values as '12.3') for a rich or text table."""
    return [(name, [f"{100 * getattr(r.scores, key):.1f}" for r in rows]) for key, name in METRIC_NAMES.items()]


@dataclass
class EvaluationReport:
    """What :func:`evaluate_files` scored and wrote, and the models it loaded (with their files)."""

    evaluation: Evaluation
    written: list[Path]
    models: dict[str, tuple[Verifier, Path]]


def evaluate_files(features_file: str | Path, model_paths: Sequence[str | Path], out_dir: str | Path,
                   pair_lists: list[str] | None = None, in_sample: str = "refuse") -> EvaluationReport:
    """Evaluate the pair-features table in ``features_file`` with the models of ``model_paths`` (files or
    folders) and write the report into ``out_dir`` (:func:`write_report`); ``in_sample`` as :func:`evaluate`."""
    table = read_table(features_file)
    models = load_models(model_paths)
    evaluation = evaluate(table, {name: m for name, (m, _f) in models.items()}, pair_lists=pair_lists,
                          source=features_file, in_sample=in_sample)
    if not evaluation.results:
        raise InputError(features_file, "no labelled pairs to evaluate")
    return EvaluationReport(evaluation, write_report(evaluation, out_dir), models)
