"""Per-pair scores published by another project, aligned with a pair list: line ``i`` scores pair ``i``.

A *score source* is a folder with one folder per method, each holding one file per pair list it scores,
named ``<anything><pair list file name>``; e.g. the EE5346 counts of Crayon-new's project::

    external_counts/Aspanformer_RemoveEgo/match_points_cnt_robotcar_qAutumn_dbNight_easy_final.txt

Each method becomes the method ``<source>:<method>`` of the pair-features table (lower case, ``_`` as
``-``: ``crayon:aspanformer-removeego``), on the same pairs as the list's other methods, so ``evaluate``
scores it beside them and a verifier can read it (``n_matches@crayon:aspanformer-removeego``). A file
of whole numbers is a match count (``n_matches``); any other finite numbers are a score
(``pair_score``, higher = more likely the same place). A file with another number of lines than its
pair list, or a line that is not a finite number, is refused naming the file and the line.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vpr_mcap.errors import InputError
from vpr_mcap.io.inputs import MiB, read_file

__all__ = ["ScoreFile", "method_name", "score_files", "read_scores", "score_fields"]

SCORE_FILE_LIMIT = 64 * MiB  # one number per pair: a million pairs is about 20 MB
_SOURCE_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]*$")


@dataclass(frozen=True)
class ScoreFile:
    """One published score file: the method it is of (``source:method``), the pair list file it scores."""

    method: str
    matcher: str  # the method's first word (``aspanformer``), the matcher column of its rows
    path: Path
    pair_file_name: str


def method_name(source: str, folder: str) -> str:
    """``crayon`` + ``Aspanformer_RemoveEgo`` -> ``crayon:aspanformer-removeego``."""
    return f"{source}:{folder.lower().replace('_', '-')}"


def score_files(source: str, folder: str | Path, pair_file_names: list[str]) -> list[ScoreFile]:
    """Every score file of the source ``folder`` (methods in name order), matched to one of ``pair_file_names``.

    A file that names none of them is refused: a score must never be put on the pairs of another list.
    """
    folder = Path(folder)
    if not _SOURCE_NAME.match(source):
        raise InputError(source, "a score source's name must be lower-case letters, digits, '-' or '_'")
    if not folder.is_dir():
        raise InputError(folder, "no such folder of per-pair scores")
    found = []
    for method_dir in sorted(p for p in folder.iterdir() if p.is_dir()):
        for path in sorted(p for p in method_dir.iterdir() if p.is_file()):
            names = [n for n in pair_file_names if path.name.endswith(n)]
            if not names:
                raise InputError(path, f"names no pair list of this folder ({', '.join(sorted(pair_file_names))})")
            method = method_name(source, method_dir.name)
            found.append(ScoreFile(method, method.split(":", 1)[1].split("-")[0], path, max(names, key=len)))
    if not found:
        raise InputError(folder, "no per-pair score files (expected <method>/<prefix><pair list file name>)")
    return found


def read_scores(path: str | Path, n_pairs: int) -> np.ndarray:
    """The ``n_pairs`` scores of one file, one finite number per line, as float64."""
    path = Path(path)
    try:
        lines = read_file(path, "score file", SCORE_FILE_LIMIT).decode("utf-8").splitlines()
    except UnicodeDecodeError:
        raise InputError(path, "not a text file of per-pair scores (not UTF-8)") from None
    values = []
    for n, line in enumerate(lines, start=1):
        try:
            value = float(line)
        except ValueError:
            raise InputError(path, f"expected one number per line, found {line.strip()[:40]!r}", line=n) from None
        if not math.isfinite(value):
            raise InputError(path, f"score {line.strip()!r} is not a finite number", line=n)
        values.append(value)
    if len(values) != n_pairs:
        raise InputError(path, f"{len(values)} scores for a pair list of {n_pairs} pairs (one line per pair, in order)")
    return np.asarray(values, dtype=np.float64)


def score_fields(scores: np.ndarray) -> list[dict[str, object]]:
    """Per pair, the table columns a score sets: ``n_matches`` for whole numbers (counts), else ``pair_score``."""
    if np.all(scores == np.round(scores)) and scores.min() >= 0 and scores.max() < 2**31:
        return [{"n_matches": int(v), "n_matches_raw": int(v)} for v in scores]
    return [{"pair_score": float(v)} for v in scores]
