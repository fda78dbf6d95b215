"""The Parquet schema of pair features: one row per pair per method variant (``docs/learn.md``).

``export`` (annotated MCAP) and the EE5346 importer (published features) both write this schema, so
``train`` and ``evaluate`` never need to know where a row came from.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute
import pyarrow.parquet as pq

from vpr_mcap.errors import InputError
from vpr_mcap.io.atomic import atomic_path
from vpr_mcap.io.inputs import MiB, is_regular_file, read_input, register_input
from vpr_mcap.verifier.columns import FEATURE_COLUMNS, ICP_COLUMNS, ICP_FAILED, ICP_OK, ICP_STATUSES
from vpr_mcap.verifier.rows import LABEL_UNKNOWN

__all__ = ["SCHEMA", "LABEL_UNKNOWN", "FEATURE_COLUMNS", "ICP_COLUMNS", "ICP_FAILED", "ICP_OK", "ICP_STATUSES",
           "build_table", "write_table", "read_table", "column_as_float"]

pc: Any = pyarrow.compute  # Arrow makes its compute functions at import: pyarrow's stubs name none of them
PIPED_TABLE_LIMIT = 256 * MiB  # a table read from a pipe is held in memory whole (a file is memory-mapped)
SCHEMA = pa.schema([
    pa.field("pair_list", pa.string(), nullable=False),
    pa.field("pair_index", pa.int32(), nullable=False),
    pa.field("query_drive", pa.string()),
    pa.field("reference_drive", pa.string()),
    pa.field("query_timestamp", pa.int64(), nullable=False),
    pa.field("reference_timestamp", pa.int64(), nullable=False),
    pa.field("label", pa.int8(), nullable=False),
    pa.field("method", pa.string(), nullable=False),
    pa.field("matcher", pa.string()),
    pa.field("n_matches", pa.int32()),  # null only where a score source publishes a score that is not a count
    pa.field("sum_euler_deg", pa.float64()),
    pa.field("norm_t_m", pa.float64()),
    pa.field("icp_rmse_m", pa.float64()),
    pa.field("n_points_3d", pa.int32()),
    pa.field("icp_ok", pa.bool_()),
    pa.field("icp_status", pa.string()),
    pa.field("n_matches_raw", pa.int32()),
    pa.field("n_matches_dynamic", pa.int32()),
    pa.field("n_matches_ransac", pa.int32()),
    pa.field("n_keypoints_query", pa.int32()),
    pa.field("n_keypoints_reference", pa.int32()),
    pa.field("depth_coverage_query", pa.float64()),
    pa.field("depth_coverage_reference", pa.float64()),
    pa.field("distance_m", pa.float64()),
    pa.field("score", pa.float64()),
    pa.field("probability", pa.float64()),
    pa.field("accepted", pa.bool_()),
    pa.field("source", pa.string()),
    pa.field("published_sum_euler", pa.float64()),
    pa.field("published_norm_t", pa.float64()),
    pa.field("pair_score", pa.float64()),
    pa.field("decision", pa.string()),
], metadata={b"vpr_mcap.schema": b"pair_features/4"})


def build_table(rows: Iterable[Mapping[str, object]]) -> pa.Table:
    """Build a table in :data:`SCHEMA` from dict rows; missing keys become nulls (NaN is kept as NaN)."""
    rows = list(rows)
    columns = {f.name: [row.get(f.name) for row in rows] for f in SCHEMA}
    return pa.Table.from_pydict(columns, schema=SCHEMA)


def write_table(table: pa.Table, target: str | Path) -> Path:
    """Write ``table`` atomically to ``target`` (Parquet, zstd), in :data:`SCHEMA` with the table's own metadata
    records beside the schema's."""
    target = Path(target)
    metadata = {**(table.schema.metadata or {}), **SCHEMA.metadata}
    with atomic_path(target, suffix=".parquet") as tmp:
        pq.write_table(table.cast(SCHEMA).replace_schema_metadata(metadata), tmp, compression="zstd")
    return target


def read_table(path: str | Path) -> pa.Table:
    """Read a pair-features Parquet file, checking that it has this schema's required columns."""
    path = Path(path)
    # a file is read by Arrow itself (memory-mapped pages, no copy); a pipe is read once into memory first
    if is_regular_file(path):
        register_input(path)
        source = path
    else:
        source = pa.BufferReader(read_input(path, "Parquet file", PIPED_TABLE_LIMIT).data)
    try:
        table = pq.read_table(source)
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputError(path, f"not a readable Parquet file ({exc})") from None
    missing = [f.name for f in SCHEMA if not f.nullable and f.name not in table.column_names]
    if missing:
        raise InputError(path, f"not a pair-features table: missing column(s) {missing}")
    check_types(table, path)
    refuse_repeated_pairs(table, path)
    return table


PAIR_KEY = ("pair_list", "pair_index", "method")  # one row per pair of a pair list and method variant


def refuse_repeated_pairs(table: pa.Table, path: str | Path) -> None:
    """One InputError when a (pair_list, pair_index, method) key has more than one row: every pair would count as
    often as it repeats in training and in every score (``export`` refuses such inputs too)."""
    counts = table.group_by(list(PAIR_KEY)).aggregate([("pair_index", "count")])
    repeated = counts.filter(pc.greater(counts.column("pair_index_count"), 1))
    if repeated.num_rows:
        first = repeated.slice(0, 1).to_pylist()[0]
        raise InputError(path, f"pair {first['pair_index']} of pair list {first['pair_list']!r} ({first['method']}) "
                               f"has {first['pair_index_count']} rows, and {repeated.num_rows - 1} more pair(s) "
                               "repeat: a pair-features table has one row per pair and method (two exports joined? "
                               "export each annotated file once)")


def _family(t: pa.DataType) -> str:
    for name, test in (("integer", pa.types.is_integer), ("floating-point", pa.types.is_floating),
                       ("string", lambda x: pa.types.is_string(x) or pa.types.is_large_string(x)),
                       ("boolean", pa.types.is_boolean), ("null", pa.types.is_null)):
        if test(t):
            return name
    return str(t)


def check_types(table: pa.Table, path: str | Path) -> None:
    """Every column of :data:`SCHEMA` the table has is of its kind (an integer column may be any integer width, a
    float column any number, a nullable column all null), and ``label`` holds only the numbers 1, 0 and -1: else
    one InputError naming the column, what it holds and what was expected."""
    for f in SCHEMA:
        if f.name not in table.column_names:
            continue
        got, want = _family(table.schema.field(f.name).type), _family(f.type)
        numbers = {"integer", "floating-point"}  # a float column of whole numbers is read as one, the label's too
        fits = (got == want or (want == "floating-point" and got == "integer") or (got == "null" and f.nullable)
                or (f.name == "label" and got in numbers))
        if not fits:
            raise InputError(path, f"column {f.name!r} holds {got} values ({table.schema.field(f.name).type}); a "
                                   f"pair-features table has {want} values there ({f.type})")
    labels = table.column("label")
    if labels.null_count:
        raise InputError(path, f"column 'label' has {labels.null_count} null value(s); use -1 for an unknown label")
    values = np.asarray(labels.to_numpy(zero_copy_only=False), dtype=float)
    bad = sorted({v for v in np.unique(values).tolist() if v not in (-1, 0, 1)}, key=str)
    if bad:
        raise InputError(path, f"column 'label' holds {bad[:5]}; labels are 1 (same place), 0 (not) or -1 (unknown)")


def column_as_float(table: pa.Table, name: str) -> np.ndarray:
    """Column ``name`` as float64 numpy, nulls as NaN."""
    column = table.column(name).cast(pa.float64())
    return np.asarray(column.to_numpy(zero_copy_only=False), dtype=float)
