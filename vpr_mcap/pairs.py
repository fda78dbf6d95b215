"""Pair lists: which query frame is compared with which reference frame, and the answer when known.

Two formats are read, both into :class:`Pair` records with int64 **nanosecond** timestamps (the
project's time unit, ``docs/channels.md``):

* **CSV** (the project's own). A header line is required; ``#`` lines and blank lines are ignored::

      query_timestamp,reference_timestamp,label
      1418133900097164000,1418756902148236000,1
      1418133909283376000,1418756911709443000,

  ``query_timestamp`` and ``reference_timestamp`` (integers, nanoseconds) are required; ``label``
  (``1`` same place, ``0`` not, empty = unknown), ``query_drive`` and ``reference_drive`` are optional.
  Columns may come in any order.

* **EE5346 text** (the benchmark's lists): ``<folder>/<timestamp>.jpg, <folder>/<timestamp>.jpg[, label]``
  with RobotCar **microsecond** timestamps, e.g.
  ``Autumn_mini_query/1418133900097164.jpg, Night_mini_ref/1418756902148236.jpg, 1``. The folder is
  kept (``query_folder``) so a converter can map it to a drive.

Bad lines raise :class:`~vpr_mcap.errors.InputError` with the file and line number.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

from vpr_mcap.errors import InputError
from vpr_mcap.io.inputs import read_input_text

__all__ = ["Pair", "read_pairs", "read_pairs_csv", "read_pairs_ee5346", "CSV_COLUMNS"]

CSV_COLUMNS = ("query_timestamp", "reference_timestamp", "label", "query_drive", "reference_drive")
_REQUIRED = ("query_timestamp", "reference_timestamp")
_US_TO_NS = 1000


@dataclass(frozen=True)
class Pair:
    """One query/reference pair; timestamps in ns, ``label`` None when unknown."""

    query_timestamp: int
    reference_timestamp: int
    label: int | None = None
    query_drive: str | None = None
    reference_drive: str | None = None
    query_folder: str | None = None  # EE5346 only: the folder part of the image name
    reference_folder: str | None = None
    line: int = 0  # 1-based line in the source file


def read_pairs(path: str | Path) -> list[Pair]:
    """Read a pair list, choosing the format from the first content line (CSV has a header)."""
    path = Path(path)
    text = _read_text(path)
    for line in text.splitlines():
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            if "query_timestamp" in stripped:
                return read_pairs_csv(path, text)
            return read_pairs_ee5346(path, text)
    raise InputError(path, "pair list is empty")


def csv_table(path: Path, text: str, what: str) -> tuple[int, list[str], list[tuple[int, list[str]]]]:
    """A CSV file with a header whose ``#`` lines and blank lines are ignored: the header's line number, its
    columns, and each row's line number and cells (as many as the columns, else one line naming the row)."""
    numbered = [(n, line) for n, line in enumerate(text.splitlines(), start=1)
                if line.strip() and not line.lstrip().startswith("#")]
    if not numbered:
        raise InputError(path, f"{what} is empty")
    cells = [(n, [c.strip() for c in next(csv.reader(io.StringIO(line)))]) for n, line in numbered]
    (header_line, columns), rows = cells[0], cells[1:]
    for n, row in rows:
        if len(row) != len(columns):
            raise InputError(path, f"expected {len(columns)} fields, found {len(row)}", line=n)
    return header_line, columns, rows


def read_pairs_csv(path: str | Path, text: str | None = None) -> list[Pair]:
    """Read the project's CSV pair list (header with ``query_timestamp,reference_timestamp[,label]``)."""
    path = Path(path)
    text = _read_text(path) if text is None else text
    header_line, columns, table = csv_table(path, text, "pair list")
    unknown = [c for c in columns if c not in CSV_COLUMNS]
    if unknown:
        raise InputError(path, f"unknown column(s) {unknown}; expected some of {list(CSV_COLUMNS)}", line=header_line)
    missing = [c for c in _REQUIRED if c not in columns]
    if missing:
        raise InputError(path, f"header lacks required column(s) {missing}", line=header_line)
    pairs = []
    for n, cells in table:
        row = dict(zip(columns, cells))
        pairs.append(Pair(
            query_timestamp=_parse_int(path, n, "query_timestamp", row["query_timestamp"]),
            reference_timestamp=_parse_int(path, n, "reference_timestamp", row["reference_timestamp"]),
            label=_parse_label(path, n, row.get("label", "")),
            query_drive=row.get("query_drive") or None,
            reference_drive=row.get("reference_drive") or None,
            line=n,
        ))
    return pairs


def read_pairs_ee5346(path: str | Path, text: str | None = None) -> list[Pair]:
    """Read an EE5346 list: ``<folder>/<us>.jpg, <folder>/<us>.jpg[, label]`` per line."""
    path = Path(path)
    text = _read_text(path) if text is None else text
    pairs = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        if len(cells) not in (2, 3):
            raise InputError(path, f"expected 'query.jpg, reference.jpg[, label]', found {len(cells)} fields", line=n)
        q_folder, q_us = _parse_image_name(path, n, cells[0])
        r_folder, r_us = _parse_image_name(path, n, cells[1])
        pairs.append(Pair(
            query_timestamp=q_us * _US_TO_NS,
            reference_timestamp=r_us * _US_TO_NS,
            label=_parse_label(path, n, cells[2] if len(cells) == 3 else ""),
            query_folder=q_folder,
            reference_folder=r_folder,
            line=n,
        ))
    if not pairs:
        raise InputError(path, "pair list is empty")
    return pairs


def _read_text(path: Path) -> str:
    return read_input_text(path, "pair list")  # read once (a pipe works), one-line errors, BOM dropped


def _parse_image_name(path: Path, line: int, name: str) -> tuple[str, int]:
    """Split ``folder/1418133900097164.jpg`` into the folder and the microsecond timestamp."""
    folder, _, file = name.replace("\\", "/").rpartition("/")
    stem, dot, ext = file.rpartition(".")
    if not dot or ext.lower() not in ("jpg", "jpeg", "png") or not stem.isdigit():
        raise InputError(path, f"image name {name!r} is not '<folder>/<timestamp>.jpg'", line=line)
    return folder, int(stem)


def _parse_int(path: Path, line: int, column: str, value: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise InputError(path, f"{column} {value!r} is not an integer (nanoseconds)", line=line) from None


def _parse_label(path: Path, line: int, value: str) -> int | None:
    if value == "" or value == "-1":
        return None
    if value in ("0", "1"):
        return int(value)
    raise InputError(path, f"label {value!r} is not 0, 1 or empty", line=line)
