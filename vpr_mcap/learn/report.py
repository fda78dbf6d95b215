"""What a person reads on a terminal after ``evaluate``, ``train``, ``reproduce-ee5346`` and ``demo``: rich tables
and summary lines, built here and printed by the command line (the files a report writes are
:func:`vpr_mcap.learn.evaluate.write_report`'s).
"""

from __future__ import annotations

import math
from pathlib import Path

from rich.table import Table

from vpr_mcap.learn.evaluate import Evaluation, as_percent_rows
from vpr_mcap.text import count
from vpr_mcap.verifier import Verifier

# what scored a method, by MethodResult.scored_by
SCORED_BY = {"svm": "SVM decision value", "logistic": "logistic log-odds", "gbm": "boosted-trees log-odds",
             "n_matches": "match count"}


def column_names(methods: list[str]) -> tuple[str, list[str]]:
    """Short column names for a terminal: ``(matcher, ["count", "+icp", ...])`` when every method is one
    matcher's variant (``M``, ``M+icp``, ...), else ``("", methods)``."""
    base = min(methods, key=len)
    if len(methods) > 1 and all(m == base or m.startswith(base + "+") for m in methods):
        return base, ["count" if m == base else m[len(base):] for m in methods]
    return "", methods


# Below this many same-place or other pairs a list's percentages move by more than 3 points a pair: say so
FEW_PAIRS = 30
WILSON_Z = 1.96  # 95 % interval


def wilson_interval(k: int, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """The Wilson score interval of a rate of ``k`` in ``n`` (a recall: pairs found of the same-place pairs), which
    stays within [0, 1] and is not empty at 0 or n: 6 of 6 is 61-100 %, not 100 +- 0."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def sample_size_notes(evaluation: Evaluation) -> list[str]:
    """One line per pair list with fewer than :data:`FEW_PAIRS` same-place or other pairs: how much one pair
    moves its percentages, and the 95 % interval of the best R@100P there (a handful of pairs printed 100.0
    without a word)."""
    notes = []
    for pair_list, rows in evaluation.results.items():
        positive, negative = rows[0].scores.n_positive, rows[0].scores.n_negative
        if min(positive, negative) >= FEW_PAIRS:
            continue
        best = max(rows, key=lambda r: r.scores.r_at_100p)
        low, high = wilson_interval(round(best.scores.r_at_100p * positive), positive)
        notes.append(f"{pair_list}: only {positive} same-place and {negative} other pairs (under {FEW_PAIRS} of "
                     f"either): one same-place pair is {100 / max(positive, 1):.1f} points of recall; {best.method}'s "
                     f"R@100P {100 * best.scores.r_at_100p:.1f} lies between {100 * low:.1f} and {100 * high:.1f} "
                     "with 95 % confidence (Wilson)")
    return notes


def evaluation_tables(evaluation: Evaluation) -> list[Table]:
    """One table per pair list: rows F1/AP/R@100P in percent, one column per method, what scored each below."""
    tables = []
    for pair_list, rows in evaluation.results.items():
        matcher, names = column_names([r.method for r in rows])
        names = [name + ("*" if r.in_sample else "") for name, r in zip(names, rows, strict=True)]
        by_kind: dict[str, list[str]] = {}
        for name, r in zip(names, rows, strict=True):
            by_kind.setdefault(r.scored_by, []).append(name)
        title = f"{evaluation.title(pair_list)}: {rows[0].scores.n_positive}+ / {rows[0].scores.n_negative}-, percent"
        if pair_list in evaluation.held_out:
            title += ", the part held out by train --holdout"
        caption = "; ".join(f"{', '.join(cols)}: {SCORED_BY.get(kind, kind + ' score')}"
                            for kind, cols in by_kind.items())
        if any(r.in_sample for r in rows):
            caption += "; *: IN-SAMPLE, scored on pairs its model was trained on (not a held-out result)"
        if min(rows[0].scores.n_positive, rows[0].scores.n_negative) < FEW_PAIRS:
            caption += f"; FEW PAIRS: under {FEW_PAIRS} of a class, one pair moves a percentage by " + \
                f"{100 / max(min(rows[0].scores.n_positive, rows[0].scores.n_negative), 1):.0f} points"
        table = Table(title=title + (f", matcher {matcher}" if matcher else ""), caption=caption)
        table.add_column("")
        for name in names:
            table.add_column(name, justify="right", overflow="fold")
        for name, values in as_percent_rows(rows):
            table.add_row(name, *values)
        tables.append(table)
    return tables


def feature_summary_table(summary: list[tuple[str, float, float]]) -> Table:
    """The features the paper did not have: their median over same-place and other pairs (the demo's)."""
    table = Table(title="our pipeline's extra features, held-out pairs, full variant",
                  caption="median; ICP RMSE where ICP ran")
    for column in ("", "same place", "not"):
        table.add_column(column, justify="right" if column else "left")
    for name, same, other in summary:
        table.add_row(name, *(f"{v:.3g}" for v in (same, other)))
    return table


def trained_line(model: Verifier, path: Path) -> str:
    """One line for a trained model: its pairs, training AP and R@100P, what its threshold accepts, where it went."""
    s = model.summary
    threshold = ""
    if model.threshold is not None:
        precision = s["oof_precision_at_threshold"]
        threshold = (f", accepts {s['oof_accepted']} out of fold (precision "
                     + ("-" if precision is None else f"{100 * precision:.1f}")
                     + f", recall {100 * s['oof_recall_at_threshold']:.1f})")
    held = "" if "holdout" not in s else (f"; {count(s['holdout']['held_out'], 'pair')} held out for evaluate "
                                           f"({count(s['holdout']['gap'], 'pair')} beside them left out)")
    return (f"{model.name}: {s['n_positive']}+ / {s['n_negative']}- pairs, train AP {100 * s['train_ap']:.1f}, "
            f"R@100P {100 * s['train_r_at_100p']:.1f}{threshold}{held} -> {path}")
