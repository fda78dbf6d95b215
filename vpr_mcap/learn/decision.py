"""A decision that transfers, or abstains: accept, reject or undecided, with rules chosen by what held.

A verifier's threshold chosen for 100 % precision on its own training traversal does not carry over to
another traversal (docs/results.md). Each :class:`DecisionRule` turns a verifier's **out-of-fold**
training scores into two thresholds: ``accept`` (score >= it) and ``reject`` (score < it); pairs between
are ``undecided``. Families (every threshold from training scores only):

- ``precision`` P: the lowest out-of-fold score whose pairs at or above it reach precision P (the
  verifier's operating threshold, :func:`operating_threshold`); reject below the lowest positive.
- ``conformal`` a: split-conformal bounds: accept above the ceil((1-a)(n+1))-th smallest of the n
  negatives' scores (a new negative exceeds it with probability <= a, if it came from the same
  traversal), reject below the same bound of the positives from the other side.
- ``probability`` p: the calibrated (Platt, out-of-fold) probability: accept at >= p, reject at <= 1-p.
- ``margin`` k: above the highest negative by k times the spread (standard deviation) of the highest
  negative across the folds; reject below the lowest positive by k times its spread.

Which rule: :func:`check_rules` fits the verifier on each training list alone and applies each rule to
the other training lists (leave one list out: a shift the training data does contain, from ``easy``
pairs to ``diff`` pairs and back); :func:`choose_rule` keeps the rules whose accepted pairs were at
least 99 % right on every held-out list (at most 1 wrong in 100) and of those the one that accepted
the most same-place pairs. No test list is involved in any of it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vpr_mcap.io.atomic import atomic_output
from vpr_mcap.verifier.model import Calibration

__all__ = ["DecisionRule", "DECISION_RULES", "RuleCheck", "RuleChoice", "fold_spread", "rule_thresholds",
           "check_rule", "choose_rule", "parse_rule", "write_rule_choices", "MAX_FALSE_ACCEPT_RATE"]

MAX_FALSE_ACCEPT_RATE = 0.01  # a rule holds on a list where at most 1 in 100 accepted pairs is wrong


@dataclass(frozen=True)
class DecisionRule:
    """One rule: a family and its level (P, a, p or k)."""

    family: str  # precision, conformal, probability, margin
    level: float

    @property
    def label(self) -> str:
        return f"{self.family} {self.level:g}"


# Ordered from the least to the most cautious within each family; ties in the choice keep this order.
DECISION_RULES = (
    DecisionRule("precision", 1.0),
    *(DecisionRule("conformal", a) for a in (0.01, 0.005, 0.0)),
    *(DecisionRule("probability", p) for p in (0.99, 0.995, 0.999, 0.9995, 0.9999)),
    *(DecisionRule("margin", k) for k in (1.0, 2.0, 4.0, 8.0, 16.0)),
)


FAMILIES = ("precision", "conformal", "probability", "margin")


def parse_rule(text: str) -> DecisionRule:
    """``"margin 2"`` -> ``DecisionRule("margin", 2.0)``; an unknown family or a level out of range refused."""
    from vpr_mcap.errors import InputError

    family, _, level = text.strip().partition(" ")
    try:
        value = float(level)
    except ValueError:
        raise InputError("--decision-rule", f"expected 'FAMILY LEVEL' (e.g. 'margin 2'), not {text!r}") from None
    if family not in FAMILIES:
        raise InputError("--decision-rule", f"family must be one of {', '.join(FAMILIES)}, not {family!r}")
    valid = {"precision": 0 < value <= 1, "conformal": 0 <= value < 1, "probability": 0.5 < value < 1,
             "margin": 0 <= value < math.inf}[family]
    if not valid:
        raise InputError("--decision-rule", f"level {level} out of range for {family} (docs/learn.md)")
    return DecisionRule(family, value)


def _conformal_upper(values: np.ndarray, alpha: float) -> float:
    """The ceil((1-alpha)(n+1))-th smallest value; above every value when that rank exceeds n."""
    values = np.sort(values)
    rank = math.ceil((1 - alpha) * (len(values) + 1))
    return float(np.nextafter(values[min(rank, len(values)) - 1], np.inf))


def fold_spread(scores: np.ndarray, y: np.ndarray,
                folds: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[float, float]:
    """(spread of the highest negative, spread of the lowest positive) over the held-out folds (std; 0 without)."""
    tops = [scores[test][y[test] == 0].max() for _, test in folds if (y[test] == 0).any()]
    bottoms = [scores[test][y[test] == 1].min() for _, test in folds if (y[test] == 1).any()]
    return float(np.std(tops)) if len(tops) > 1 else 0.0, float(np.std(bottoms)) if len(bottoms) > 1 else 0.0


def operating_threshold(scores: np.ndarray, y: np.ndarray, target_precision: float) -> float:
    """The score threshold (accept ``score >= t``) with the most recall at precision >= target on ``scores``.

    The threshold sits midway between the lowest accepted score and the next lower one, so it does not
    sit on a training pair. When no threshold reaches the target, it lies just above the highest score
    (nothing seen in training would be accepted).
    """
    order = np.unique(scores)[::-1]  # distinct scores, highest first
    best = None
    for i, value in enumerate(order):
        accepted = scores >= value
        if y[accepted].mean() >= target_precision:
            best = i
    if best is None:
        return float(np.nextafter(order[0], np.inf))
    if best + 1 < len(order):
        return float((order[best] + order[best + 1]) / 2)
    return float(order[best])


def rule_thresholds(rule: DecisionRule, scores: np.ndarray, y: np.ndarray, calibration: Calibration | None,
                    spread: tuple[float, float]) -> tuple[float, float]:
    """(accept, reject) thresholds of ``rule`` from out-of-fold ``scores`` with labels ``y``; reject <= accept."""
    negatives, positives = scores[y == 0], scores[y == 1]
    if rule.family == "precision":
        accept, reject = operating_threshold(scores, y, rule.level), float(positives.min())
    elif rule.family == "conformal":
        accept = _conformal_upper(negatives, rule.level)
        reject = -_conformal_upper(-positives, rule.level)
    elif rule.family == "probability":
        if calibration is None:  # no calibration: no probability to bound; accept nothing seen in training
            accept, reject = float(np.nextafter(scores.max(), np.inf)), float(positives.min())
        else:
            logit = math.log(rule.level / (1 - rule.level))
            accept, reject = (logit - calibration.b) / calibration.a, (-logit - calibration.b) / calibration.a
    elif rule.family == "margin":
        accept = float(np.nextafter(negatives.max(), np.inf)) + rule.level * spread[0]
        reject = float(positives.min()) - rule.level * spread[1]
    else:
        raise ValueError(f"unknown decision rule family {rule.family!r}")
    return float(accept), float(min(reject, accept))


@dataclass
class RuleCheck:
    """One rule applied to one held-out list by a verifier fitted without it."""

    rule: DecisionRule
    held_out: str
    n_positive: int
    accepted: int
    false_accepts: int
    undecided: int

    @property
    def holds(self) -> bool:
        return self.false_accepts <= math.floor(MAX_FALSE_ACCEPT_RATE * self.accepted)

    @property
    def recall(self) -> float:
        return (self.accepted - self.false_accepts) / self.n_positive if self.n_positive else 0.0

    def as_dict(self) -> dict:
        return {"rule": self.rule.label, "held_out": self.held_out, "n_positive": self.n_positive,
                "accepted": self.accepted, "false_accepts": self.false_accepts, "undecided": self.undecided,
                "recall": self.recall, "holds": self.holds}


def check_rule(rule: DecisionRule, held_out: str, scores: np.ndarray, y: np.ndarray,
               thresholds: tuple[float, float]) -> RuleCheck:
    """What ``thresholds`` (of ``rule``) decide on the held-out ``scores`` with labels ``y``."""
    accept, reject = thresholds
    accepted = scores >= accept
    undecided = ~accepted & (scores >= reject)
    return RuleCheck(rule, held_out, int((y == 1).sum()), int(accepted.sum()), int((accepted & (y == 0)).sum()),
                     int(undecided.sum()))


@dataclass
class RuleChoice:
    """The rule kept, whether it held on every held-out list, and every check made."""

    rule: DecisionRule
    held: bool
    checks: list[RuleCheck]

    def as_dict(self) -> dict:
        return {"rule": self.rule.label, **asdict(self.rule), "held": self.held,
                "checks": [c.as_dict() for c in self.checks]}


def choose_rule(checks: Sequence[RuleCheck], rules: Sequence[DecisionRule] = DECISION_RULES) -> RuleChoice:
    """The rule that held on every held-out list with the highest mean recall (ties: grid order); where
    none held, the one with the fewest false accepts in all (ties: the higher recall)."""
    by_rule = {rule: [c for c in checks if c.rule == rule] for rule in rules}
    holding = [rule for rule, cs in by_rule.items() if cs and all(c.holds for c in cs)]
    if holding:
        best = max(holding, key=lambda r: (np.mean([c.recall for c in by_rule[r]]), -holding.index(r)))
        return RuleChoice(best, True, list(checks))
    order = list(by_rule)
    best = min(order, key=lambda r: (sum(c.false_accepts for c in by_rule[r]),
                                     -np.mean([c.recall for c in by_rule[r]] or [0.0]), order.index(r)))
    return RuleChoice(best, False, list(checks))


def write_rule_choices(choices: Mapping[tuple[str, str], RuleChoice], out_dir: str | Path) -> list[Path]:
    """``rules.json`` (every check) and ``rules.md`` (per verifier and split: each rule on each held-out list)."""
    out_dir = Path(out_dir)
    with atomic_output(out_dir / "rules.json", "w") as (_tmp, handle):
        json.dump({f"{split} {name}": choice.as_dict() for (split, name), choice in choices.items()}, handle, indent=2)
        handle.write("\n")
    lines = ["# Decision rules chosen by leaving one training list out\n",
             "Each rule's thresholds come from the out-of-fold scores of a verifier fitted on one training list; "
             "it is applied to the other. A rule holds where at most 1 in 100 accepted pairs is wrong on every "
             "held-out list; the rule kept is the holding one with the most same-place pairs accepted. Cells: "
             "accepted / false accepts / undecided.\n"]
    for (split, name), choice in choices.items():
        held = sorted({c.held_out for c in choice.checks})
        lines += [f"\n**{name}, trained on the {split} lists**: kept `{choice.rule.label}`"
                  + ("" if choice.held else " (no rule held; the one with the fewest false accepts)") + "\n",
                  "| rule | " + " | ".join(held) + " | holds | mean recall |", "|---|" + "---:|" * (len(held) + 2)]
        for rule in dict.fromkeys(c.rule for c in choice.checks):
            cells = {c.held_out: c for c in choice.checks if c.rule == rule}
            recall = np.mean([c.recall for c in cells.values()])
            lines.append(f"| {rule.label} | " + " | ".join(f"{cells[h].accepted} / {cells[h].false_accepts} / "
                                                           f"{cells[h].undecided}" for h in held)
                         + f" | {'yes' if all(c.holds for c in cells.values()) else 'no'} | {100 * recall:.1f} |")
    with atomic_output(out_dir / "rules.md", "w") as (_tmp, handle):
        handle.write("\n".join(lines) + "\n")
    return [out_dir / "rules.json", out_dir / "rules.md"]
