"""Which pairs trained a model, so that ``evaluate`` never reports a model's fit to its own training rows as
its accuracy, and the held-out split by place that ``train --holdout`` and the demo use.

A pair is named by its two images (:data:`PAIR_KEY_COLUMNS`), hashed to 64 bits (:func:`pair_keys`), so the
record does not depend on the file, the row order, the method variant or the pair list's name: a renamed copy
of a table, a re-export of the same drives or the same list under another ``--list-name`` is recognised. A
model records (``summary["training"]``, :func:`training_record`):

- ``table``: the training table's file name and content id (the SHA-256 of its sorted pair keys);
- ``pair_lists``: per list trained on, its content id and its number of pairs;
- ``pairs``: the count and the keys of the pairs it was fitted on (8 bytes each, base64), which is what
  :func:`trained_mask` checks a table's rows against;
- ``holdout``: for ``train --holdout``, where each list's held-out part starts (:func:`split_by_place`).

The split by place: per pair list and query drive, the query images in time order along the route; the
last ``fraction`` of them and every pair they make are held out. A place is what a same-place pair shows: the
places of the held-out part are the images of its same-place pairs, and a same-place pair before the cut that
uses one of those images (a reference frame at the boundary, matched as the same place from both sides) is
left out of training too, so no place is on both sides. A different-place pair before the cut is about two
places and stays, even when one of them is held out: it says that its query is not there, nothing about which
held-out query is. What those gap pairs are is recorded by the cut and the trained keys.
"""

from __future__ import annotations

import base64
import hashlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute

pc: Any = pyarrow.compute  # Arrow makes its compute functions at import: pyarrow's stubs name none of them

__all__ = ["PAIR_KEY_COLUMNS", "pair_keys", "content_id", "Split", "split_by_place", "training_record",
           "trained_mask", "holdout_rows"]

PAIR_KEY_COLUMNS = ("query_drive", "reference_drive", "query_timestamp", "reference_timestamp")


def _image_names(rows: pa.Table, side: str) -> list[str]:
    drives = (rows.column(f"{side}_drive").to_pylist() if f"{side}_drive" in rows.column_names
              else [None] * rows.num_rows)
    times = rows.column(f"{side}_timestamp").to_pylist()
    return [f"{d or ''}@{int(t)}" for d, t in zip(drives, times, strict=True)]


def pair_keys(rows: pa.Table) -> np.ndarray:
    """(N,) uint64: a 64-bit BLAKE2b hash of each row's two images (drive and timestamp of query and reference)."""
    names = zip(_image_names(rows, "query"), _image_names(rows, "reference"), strict=True)
    return np.array([int.from_bytes(hashlib.blake2b(f"{q}|{r}".encode(), digest_size=8).digest(), "little")
                     for q, r in names], dtype=np.uint64)


def content_id(rows: pa.Table) -> str:
    """``pairs-sha256:<hex>`` of the sorted distinct pair keys: the same pairs give the same id in any file."""
    return "pairs-sha256:" + hashlib.sha256(np.unique(pair_keys(rows)).astype("<u8").tobytes()).hexdigest()


@dataclass
class Split:
    """Masks over a table's rows (train, held out; the rest is the gap) and where each held-out part starts."""

    train: np.ndarray
    test: np.ndarray
    starts: dict[str, dict[str, int]] = field(default_factory=dict)  # pair list -> query drive -> first held-out ns

    @property
    def gap(self) -> np.ndarray:
        return ~(self.train | self.test)


def split_by_place(rows: pa.Table, fraction: float) -> Split:
    """Hold out the last ``fraction`` of each pair list's query images (per query drive, in time order) and their
    pairs; train on the pairs before that which share no image with a held-out pair (module docstring)."""
    if not 0 < fraction < 1:
        raise ValueError(f"the held-out fraction must be in (0, 1), not {fraction!r}")
    lists = np.array(rows.column("pair_list").to_pylist(), dtype=object)
    query_names, reference_names = _image_names(rows, "query"), _image_names(rows, "reference")
    drives = np.array([q.rsplit("@", 1)[0] for q in query_names], dtype=object)
    times = rows.column("query_timestamp").to_numpy()
    test = np.zeros(rows.num_rows, dtype=bool)
    starts: dict[str, dict[str, int]] = {}
    for name in dict.fromkeys(lists):
        for drive in dict.fromkeys(drives[lists == name]):
            here = (lists == name) & (drives == drive)
            images = np.unique(times[here])
            start = images[min(int(np.floor(len(images) * (1 - fraction))), len(images) - 1)]
            starts.setdefault(str(name), {})[str(drive)] = int(start)
            test |= here & (times >= start)
    same_place = rows.column("label").to_numpy(zero_copy_only=False) == 1
    held_images = {n for i in np.flatnonzero(test & same_place) for n in (query_names[i], reference_names[i])}
    shares = np.array([q in held_images or r in held_images
                       for q, r in zip(query_names, reference_names, strict=True)], dtype=bool)
    return Split(train=~test & ~(shares & same_place), test=test, starts=starts)


def training_record(table: pa.Table, trained: pa.Table, source: str, starts: dict | None = None,
                    fraction: float | None = None) -> dict:
    """What a model records of its training rows ``trained``, taken from ``table`` (read from ``source``)."""
    keys = np.unique(pair_keys(trained)).astype("<u8")
    names = sorted(set(trained.column("pair_list").to_pylist()))
    lists = {}
    for name in names:
        rows = table.filter(pc.equal(table.column("pair_list"), name))
        lists[name] = {"content_id": content_id(rows), "pairs": int(len(np.unique(pair_keys(rows))))}
    return {"table": {"name": str(source), "content_id": content_id(table)}, "pair_lists": lists,
            "pairs": {"count": int(len(keys)), "keys": base64.b64encode(keys.tobytes()).decode("ascii")},
            "holdout": None if starts is None else {"fraction": fraction, "by": "query place", "starts": starts}}


def _trained_keys(record: dict) -> np.ndarray:
    pairs = (record or {}).get("pairs") or {}
    try:
        return np.frombuffer(base64.b64decode(pairs.get("keys", ""), validate=True), dtype="<u8")
    except (ValueError, TypeError):
        return np.zeros(0, dtype="<u8")


def trained_mask(record: dict | None, rows: pa.Table) -> np.ndarray:
    """(N,) True where a row's pair is one the model with training record ``record`` was fitted on."""
    keys = _trained_keys(record or {})
    if not len(keys) or rows.num_rows == 0:
        return np.zeros(rows.num_rows, dtype=bool)
    return np.isin(pair_keys(rows), keys)


def holdout_rows(record: dict | None, rows: pa.Table) -> np.ndarray | None:
    """(N,) True for the rows of ``rows`` (one pair list) in the part that ``train --holdout`` held out, when the
    record's holdout covers this list (same content id); None when it does not."""
    holdout = (record or {}).get("holdout") or {}
    if not holdout or rows.num_rows == 0:
        return None
    ids = {name: entry.get("content_id") for name, entry in ((record or {}).get("pair_lists") or {}).items()}
    here = content_id(rows)
    name = next((n for n, cid in ids.items() if cid == here), None)
    starts = (holdout.get("starts") or {}).get(name) if name is not None else None
    if not starts:
        return None
    drives = np.array([q.rsplit("@", 1)[0] for q in _image_names(rows, "query")], dtype=object)
    times = rows.column("query_timestamp").to_numpy()
    start = np.array([starts.get(d, np.iinfo(np.int64).max) for d in drives], dtype=np.int64)
    return times >= start
