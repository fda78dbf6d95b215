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

The format is told from the content (:func:`read_pairs`), not the file name. Bad lines raise
:class:`~vpr_mcap.errors.InputError` with the file and line number and say what was expected and what was
found (a CSV without its header, a missing comma, a digit that is not ASCII, a label that is not 0 or 1).
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass
from pathlib import Path

from vpr_mcap.errors import InputError
from vpr_mcap.io.inputs import MiB, read_input_text

__all__ = ["Pair", "read_pairs", "read_pairs_csv", "read_pairs_ee5346", "CSV_COLUMNS"]

CSV_COLUMNS = ("query_timestamp", "reference_timestamp", "label", "query_drive", "reference_drive")
_REQUIRED = ("query_timestamp", "reference_timestamp")
_US_TO_NS = 1000
CSV_HEADER_EXAMPLE = "query_timestamp,reference_timestamp,label"
EE5346_EXAMPLE = "<folder>/<timestamp>.jpg, <folder>/<timestamp>.jpg[, label]"
_DIGITS = re.compile(r"[0-9]+")  # ASCII only: str.isdigit() and int() also take '²', '١' and '1_000'
_IMAGE_NAME = re.compile(r"\S+\.(jpe?g|png)", re.IGNORECASE)
_INT64_MAX = (1 << 63) - 1
PAIR_LIST_LIMIT = 64 * MiB  # about a million pairs; a list that never ends (/dev/zero, `yes`) stops here
LONGEST_LINE = 4096  # characters: a pair list line names two images and a label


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
    """Read a pair list, the format told from its first content line: a CSV header names
    ``query_timestamp``, an EE5346 line holds image names; anything else (a CSV without its header, other
    text) is refused saying what was expected and what was found."""
    path = Path(path)
    text = _read_text(path)
    for n, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if any(column in stripped for column in _REQUIRED):
            return read_pairs_csv(path, text)
        if _IMAGE_NAME.search(stripped):
            return read_pairs_ee5346(path, text)
        cells = [c.strip() for c in re.split(r"[,;\t ]+", stripped) if c.strip()]
        if cells and all(_DIGITS.fullmatch(c) for c in cells):
            raise InputError(path, f"a CSV pair list without its header: expected the first line to name the columns "
                                   f"('{CSV_HEADER_EXAMPLE}'), found {_shown(stripped)}", line=n)
        raise InputError(path, f"not a pair list: expected a CSV header ('{CSV_HEADER_EXAMPLE}') or an EE5346 line "
                               f"('{EE5346_EXAMPLE}'), found {_shown(stripped)}", line=n)
    raise InputError(path, "pair list is empty")


def _shown(text: str, limit: int = 80) -> str:
    """``text`` quoted for a message, cut to ``limit`` characters."""
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _missing_comma(cells: list[str]) -> str:
    """`` (a missing comma?)`` when a cell holds two values separated by spaces, else ``""``."""
    return " (a missing comma?)" if any(len(c.split()) > 1 for c in cells) else ""


def csv_table(path: Path, text: str, what: str) -> tuple[int, list[str], list[tuple[int, list[str]]]]:
    """A CSV file with a header whose ``#`` lines and blank lines are ignored: the header's line number, its
    columns, and each row's line number and cells (as many as the columns, else one line naming the row)."""
    numbered = [(n, line) for n, line in enumerate(text.splitlines(), start=1)
                if line.strip() and not line.lstrip().startswith("#")]
    if not numbered:
        raise InputError(path, f"{what} is empty")
    cells = [(n, _csv_cells(path, n, line)) for n, line in numbered]
    (header_line, columns), rows = cells[0], cells[1:]
    if len(columns) == 1:
        other = next((d for d in (";", "\t", "|") if d in columns[0]), None)
        if other is not None:
            raise InputError(path, f"the header's columns are separated by {other!r}: expected commas "
                                   f"({','.join(columns[0].split(other))!r})", line=header_line)
    for n, row in rows:
        if len(row) != len(columns):
            raise InputError(path, f"expected {len(columns)} fields ({','.join(columns)}), found {len(row)}: "
                                   f"{_shown(','.join(row))}{_missing_comma(row)}", line=n)
    return header_line, columns, rows


def _csv_cells(path: Path, n: int, line: str) -> list[str]:
    """The cells of one CSV line, stripped; a line the csv module refuses (a quote left open, a field beyond its
    limit) is one error naming the line."""
    try:
        return [c.strip() for c in next(csv.reader(io.StringIO(line)), [])]
    except csv.Error as exc:
        raise InputError(path, f"not a CSV line ({exc})", line=n) from None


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
        row = dict(zip(columns, cells, strict=True))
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
        if len(cells) not in (2, 3) or len(_IMAGE_NAME.findall(cells[0])) > 1:
            raise InputError(path, f"expected '{EE5346_EXAMPLE}' (comma-separated), found {len(cells)} fields: "
                                   f"{_shown(line.strip())}{_missing_comma(cells)}", line=n)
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
    """The pair list's text: read once (a pipe works), at most :data:`PAIR_LIST_LIMIT` bytes, BOM dropped, no line
    longer than :data:`LONGEST_LINE` (the line that is named), one-line errors."""
    text = read_input_text(path, "pair list", PAIR_LIST_LIMIT)
    for n, line in enumerate(text.splitlines(), start=1):
        if len(line) > LONGEST_LINE:
            raise InputError(path, f"line of {len(line):,} characters: a pair list line is at most {LONGEST_LINE:,} "
                                   f"(it begins {_shown(line[:40])})", line=n)
    return text


def _parse_image_name(path: Path, line: int, name: str) -> tuple[str, int]:
    """Split ``folder/1418133900097164.jpg`` into the folder and the microsecond timestamp."""
    folder, _, file = name.replace("\\", "/").rpartition("/")
    stem, dot, ext = file.rpartition(".")
    if not dot or ext.lower() not in ("jpg", "jpeg", "png"):
        raise InputError(path, f"image name {name!r} is not '<folder>/<timestamp>.jpg'{_missing_comma([name])}",
                         line=line)
    if not _DIGITS.fullmatch(stem):
        raise InputError(path, f"image name {name!r} is not '<folder>/<timestamp>.jpg': its timestamp {stem!r} holds "
                               f"{_not_ascii_digits(stem)}, expected the ASCII digits 0-9 (microseconds)", line=line)
    us = int(stem)
    if us * _US_TO_NS > _INT64_MAX:
        raise InputError(path, f"image name {name!r}: {us} is too large for microseconds "
                               f"({us * _US_TO_NS} ns is beyond "
                               f"an int64 of nanoseconds); EE5346 names carry microseconds ({len(str(us))} digits "
                               "here, 16 in RobotCar's): are these nanoseconds? divide them by 1,000", line=line)
    return folder, us


def _not_ascii_digits(text: str, shown: int = 3) -> str:
    """``'²', '³'`` (and how many more): the characters of ``text`` that are not the ASCII digits."""
    odd = sorted({c for c in text if not "0" <= c <= "9"})
    more = f" and {len(odd) - shown} more" if len(odd) > shown else ""
    return ", ".join(repr(c) for c in odd[:shown]) + more


def _check_int64(path: Path, line: int, what: str, value_ns: int) -> None:
    """An InputError unless ``value_ns`` fits an int64 of nanoseconds (the MCAP time)."""
    if value_ns > _INT64_MAX:
        raise InputError(path, f"{what}: {value_ns} ns is beyond any time an int64 of nanoseconds holds", line=line)


def _parse_int(path: Path, line: int, column: str, value: str) -> int:
    """A timestamp column: ASCII digits, nanoseconds; otherwise a message saying what the value is."""
    if _DIGITS.fullmatch(value):
        _check_int64(path, line, column, int(value))
        return int(value)
    digits = value.lstrip("+-")
    if digits and _DIGITS.fullmatch(digits):
        hint = ": a signed number, expected the digits of a time"
    elif digits and all(c.isdigit() for c in digits):
        hint = f": it holds {_not_ascii_digits(digits)}, not only the ASCII digits 0-9"
    elif re.fullmatch(r"[+-]?([0-9]+\.[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?|[+-]?[0-9]+[eE][+-]?[0-9]+", value):
        hint = ": a decimal number, expected an integer of nanoseconds"
    else:
        hint = ""
    raise InputError(path, f"{column} {value!r} is not an integer (nanoseconds){hint}", line=line)


_LABELS = {"0": 0, "1": 1, "0.0": 0, "1.0": 1, "": None, "-1": None, "-1.0": None}  # x.0: spreadsheets, pandas


def _parse_label(path: Path, line: int, value: str) -> int | None:
    if value in _LABELS:
        return _LABELS[value]
    raise InputError(path, f"label {value!r} is not 0, 1 or empty (1: same place, 0: not, empty: unknown)", line=line)
