"""``vpr-mcap score``: a verifier's decision on every pair of an annotated file, without matching again.

``annotate --model`` scores pairs as it matches them, so scoring with another model cost a whole annotate run.
The pair features (``/vpr/pair_features``, and ``/vpr/pair_features/<method>`` of a run of several matchers)
already hold everything a model reads, so this reads them, scores those of the model's matcher with
:func:`vpr_mcap.verifier.assess_pair` (what ``annotate --model`` computes, so the same score, probability and
decision) and writes a copy of the file in one read (:func:`vpr_mcap.processors.runner.run_processors`,
atomically) in which only two kinds of message differ:

- each scored pair's features: ``score``, ``probability``, ``accepted``, ``decision``, ``scored_method``;
- its query frame's ``/vpr/matches`` (of that method): the legend line of each drawn pair says the decision
  (``pair 2/6: 1.3 m, label 1, accepted, p 0.97  kept 40 ...``), so a viewer shows it over the image, not only
  in the pair picture's caption (which is pixels, copied as they are).

Every other message is copied byte for byte, in its place; a ``vpr_mcap.score`` record says which model
scored and what it decided. Scoring the pairs a model was trained on measures its fit, not how it does on new
pairs: the summary warns with how many (the model records its training pairs, :mod:`vpr_mcap.learn.heldout`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa

from vpr_mcap.annotate.draw import LEGEND_SEPARATOR, legend_head
from vpr_mcap.contract import METADATA_PROBLEMS, TOPIC_MATCHES, TOPIC_PAIR_FEATURES, is_topic_of
from vpr_mcap.errors import InputError
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.reader import iter_messages, topic_message_counts
from vpr_mcap.io.sources.source import open_source
from vpr_mcap.learn.heldout import PAIR_KEY_COLUMNS, trained_mask
from vpr_mcap.processors.base import Emitted, Processor
from vpr_mcap.processors.runner import log_time_progress, run_processors
from vpr_mcap.text import count
from vpr_mcap.timing import Timer
from vpr_mcap.verifier import Verifier, assess_pair, load_verifier
from vpr_mcap.verifier.columns import ACCEPT, REJECT, UNDECIDED

log = logging.getLogger(__name__)

METADATA_SCORE = "vpr_mcap.score"  # the record a scored copy carries: the model and its decisions
SCORED_FIELDS = ("score", "probability", "accepted", "decision", "scored_method")  # what scoring sets


@dataclass
class ScoreReport:
    """What :func:`score_file` wrote: pairs scored by the model and its decisions, the pairs it was trained on."""

    output: Path
    model: str  # the model's name (its method unless named)
    method: str  # the variant it scores (``sift+icp+yolo+ransac``)
    scored: int = 0
    decisions: dict[str, int] = field(default_factory=dict)  # accept / reject / undecided -> pairs
    accepted_labels: dict[int, int] = field(default_factory=dict)  # label (1, 0, -1) -> accepted pairs with it
    trained_on: int = 0  # scored pairs that were among the model's training pairs
    not_scored: int = 0  # pairs of other matchers, copied as they are
    messages: int = 0  # messages read (and written: each copied or rewritten in its place)
    rewritten: dict[str, int] = field(default_factory=dict)  # topic -> messages written anew
    seconds: float = 0.0

    def summary(self) -> str:
        """One line: where, how many pairs, what the model decided (and how the accepted ones are labelled)."""
        decided = ", ".join(f"{self.decisions.get(d, 0)} {w}" for d, w in
                            ((ACCEPT, "accepted"), (REJECT, "rejected"), (UNDECIDED, "undecided")))
        if not self.decisions:
            decided = "no decision (the model has no threshold: scores and probabilities only)"
        same, other = self.accepted_labels.get(1, 0), self.accepted_labels.get(0, 0)
        labels = (f" (by the labels, {same} of the accepted the same place, {other} not)"
                  if self.decisions.get(ACCEPT) and same + other else "")
        rest = f"; {count(self.not_scored, 'pair')} of other matchers copied as they are" if self.not_scored else ""
        by = self.model if self.model == self.method else f"{self.model} ({self.method})"
        return (f"wrote {self.output}: {count(self.scored, 'pair')} scored by {by} without matching again: "
                f"{decided}{labels}{rest}; {self.seconds:.1f} s")

    def as_dict(self) -> dict[str, Any]:
        return {"model": self.model, "method": self.method, "scored": self.scored,
                "accepted": self.decisions.get(ACCEPT, 0), "rejected": self.decisions.get(REJECT, 0),
                "undecided": self.decisions.get(UNDECIDED, 0), "trained_on": self.trained_on,
                "accepted_by_label": {str(k): v for k, v in sorted(self.accepted_labels.items())},
                "not_scored": self.not_scored, "seconds": self.seconds}

    def details(self) -> str:
        """What -v adds: the messages read and those written anew, by topic."""
        return (f"  {count(self.messages, 'message')} read, each copied byte for byte but "
                + ", ".join(f"{n} on {topic}" for topic, n in sorted(self.rewritten.items())) + " (rewritten)")

    def record(self) -> dict[str, str]:
        """The output's ``vpr_mcap.score`` metadata."""
        return {k: str(v) for k, v in self.as_dict().items() if k not in ("seconds", "messages", "rewritten")}


def read_pair_features(path: Path, problems: MessageProblems | None = None) -> list[tuple[str, Any]]:
    """``(topic, message)`` of every pair-features message of ``path`` (every method's topic), as the file's own
    schema decodes them (one that does not, skipped through ``problems``): the one place this workflow reads a
    pair-features message."""
    topics = [t for t in topic_message_counts(path) if is_topic_of(t, TOPIC_PAIR_FEATURES)]
    if not topics:
        raise InputError(path, f"no {TOPIC_PAIR_FEATURES} messages (was it made by 'vpr-mcap annotate'?)")
    return [(topic, msg) for topic, _t, msg in iter_messages(path, topics=topics, problems=problems)]


def rescored(message: Any, model: Verifier, path: Path) -> Any:
    """A copy of a pair-features message with ``model``'s assessment in its :data:`SCORED_FIELDS`: the one place
    this workflow writes a pair-features message (the runner serialises it with the file's own schema)."""
    out = type(message)()
    out.CopyFrom(message)
    try:
        out.score, out.probability, out.accepted, out.decision = assess_pair(model, message)
        out.scored_method = model.method
    except AttributeError as exc:  # a schema written before a field existed
        raise InputError(path, f"its pair features lack a field the decision needs ({exc}): annotated by an older "
                               "vpr-mcap; annotate it again") from None
    except ValueError as exc:  # the model reads what these pairs do not have
        raise InputError(path, f"cannot score with this model: {exc}") from None
    return out


def _matches_topic(features_topic: str) -> str:
    """``/vpr/pair_features/orb`` -> ``/vpr/matches/orb``: the annotation topic of the same method."""
    return TOPIC_MATCHES + features_topic[len(TOPIC_PAIR_FEATURES):]


class RescoreProcessor(Processor):
    """Writes the rescored pair features in place of the file's, and each query frame's ``/vpr/matches`` with the
    decision in the legend line of each of its drawn pairs (the rest of the line, the counts, as it was)."""

    name = "score"

    def __init__(self, scored: dict[str, dict[int, Any]]) -> None:
        self.scored = scored  # pair-features topic -> pair_index -> rescored message
        self.by_frame: dict[tuple[str, int], list[Any]] = {}  # (matches topic, query time) -> its pairs, list order
        for topic, messages in scored.items():
            for index in sorted(messages):
                msg = messages[index]
                self.by_frame.setdefault((_matches_topic(topic), int(msg.query_timestamp)), []).append(msg)
        self.topics = self.replaces = tuple(sorted({*scored, *(_matches_topic(t) for t in scored)}))

    def process(self, topic: str, log_time_ns: int, message: Any) -> Iterable[Emitted]:
        if topic in self.scored:
            return [Emitted(topic, log_time_ns, self.scored[topic].get(message.pair_index, message))]
        pairs = self.by_frame.get((topic, int(log_time_ns)), [])
        out = type(message)()
        out.CopyFrom(message)
        for i, (text, pair) in enumerate(zip(out.texts, pairs, strict=False)):
            if text.text.startswith("pair "):  # a pair's legend line (not the "pairs 1-8 of 300 drawn" one)
                counts = text.text.split(LEGEND_SEPARATOR, 1)[1:]
                text.text = LEGEND_SEPARATOR.join([legend_head(i, len(pairs), pair), *counts])
        return [Emitted(topic, log_time_ns, out)]


def _trained_on(model: Verifier, messages: list[Any]) -> int:
    """How many of ``messages`` (pair features) are pairs the model was fitted on (its training record)."""
    columns = {"query_drive": [m.query_drive or None for m in messages],
               "reference_drive": [m.reference_drive or None for m in messages],
               "query_timestamp": [int(m.query_timestamp) for m in messages],
               "reference_timestamp": [int(m.reference_timestamp) for m in messages]}
    rows = pa.table({name: columns[name] for name in PAIR_KEY_COLUMNS})
    return int(trained_mask(model.summary.get("training"), rows).sum())


def score_file(annotated: str | Path, model_path: str | Path, output: str | Path,
               progress: Callable[[int, int], None] | None = None,
               problems: MessageProblems | None = None) -> ScoreReport:
    """Score every pair of ``annotated`` of the model's matcher with the model at ``model_path`` and write the
    copy ``output`` (module docstring); ``progress(done, total)`` in seconds of log time. A pair-features or
    matches message that does not decode is skipped through ``problems`` (default: with a warning; it is not in
    the copy) and counted in its ``vpr_mcap.problems`` record."""
    annotated, output = Path(annotated), Path(output)
    problems = problems if problems is not None else MessageProblems()
    model = load_verifier(model_path)
    matcher = model.method.split("+", 1)[0]  # sift+icp+yolo+ransac -> sift
    with Timer() as timer:
        messages = read_pair_features(annotated, problems)
        ours = [(topic, m) for topic, m in messages if m.method == matcher]
        if not ours:
            found = sorted({m.method for _, m in messages})
            raise InputError(annotated, f"the model scores {model.method} (matcher {matcher}); this file's pairs are "
                                        f"of {', '.join(found)}: train a model on them ('vpr-mcap train --method')")
        report = ScoreReport(output, model.name, model.method, not_scored=len(messages) - len(ours))
        scored: dict[str, dict[int, Any]] = {}
        for topic, m in ours:
            new = scored.setdefault(topic, {})[m.pair_index] = rescored(m, model, annotated)
            report.scored += 1
            if new.decision:
                report.decisions[new.decision] = report.decisions.get(new.decision, 0) + 1
            if new.decision == ACCEPT:
                report.accepted_labels[new.label] = report.accepted_labels.get(new.label, 0) + 1
        report.trained_on = _trained_on(model, [m for _, m in ours])
        if report.trained_on:
            log.warning(f"{model_path}: the model was trained on {report.trained_on} of these "
                        f"{count(report.scored, 'pair')}: on them its decisions are its fit, not a test of it "
                        "('vpr-mcap evaluate' scores the pairs it was not trained on)")
        source = open_source(annotated, strict=False)  # its roles are not this pass's business
        encoding = "ros2" if source.topics[next(iter(scored))].type.message_encoding == "cdr" else "protobuf"
        run = run_processors(source, output, [RescoreProcessor(scored)], encoding=encoding,  # as annotate wrote them
                             progress=log_time_progress(source, progress), processor_records=False,
                             metadata={METADATA_SCORE: {"model_file": str(model_path), **report.record()}},
                             problems=problems, closing_metadata=lambda: {METADATA_PROBLEMS: problems.record()})
        report.messages, report.rewritten = run.read, dict(run.emitted)
    report.seconds = timer.seconds
    return report
