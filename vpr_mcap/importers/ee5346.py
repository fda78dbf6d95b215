"""Importer for the EE5346 pair lists and the features published with the paper (``shared/data/ee5346``).

Writes the pair-features Parquet schema of :mod:`vpr_mcap.learn.schema`, one row per pair per method:
``sift``, ``orb``, ``pp`` (match counts) and ``pp+icp``, ``pp+icp+yolo``, ``pp+icp+yolo+ransac`` (the
published ``pp+icp+yolo+geo``), whose three rows are [n_matches, Sum(Euler), Norm(t)]; and for every
score source (:mod:`vpr_mcap.importers.pair_scores`; by default the folders of
:data:`~vpr_mcap.importers.ee5346_sources.SCORE_SOURCES` found in the folder, e.g. ``external_counts/``
as ``crayon``) its methods, ``crayon:aspanformer-removeego`` etc., on the same pairs.

Where ICP did not run the published arrays hold sentinels (173.2, -3, 540; see ``docs/results.md``).
They are mapped as ``export`` maps our own failures: the sentinel becomes null in ``sum_euler_deg`` /
``norm_t_m``, ``icp_ok`` is false and ``icp_status`` is ``failed`` (the published data does not say
why). Rows 2 and 3 are also kept exactly as published in ``published_sum_euler`` /
``published_norm_t``, which the paper-protocol reproduction trains on, so its numbers do not depend on
this mapping.

The published ``.npy`` files are pickles. :func:`load_npy_restricted` reads them with an unpickler
that admits only the few numpy callables an array needs and refuses anything else, so a crafted file
cannot run code.
"""

from __future__ import annotations

import io
import math
import os
import pickle
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from vpr_mcap.errors import InputError
from vpr_mcap.importers.ee5346_sources import SCORE_SOURCES
from vpr_mcap.importers.pair_scores import ScoreFile, read_scores, score_fields, score_files
from vpr_mcap.io.inputs import register_input
from vpr_mcap.learn.schema import ICP_FAILED, ICP_OK, LABEL_UNKNOWN, build_table
from vpr_mcap.pairs import Pair, read_pairs_ee5346

__all__ = ["DRIVES", "METHODS", "EE5346Importer", "load_npy_restricted", "pair_list_files", "import_pair_list",
           "import_ee5346", "default_score_sources"]

# EE5346 folder prefix -> (drive name, RobotCar traversal folder); see the data set's README.
DRIVES = {
    "autumn": ("Autumn", "2014-12-09-13-21-02"),
    "night": ("Night", "2014-12-16-18-44-24"),
    "suncloud": ("SunCloud", "2014-11-18-13-20-12"),
}
# Published key -> our method name (paper naming; "geo" is the essential-matrix RANSAC filter).
METHODS = {
    "sift": "sift",
    "orb": "orb",
    "pp": "pp",
    "pp+icp": "pp+icp",
    "pp+icp+yolo": "pp+icp+yolo",
    "pp+icp+yolo+geo": "pp+icp+yolo+ransac",
}
_GEOMETRY_KEYS = ("pp+icp", "pp+icp+yolo", "pp+icp+yolo+geo")
_PUBLISHED_SENTINELS = (173.20508075688772, -3.0, 540.0)  # values seen where ICP did not run
_LIST_NAME = re.compile(r"robotcar_q(?P<query>[A-Za-z]+)_db(?P<ref>[A-Za-z]+)_(?P<kind>[a-z]+)_final\.txt$")


def _numpy_callable(name: str) -> Callable:
    try:  # numpy >= 2
        from numpy._core import multiarray
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core import multiarray
    return getattr(multiarray, name)


class _NumpyOnlyUnpickler(pickle.Unpickler):
    """Admits ndarray/dtype reconstruction only; every other global is refused before it is looked up."""

    _ALLOWED = {
        ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
        ("numpy", "ndarray"), ("numpy", "dtype"),
    }

    def find_class(self, module: str, name: str) -> object:
        if (module, name) not in self._ALLOWED:
            raise pickle.UnpicklingError(f"refused to load {module}.{name}: only numpy arrays are allowed")
        if module == "numpy":
            return getattr(np, name)
        return _numpy_callable(name)


def load_npy_restricted(path: str | Path) -> object:
    """Load a ``.npy`` file; an object array is unpickled with the numpy-only unpickler and unwrapped."""
    path = Path(path)
    try:
        with path.open("rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            register_input(path)
            version = np.lib.format.read_magic(stream)
            reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, fortran, dtype = reader(stream)
            claimed = math.prod(shape) * dtype.itemsize
            if not dtype.hasobject and claimed > size - stream.tell():  # read whole before it is checked
                raise InputError(path, f"declares a {'x'.join(map(str, shape))} {dtype} array ({claimed:,} bytes) "
                                       f"but holds {size - stream.tell():,} bytes after its header")
            if not dtype.hasobject:
                stream.seek(0)
                return np.lib.format.read_array(stream, allow_pickle=False)
            payload = stream.read()
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except ValueError as exc:
        raise InputError(path, f"not a .npy file ({exc})") from None
    try:
        array = _NumpyOnlyUnpickler(io.BytesIO(payload)).load()
    except pickle.UnpicklingError as exc:
        raise InputError(path, f"unsafe or corrupt pickle: {exc}") from None
    except Exception as exc:  # a malformed pickle can fail in many ways; none of them runs code
        raise InputError(path, f"corrupt pickle ({type(exc).__name__}: {exc})") from None
    if not isinstance(array, np.ndarray):
        raise InputError(path, f"pickle holds a {type(array).__name__}, not a numpy array")
    return array.item() if array.shape == () else array


def pair_list_files(data_dir: str | Path) -> list[tuple[str, Path, Path]]:
    """``(pair list name, pair file, feature file)`` for every list in ``data_dir``, e.g. ``Night-easy``."""
    data_dir = Path(data_dir)
    pair_dir, feature_dir = data_dir / "pairs", data_dir / "published_features"
    if not pair_dir.is_dir():
        raise InputError(data_dir, "no 'pairs/' folder; expected the EE5346 layout (see its README)")
    found = []
    for pair_file in sorted(pair_dir.glob("robotcar_q*_db*_*_final.txt")):
        m = _LIST_NAME.match(pair_file.name)
        if not m:
            continue
        ref, kind = _drive(pair_file, m["ref"])[0], m["kind"]
        candidates = [feature_dir / f"db{m['ref']}_{kind}.npy", feature_dir / f"db{m['ref']}_{kind}_final.npy"]
        feature_file = next((c for c in candidates if c.is_file()), None)
        if feature_file is None:
            raise InputError(pair_file, f"no published features for it (looked for {candidates[0].name})")
        found.append((f"{ref}-{kind}", pair_file, feature_file))
    if not found:
        raise InputError(pair_dir, "no 'robotcar_q*_db*_*_final.txt' pair lists")
    return found


def _drive(path: Path, folder: str, line: int | None = None) -> tuple[str, str]:
    key = folder.split("_")[0].lower()
    if key not in DRIVES:
        raise InputError(path, f"unknown traversal {folder!r}; expected one of {sorted(DRIVES)}", line=line)
    return DRIVES[key]


def _check_features(path: Path, features: object, n_pairs: int) -> dict[str, np.ndarray]:
    if not isinstance(features, dict):
        raise InputError(path, f"expected a dict of arrays, found {type(features).__name__}")
    missing = [k for k in METHODS if k not in features]
    if missing:
        raise InputError(path, f"missing feature array(s) {missing}")
    for key in METHODS:
        array = features[key]
        expected = (3, n_pairs) if key in _GEOMETRY_KEYS else (n_pairs,)
        if not isinstance(array, np.ndarray) or array.shape != expected or array.dtype.kind not in "iuf":
            raise InputError(path, f"{key!r}: expected a numeric array of shape {expected}, "
                                   f"found {getattr(array, 'shape', type(array).__name__)}")
    return features


def _is_sentinel(value: float) -> bool:
    return any(math.isclose(value, s) for s in _PUBLISHED_SENTINELS)


def import_pair_list(name: str, pair_file: Path, feature_file: Path,
                     scores: list[ScoreFile] | None = None) -> list[dict]:
    """Rows for one pair list: every pair, every published method, then every score file of this list."""
    pairs = read_pairs_ee5346(pair_file)
    f = _check_features(feature_file, load_npy_restricted(feature_file), len(pairs))
    common = [_pair_fields(name, i, pair, pair_file) for i, pair in enumerate(pairs)]
    rows = []
    for key, method in METHODS.items():
        for i in range(len(pairs)):
            rows.append(_row(common[i], i, feature_file, key, method, f))
    for score in scores or []:
        for pair, fields in zip(common, score_fields(read_scores(score.path, len(pairs))), strict=True):
            rows.append({**pair, **fields, "method": score.method, "matcher": score.matcher,
                         "source": score.path.name})
    return rows


def _pair_fields(name: str, i: int, pair: Pair, pair_file: Path) -> dict:
    """The columns that name pair ``i`` of a list (the same on every method's row)."""
    return {
        "pair_list": name, "pair_index": i,
        "query_drive": _drive(pair_file, pair.query_folder or "", pair.line)[1],
        "reference_drive": _drive(pair_file, pair.reference_folder or "", pair.line)[1],
        "query_timestamp": pair.query_timestamp, "reference_timestamp": pair.reference_timestamp,
        "label": LABEL_UNKNOWN if pair.label is None else pair.label,
    }


def _row(pair: dict, i: int, feature_file: Path, key: str, method: str, f: dict[str, np.ndarray]) -> dict:
    row = {**pair, "method": method, "matcher": "pp" if key.startswith("pp") else key, "source": feature_file.name}
    if key not in _GEOMETRY_KEYS:
        count = int(f[key][i])
        return {**row, "n_matches": count, "n_matches_raw": count}
    n, sum_euler, norm_t = (float(v) for v in f[key][:, i])
    ok = not (_is_sentinel(sum_euler) or _is_sentinel(norm_t))
    return {
        **row, "n_matches": int(n),
        "sum_euler_deg": None if _is_sentinel(sum_euler) else sum_euler,
        "norm_t_m": None if _is_sentinel(norm_t) else norm_t,
        "icp_ok": ok, "icp_status": ICP_OK if ok else ICP_FAILED,
        "published_sum_euler": sum_euler, "published_norm_t": norm_t,
        "n_matches_raw": int(f["pp"][i]), "n_matches_dynamic": int(f["pp+icp+yolo"][0, i]),
        "n_matches_ransac": int(f["pp+icp+yolo+geo"][0, i]),
    }


def default_score_sources(data_dir: str | Path) -> dict[str, Path]:
    """The score sources of :data:`SCORE_SOURCES` that ``data_dir`` holds (name -> folder)."""
    found = {name: Path(data_dir) / folder for name, folder in SCORE_SOURCES.items()}
    return {name: folder for name, folder in found.items() if folder.is_dir()}


def import_ee5346(data_dir: str | Path, progress: Callable[[str, int], object] | None = None,
                  scores: Mapping[str, str | Path] | None = None) -> pa.Table:
    """All pair lists of ``data_dir`` as one pair-features table; ``progress(name, n_rows)`` per list.

    ``scores`` (source name -> folder) are the per-pair score sources to add; None: those of
    :func:`default_score_sources` (an empty mapping: none, the published features alone).
    """
    lists = pair_list_files(data_dir)
    sources = default_score_sources(data_dir) if scores is None else scores
    by_file: dict[str, list[ScoreFile]] = {}
    for source, folder in sources.items():
        for score in score_files(source, folder, [pair_file.name for _, pair_file, _ in lists]):
            by_file.setdefault(score.pair_file_name, []).append(score)
    rows = []
    for name, pair_file, feature_file in lists:
        new = import_pair_list(name, pair_file, feature_file, by_file.get(pair_file.name))
        rows.extend(new)
        if progress:
            progress(name, len(new))
    return build_table(rows)


@dataclass
class EE5346ImporterConfig:
    """Options of the ``ee5346`` importer."""

    scores: dict[str, str] = field(default_factory=dict)  # further score sources: name -> folder
    default_scores: bool = True  # also the sources of SCORE_SOURCES that the folder holds


class EE5346Importer:
    """The ``ee5346`` importer plugin (``vpr_mcap.importers``): an EE5346 folder as a pair-features table."""

    name = "ee5346"
    Config = EE5346ImporterConfig

    def __init__(self, **options: Any) -> None:  # checked by the Config dataclass
        self.config = EE5346ImporterConfig(**options)

    def read(self, source: str | Path, progress: Callable[[str, int], object] | None = None) -> pa.Table:
        """The pair-features table of the EE5346 folder ``source``."""
        c = self.config
        scores = {**(default_score_sources(source) if c.default_scores else {}), **c.scores}
        return import_ee5346(source, progress, scores)
