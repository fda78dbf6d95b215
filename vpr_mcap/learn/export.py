"""Annotated MCAP (``/vpr/pair_features``) to Parquet: one row per pair per method variant.

A ``vpr.PairFeatures`` message of matcher ``M`` becomes up to four rows, named as in the paper:

| method | n_matches | geometry (sum_euler_deg, norm_t_m, icp_ok) |
|---|---|---|
| ``M`` | ``n_matches_raw`` (matcher output) | none (null) |
| ``M+icp`` | stage ``matches`` | ICP on all matches |
| ``M+icp+yolo`` | stage ``dynamic`` | ICP after dropping matches on dynamic objects |
| ``M+icp+yolo+ransac`` | stage ``ransac`` | ICP after the essential-matrix RANSAC |

A geometric variant is written only when its stage is present in the message. The per-stage counts
(``n_matches_raw``, ``n_matches_dynamic``, ``n_matches_ransac``) are copied to every row of the pair.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

from vpr_mcap.contract import STAGE_METHOD_SUFFIX, TOPIC_PAIR_FEATURES
from vpr_mcap.errors import InputError
from vpr_mcap.io.reader import iter_messages
from vpr_mcap.learn.schema import LABEL_UNKNOWN, build_table, write_table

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


def pair_rows(msg: object, pair_list: str, pair_index: int, source: str) -> list[dict]:
    """The Parquet rows (one per method variant) of one PairFeatures message."""
    label = msg.label if msg.label in (0, 1) else LABEL_UNKNOWN
    common = {
        "pair_list": pair_list,
        "pair_index": pair_index,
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
        "distance_m": None if math.isnan(msg.distance_m) else msg.distance_m,
        "source": source,
    }
    rows = [{**common, "method": msg.method, "n_matches": msg.n_matches_raw}]
    for stage in msg.stages:
        suffix = STAGE_METHOD_SUFFIX.get(stage.stage)
        if suffix is None:
            continue
        rows.append({
            **common,
            "method": msg.method + suffix,
            "n_matches": stage.n_matches,
            "sum_euler_deg": stage.sum_euler_deg,
            "norm_t_m": stage.norm_t_m,
            "icp_ok": stage.icp_ok,
        })
    return rows


def export_table(paths: Iterable[str | Path], config: ExportConfig | None = None,
                 progress: Callable[[Path, int], None] | None = None) -> pa.Table:
    """Read every input's pair features into one table; ``progress(path, n_pairs)`` after each file."""
    config = config or ExportConfig()
    rows: list[dict] = []
    for path in map(Path, paths):
        pair_list = config.pair_list or default_pair_list(path)
        n = 0
        for n, msg in enumerate(iter_pair_features(path), start=1):
            rows.extend(pair_rows(msg, pair_list, n - 1, str(path)))
        if n == 0:
            raise InputError(path, f"no {TOPIC_PAIR_FEATURES} messages (was it made by 'vpr-mcap annotate'?)")
        if progress:
            progress(path, n)
    return build_table(rows)


def export(paths: Iterable[str | Path], output: str | Path, config: ExportConfig | None = None,
           progress: Callable[[Path, int], None] | None = None) -> pa.Table:
    """Export annotated MCAP files to one Parquet file, written atomically."""
    table = export_table(paths, config, progress)
    write_table(table, output)
    return table
