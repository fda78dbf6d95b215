"""Messages a run cannot use, in one place: what happens to them, what the user is told, what is recorded.

A message that cannot be used (an image that does not decode or is too small, a point cloud whose layout
disagrees with its fields, a non-finite pose, a pose sample that repeats a stamp or steps back in time) is
*skipped*: a warning names the file, the topic and the log time (the first few per topic; the rest are
counted), and the counts go into the run's summary line and the output's ``vpr_mcap.problems`` metadata
record. With ``strict`` the first one is an error instead: exit 2, the same line. Part of a message can be
*repaired* (the non-finite points of a scan dropped, the rest used), which is counted and warned the same way.
A pair whose query or reference frame was skipped is dropped and counted (it gets no pair features), and a
stage the run can never do (no LiDAR topic: no 3-D points, no ICP) is warned about once, before the work.
Readers take a :class:`MessageProblems` and hand it down; nothing else decides (``docs/cli.md``).
"""

from __future__ import annotations

import contextlib
import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from vpr_mcap.errors import InputError, UnusableMessage

log = logging.getLogger(__name__)

WARNINGS_PER_TOPIC = 5  # warnings shown per file and topic; the rest are counted
PAIR_INDEXES_RECORDED = 1000  # skipped pairs listed by index in the metadata record (all are counted)
# messages remembered so that a second pass over a drive (the pose pre-pass, the reference pass, the query pass)
# does not count or warn about the same message again: a hash each, about 70 bytes; beyond this many a message
# may be counted twice
REMEMBERED = 1_000_000


@dataclass
class MessageProblems:
    """What one run skipped or repaired, by file and topic; ``strict``: the first problem is an error."""

    strict: bool = False
    skipped: dict[tuple[str, str], int] = field(default_factory=dict)  # (file, topic) -> messages skipped
    repaired: dict[tuple[str, str], int] = field(default_factory=dict)  # (file, topic) -> messages partly used
    first: dict[tuple[str, str], str] = field(default_factory=dict)  # (file, topic) -> the first problem's text
    skipped_pairs: int = 0
    pair_reasons: dict[str, int] = field(default_factory=dict)  # why pairs were dropped -> how many
    pair_indexes: list[int] = field(default_factory=list)  # the first PAIR_INDEXES_RECORDED dropped pairs
    stages_off: list[str] = field(default_factory=list)  # stages that can never run, said once each
    _warned: dict[tuple[str, str], int] = field(default_factory=dict, repr=False)
    _seen: set[int] = field(default_factory=set, repr=False)  # hash of (file, topic, time, reason) reported
    _seen_at: set[int] = field(default_factory=set, repr=False)  # hash of (file, topic, time) reported

    # ------------------------------------------------------------------ recording

    def skip(self, source: str | Path, topic: str, log_time_ns: int, reason: str, count: int = 1) -> None:
        """``count`` messages of ``topic`` in ``source`` from ``log_time_ns`` on are not used (``reason``);
        with ``strict`` an :class:`InputError` instead."""
        self._note(self.skipped, source, topic, log_time_ns, reason, count, "skipped")

    def repair(self, source: str | Path, topic: str, log_time_ns: int, reason: str) -> None:
        """A message used in part (``reason`` says what was dropped); with ``strict`` an error."""
        self._note(self.repaired, source, topic, log_time_ns, reason, 1, "the rest used")

    def skipped_at(self, source: str | Path, topic: str, log_time_ns: int) -> bool:
        """Whether a message of ``topic`` at ``log_time_ns`` in ``source`` was reported already (any reason)."""
        return hash((str(source), topic, int(log_time_ns))) in self._seen_at

    def skip_pair(self, index: int, reason: str) -> None:
        """Pair ``index`` (in the run's pair list) is dropped: ``reason`` (its frame was skipped, ...)."""
        self.skipped_pairs += 1
        self.pair_reasons[reason] = self.pair_reasons.get(reason, 0) + 1
        if len(self.pair_indexes) < PAIR_INDEXES_RECORDED:
            self.pair_indexes.append(int(index))

    def stage_off(self, source: str | Path, text: str) -> None:
        """A stage the run can never do in ``source`` (warned once; recorded)."""
        line = f"{source}: {text}"
        if line not in self.stages_off:
            self.stages_off.append(line)
            log.warning(line)

    @contextlib.contextmanager
    def guard(self, source: str | Path, topic: str, log_time_ns: int) -> Iterator[None]:
        """Run the block; an :class:`UnusableMessage` raised in it skips this message."""
        try:
            yield
        except UnusableMessage as exc:
            self.skip(source, topic, log_time_ns, str(exc))

    def _note(self, counts: dict[tuple[str, str], int], source: str | Path, topic: str, log_time_ns: int,
              reason: str, count: int, outcome: str) -> None:
        where = f"{topic} at {int(log_time_ns)} ns"
        if self.strict:
            raise InputError(source, f"{where}: {reason}")
        seen = hash((str(source), topic, int(log_time_ns), reason))
        if seen in self._seen:  # the same message met again by a later pass over the drive
            return
        if len(self._seen) < REMEMBERED:
            self._seen.add(seen)
            self._seen_at.add(hash((str(source), topic, int(log_time_ns))))
        key = (str(source), topic)
        counts[key] = counts.get(key, 0) + count
        self.first.setdefault(key, f"{where}: {reason}")
        shown = self._warned.get(key, 0)
        self._warned[key] = shown + 1
        if shown < WARNINGS_PER_TOPIC:
            log.warning(f"{source}: {where}: {reason}; {outcome if count == 1 else f'{count} {outcome}'}")
        elif shown == WARNINGS_PER_TOPIC:
            log.warning(f"{source}: {topic}: more problems; counted in the summary and the "
                        "vpr_mcap.problems metadata, not shown")

    # ------------------------------------------------------------------ reporting

    @property
    def messages_skipped(self) -> int:
        return sum(self.skipped.values())

    @property
    def messages_repaired(self) -> int:
        return sum(self.repaired.values())

    def summary(self) -> str:
        """``2 messages skipped (a.mcap /stereo/centre/image 1, ...), 3 pairs dropped`` for a summary line."""
        def by_topic(counts: dict[tuple[str, str], int]) -> str:
            return ", ".join(f"{Path(source).name} {topic} {n}" for (source, topic), n in sorted(counts.items()))

        parts = [f"{self.messages_skipped} message{'s' * (self.messages_skipped != 1)} skipped"
                 + (f" ({by_topic(self.skipped)})" if self.skipped else "")]
        if self.repaired:
            parts.append(f"{self.messages_repaired} repaired ({by_topic(self.repaired)})")
        if self.skipped_pairs:
            parts.append(f"{self.skipped_pairs} pair{'s' * (self.skipped_pairs != 1)} dropped "
                         f"({'; '.join(f'{n} {why}' for why, n in self.pair_reasons.items())})")
        return ", ".join(parts)

    def record(self) -> dict[str, str]:
        """The ``vpr_mcap.problems`` metadata record (strings, as MCAP metadata are)."""
        def nested(counts: dict[tuple[str, str], int]) -> str:
            out: dict[str, dict[str, int]] = {}
            for (source, topic), n in sorted(counts.items()):
                out.setdefault(source, {})[topic] = n
            return json.dumps(out, sort_keys=True)

        return {
            "strict": str(self.strict).lower(),
            "messages_skipped": str(self.messages_skipped),
            "skipped_by_topic": nested(self.skipped),
            "messages_repaired": str(self.messages_repaired),
            "repaired_by_topic": nested(self.repaired),
            "first_problem": json.dumps({f"{s} {t}": text for (s, t), text in sorted(self.first.items())},
                                        sort_keys=True),
            "pairs_dropped": str(self.skipped_pairs),
            "pairs_dropped_why": json.dumps(self.pair_reasons, sort_keys=True),
            "pairs_dropped_indexes": json.dumps(self.pair_indexes),
            "stages_off": json.dumps(self.stages_off),
        }
