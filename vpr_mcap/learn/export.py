"""Annotated MCAP (``/vpr/pair_features``) to Parquet: one row per pair per method variant.

A ``vpr.PairFeatures`` message of matcher ``M`` becomes up to four rows, named as in the paper:

| method | n_matches | geometry (sum_euler_deg, norm_t_m, icp_ok, icp_status) |
|---|---|---|
| ``M`` | ``n_matches_raw`` (matcher output) | none (null) |
| ``M+icp`` | stage ``matches`` | ICP on all matches |
| ``M+icp+yolo`` | stage ``dynamic`` | ICP after dropping matches on dynamic objects |
| ``M+icp+yolo+ransac`` | stage ``ransac`` | ICP after the essential-matrix RANSAC |

A geometric variant is written only when its stage is present in the message. The per-stage counts
(``n_matches_raw``, ``n_matches_dynamic``, ``n_matches_ransac``) are copied to every row of the pair.
Where ICP did not run the pose features are null and ``icp_status`` says why (files annotated before
NaN replaced the sentinels carry 540 / 173.2 there: they are nulled by status, not by value).
``pair_index`` is the message's own (the pair's position in the run's pair list), and ``score`` goes on
the row of the variant the model scored (``scored_method``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

from vpr_mcap.contract import STAGE_METHOD_SUFFIX, TOPIC_PAIR_FEATURES
from vpr_mcap.errors import InputError
from vpr_mcap.io.integrity import check_file
from vpr_mcap.io.reader import iter_messages
from vpr_mcap.learn.schema import ICP_FAILED, ICP_OK, LABEL_UNKNOWN, build_table, write_table

__all__ = ["ExportConfig", "iter_pair_features", "pair_rows",
           "export_table", "export"]



@dataclass
class ExportConfig:
    """What to call the pair list of each input (default: the file name without ``.vpr.mcap``)."""

    pair_list: str | None = None


def default_pair_list(path: Path) -> str:
    """``night.vpr.mcap`` -> ``night``."""
    name = path.name
    for suffix in (".vpr.mcap", ".mcap"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def iter_pair_features(path: str | Path) -> Iterator[object]:
    """Yield the decoded ``vpr.PairFeatures`` messages of one MCAP file, in log-time order."""
    for _topic, _log_time, decoded in iter_messages(path, topics=[TOPIC_PAIR_FEATURES]):
        yield decoded


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def pair_rows(msg: object, pair_list: str = "", source: str = "") -> list[dict]:
    """The Parquet rows (one per method variant) of one PairFeatures message."""
    label = msg.label if msg.label in (0, 1) else LABEL_UNKNOWN
    common = {
        "pair_list": pair_list,
        "pair_index": msg.pair_index,
        "query_drive": msg.query_drive or None,
        "reference_drive": msg.reference_drive or None,
        "query_timestamp": msg.query_timestamp,
        "reference_timestamp": msg.reference_timestamp,
        "label": label,
        "matcher": msg.method,
        "n_matches_raw": msg.n_matches_raw,
        "n_matches_dynamic": msg.n_matches_dynamic,
        "n_matches_ransac": msg.n_matches_ransac,
        "n_keypoints_query": msg.n_keypoints_query,
        "n_keypoints_reference": msg.n_keypoints_reference,
        "distance_m": _finite_or_none(msg.distance_m),
        "source": source,
    }
    rows = [{**common, "method": msg.method, "n_matches": msg.n_matches_raw}]
    for stage in msg.stages:
        suffix = STAGE_METHOD_SUFFIX.get(stage.stage)
        if suffix is None:
            continue
        ok = bool(stage.icp_ok)
        rows.append({
            **common,
            "method": msg.method + suffix,
            "n_matches": stage.n_matches,
            "sum_euler_deg": _finite_or_none(stage.sum_euler_deg) if ok else None,
            "norm_t_m": _finite_or_none(stage.norm_t_m) if ok else None,
            "icp_ok": ok,
            "icp_status": ICP_OK if ok else (stage.icp_status or ICP_FAILED),
        })
    if msg.scored_method:
        for row in rows:
            if row["method"] == msg.scored_method:
                row["score"] = _finite_or_none(msg.score)
    return rows


def export_table(paths: Iterable[str | Path], config: ExportConfig | None = None,
                 progress: Callable[[Path, int], None] | None = None) -> pa.Table:
    """Read every input's pair features into one table; ``progress(path, n_pairs)`` after each file."""
    config = config or ExportConfig()
    rows: list[dict] = []
    seen: dict[tuple[str, str], Path] = {}  # ("file", resolved path) / ("content", hash) -> the input that had it
    keys: dict[tuple[str, int, str], Path] = {}  # (pair_list, pair_index, method) -> the input it came from
    for path in map(Path, paths):
        for key in (("file", str(path.resolve())), ("content", check_file(path).content_id)):
            if key in seen:
                raise InputError(path, f"given twice (same {key[0]} as {seen[key]}); export each annotated file once")
            seen[key] = path
        pair_list = config.pair_list or default_pair_list(path)
        messages = sorted(iter_pair_features(path), key=lambda m: m.pair_index)  # pair-list order
        if not messages:
            raise InputError(path, f"no {TOPIC_PAIR_FEATURES} messages (was it made by 'vpr-mcap annotate'?)")
        indices = [m.pair_index for m in messages]
        if len(set(indices)) != len(indices):
            repeated = next(i for i, j in zip(indices, indices[1:]) if i == j)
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
    return build_table(rows)


def export(paths: Iterable[str | Path], output: str | Path, config: ExportConfig | None = None,
           progress: Callable[[Path, int], None] | None = None) -> pa.Table:
    """Export annotated MCAP files to one Parquet file, written atomically."""
    table = export_table(paths, config, progress)
    write_table(table, output)
    return table
