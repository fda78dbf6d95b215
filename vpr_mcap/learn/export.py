"""Annotated MCAP (``/vpr/pair_features``) to Parquet: one row per pair per method variant.

A file annotated with several matchers has a pair-features topic per method (``/vpr/pair_features/<method>``):
every one is read, so each pair has the rows of each method, as the files of one run per matcher would give.

The rows are :func:`vpr_mcap.verifier.pair_rows` of each message (the same rows ``annotate --model``
scores), in pair-list order (``pair_index``), one file after another. Refused: an input given twice,
a file without distinct pair indices, and any duplicate (pair_list, pair_index, method) key. A message that
does not decode is skipped (:mod:`vpr_mcap.io.problems`; ``strict``: an error); pairs annotate dropped (their
frame could not be used) have no row, which a warning says; both are counted in the Parquet file's
``vpr_mcap.problems`` metadata.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import pyarrow as pa

from vpr_mcap.config import check, setting
from vpr_mcap.contract import METADATA_PROBLEMS, TOPIC_PAIR_FEATURES, is_topic_of
from vpr_mcap.errors import InputError, UnusableMessage
from vpr_mcap.io.integrity import check_file
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.reader import iter_messages, list_metadata, topic_message_counts
from vpr_mcap.learn.schema import build_table, write_table
from vpr_mcap.verifier.rows import check_pair_features, pair_rows

if TYPE_CHECKING:
    from vpr_mcap.messages import Decoded

log = logging.getLogger(__name__)

__all__ = ["ExportConfig", "iter_pair_features", "pair_rows", "export_table", "export"]

@dataclass
class ExportConfig:
    """What to call the pair list of each input (default: the file name without ``.vpr.mcap``)."""

    pair_list: str | None = setting(None, non_empty=True, help="pair-list name written on every row (default: each "
                                    "file's name)")

    def __post_init__(self) -> None:
        check(self)


def default_pair_list(path: Path) -> str:
    """``night.vpr.mcap`` -> ``night``."""
    name = path.name
    for suffix in (".vpr.mcap", ".mcap"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def iter_pair_features(path: str | Path, problems: MessageProblems | None = None) -> Iterator[Decoded]:
    """Yield the decoded ``vpr.PairFeatures`` messages of one MCAP file (of every method's topic), in log-time
    order; one that does not decode, or names no pair (:func:`~vpr_mcap.verifier.rows.check_pair_features`: an
    empty message), is skipped through ``problems`` (an error without), never made into a row."""
    topics = [t for t in topic_message_counts(path) if is_topic_of(t, TOPIC_PAIR_FEATURES)]
    if not topics:
        return
    for topic, log_time, decoded in iter_messages(path, topics=topics, problems=problems):
        try:
            check_pair_features(decoded)
        except UnusableMessage as exc:
            if problems is None:
                raise InputError(path, f"{topic} at {log_time} ns: {exc}") from None
            problems.skip(path, topic, log_time, str(exc))
            continue
        yield decoded


def pairs_dropped_by_annotate(path: Path) -> tuple[int, dict[str, int]]:
    """How many pairs annotate dropped from ``path`` (their frame could not be used), and why."""
    record = list_metadata(path).get(METADATA_PROBLEMS, {})
    try:
        return int(record.get("pairs_dropped", "0")), json.loads(record.get("pairs_dropped_why", "{}"))
    except (ValueError, TypeError):
        return 0, {}


def export_table(paths: Iterable[str | Path], config: ExportConfig | None = None,
                 progress: Callable[[Path, int], object] | None = None,
                 problems: MessageProblems | None = None) -> pa.Table:
    """Read every input's pair features into one table; ``progress(path, n_pairs)`` after each file. What
    was skipped (here, and the pairs annotate dropped) is counted in ``problems`` and the table's metadata."""
    config = config or ExportConfig()
    problems = problems if problems is not None else MessageProblems()
    dropped_by_annotate: dict[str, int] = {}
    rows: list[dict] = []
    seen: dict[tuple[str, str], Path] = {}  # ("file", resolved path) / ("content", hash) -> the input that had it
    keys: dict[tuple[str, int, str], Path] = {}  # (pair_list, pair_index, method) -> the input it came from
    paths = [Path(p) for p in paths]
    for path in paths:  # every input checked (a pipe, a damaged file) before the first is read
        check_file(path)
    for path in paths:
        for key in (("file", str(path.resolve())), ("content", check_file(path).content_id)):
            if key in seen:
                raise InputError(path, f"given twice (same {key[0]} as {seen[key]}); export each annotated file once")
            seen[key] = path
        pair_list = config.pair_list or default_pair_list(path)
        messages = sorted(iter_pair_features(path, problems), key=lambda m: m.pair_index)  # pair-list order
        dropped, why = pairs_dropped_by_annotate(path)
        if dropped:
            dropped_by_annotate[str(path)] = dropped
            log.warning(f"{path}: annotate dropped {dropped} pair{'s' * (dropped != 1)} ("
                        + "; ".join(f"{n} {reason}" for reason, n in why.items())
                        + "): they have no row (vpr_mcap.problems lists their pair_index)")
        if not messages:
            raise InputError(path, f"no {TOPIC_PAIR_FEATURES} messages (was it made by 'vpr-mcap annotate'?)")
        indices = [(m.pair_index, m.method) for m in messages]
        if len(set(indices)) != len(indices):
            repeated = next(i for i in indices if indices.count(i) > 1)[0]
            raise InputError(path, f"pair_index {repeated} appears more than once (annotated by a vpr-mcap older "
                                   "than pair_index? annotate it again)")
        for msg in messages:
            for row in pair_rows(msg, pair_list, str(path)):
                key = (row["pair_list"], row["pair_index"], row["method"])
                if key in keys:
                    raise InputError(path, f"pair {key[1]} of pair list {key[0]!r} ({key[2]}) is also in {keys[key]}: "
                                           "give each input its own pair list (--list-name, default the file name)")
                keys[key] = path
                rows.append(row)
        if progress:
            progress(path, len(messages))
    record = {**problems.record(), "pairs_dropped_by_annotate": json.dumps(dropped_by_annotate, sort_keys=True)}
    table = build_table(rows)
    return table.replace_schema_metadata({**(table.schema.metadata or {}), METADATA_PROBLEMS.encode():
                                          json.dumps(record, sort_keys=True).encode()})


def export(paths: Iterable[str | Path], output: str | Path, config: ExportConfig | None = None,
           progress: Callable[[Path, int], object] | None = None, problems: MessageProblems | None = None) -> pa.Table:
    """Export annotated MCAP files to one Parquet file, written atomically."""
    table = export_table(paths, config, progress, problems)
    write_table(table, output)
    return table
