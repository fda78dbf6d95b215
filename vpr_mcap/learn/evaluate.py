"""Score every method on every pair list: F1, AP, R@100P, PR curves; tables in percent, one decimal.

A method with a trained model (``train``) is scored by the model (the SVM decision value, or another
verifier's score); any other method by its ``n_matches`` (the paper's baselines). Unlabelled rows (label -1) are left out; a pair list with no
labelled rows is skipped and named in ``skipped``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from vpr_mcap.errors import InputError
from vpr_mcap.io.atomic import atomic_output
from vpr_mcap.learn import metrics
from vpr_mcap.learn.schema import column_as_float
from vpr_mcap.learn.train import select_rows, table_columns
from vpr_mcap.verifier import Verifier
from vpr_mcap.verifier.columns import ACCEPT, UNDECIDED

__all__ = ["DecisionCounts", "MethodResult", "Evaluation", "baseline_column", "evaluate", "markdown_tables",
           "write_report", "as_percent_rows", "METRIC_NAMES"]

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


@dataclass
class MethodResult:
    """One method on one pair list."""

    method: str
    pair_list: str
    scored_by: str  # the model's kind ("svm", "logistic", "gbm"), "n_matches" or "pair_score"
    scores: metrics.Scores
    curve: metrics.PRCurve
    decisions: DecisionCounts | None = None  # a verifier with a decision rule (three outcomes)

    def as_dict(self) -> dict:
        out = {"method": self.method, "pair_list": self.pair_list, "scored_by": self.scored_by,
               **self.scores.as_dict()}
        return {**out, **asdict(self.decisions)} if self.decisions else out


@dataclass
class Evaluation:
    """Results per pair list, methods in table order."""

    results: dict[str, list[MethodResult]] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"pair_lists": {name: [r.as_dict() for r in rows] for name, rows in self.results.items()},
                "skipped_pair_lists": self.skipped}


def _ordered_unique(values: list) -> list:
    return list(dict.fromkeys(v for v in values if v is not None))


def evaluate(table: pa.Table, models: Mapping[str, Verifier] | None = None,
             methods: list[str] | None = None, pair_lists: list[str] | None = None,
             source: str | Path = "<table>") -> Evaluation:
    """Evaluate ``methods`` (default: all, in file order) and every model on ``pair_lists`` (default: all).

    ``models`` are keyed by their name: a model named like a method scores that method's rows in its
    place (the paper's SVMs); any other (``pp+verifier``) is an extra entry, after the methods, scoring
    the rows of its own ``method``.
    """
    models = dict(models or {})
    methods = methods or _ordered_unique(table.column("method").to_pylist())
    pair_lists = pair_lists or _ordered_unique(table.column("pair_list").to_pylist())
    unknown = sorted({m.method for m in models.values()} - set(methods))
    if unknown:
        raise InputError(source, f"model(s) for method(s) {unknown} but the table holds {methods}")
    entries = [(method, models.get(method)) for method in methods]
    entries += [(name, model) for name, model in models.items() if name not in methods]
    out = Evaluation()
    for pair_list in pair_lists:
        rows_of_list = []
        for name, model in entries:
            rows = select_rows(table, model.method if model else name, [pair_list], labelled=True)
            if rows.num_rows == 0:
                continue
            labels = column_as_float(rows, "label").astype(int)
            if not (labels == 1).any():
                raise InputError(source, f"pair list {pair_list!r} has no positive pairs for method {name!r}")
            baseline = None if model else baseline_column(rows)
            values = (model.score(table_columns(rows, model.parsed_features, table), source) if model
                      else column_as_float(rows, baseline))
            decisions = None
            if model is not None and model.reject_threshold is not None:
                decisions = DecisionCounts.of(model.assess_scores(values).decision, labels)
            rows_of_list.append(MethodResult(
                method=name, pair_list=pair_list, scored_by=model.kind if model else baseline,
                scores=metrics.score(labels, values), curve=metrics.pr_curve(labels, values), decisions=decisions,
            ))
        if rows_of_list:
            out.results[pair_list] = rows_of_list
        else:
            out.skipped.append(pair_list)
    return out


def baseline_column(rows: pa.Table) -> str:
    """What scores a method without a model: its published ``pair_score`` where it has one, else ``n_matches``."""
    if "pair_score" in rows.column_names and rows.column("pair_score").null_count == 0:
        return "pair_score"
    return "n_matches"


def markdown_tables(evaluation: Evaluation) -> str:
    """One Markdown table per pair list: rows F1/AP/R@100P, one column per method, percent with one decimal."""
    parts = []
    for pair_list, rows in evaluation.results.items():
        n_pos, n_neg = rows[0].scores.n_positive, rows[0].scores.n_negative
        header = "| " + pair_list + " | " + " | ".join(r.method for r in rows) + " |"
        rule = "|---|" + "---:|" * len(rows)
        lines = [f"**{pair_list}** ({n_pos} positive, {n_neg} negative pairs)", "", header, rule]
        lines += [f"| {name} | " + " | ".join(values) + " |" for name, values in as_percent_rows(rows)]
        if any(r.decisions for r in rows):
            lines += [f"| {label} | " + " | ".join(str(getattr(r.decisions, key)) if r.decisions else "–"
                                                   for r in rows) + " |" for key, label in DECISION_NAMES.items()]
        parts.append("\n".join(lines))
    return "\n\n".join(parts) + "\n"


def write_report(evaluation: Evaluation, out_dir: str | Path, title: str = "Verification results") -> list[Path]:
    """Write ``results.json``, ``results.md`` and one ``pr_<pair list>.png`` per pair list into ``out_dir``."""
    from vpr_mcap.learn.plots import pr_figure_path, save_pr_figure

    out_dir = Path(out_dir)
    written = []
    with atomic_output(out_dir / "results.json", "w") as (_tmp, handle):
        json.dump(evaluation.as_dict(), handle, indent=2)
        handle.write("\n")
    written.append(out_dir / "results.json")
    figures = []
    for pair_list, rows in evaluation.results.items():
        path = pr_figure_path(out_dir, pair_list)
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
