"""Per-frame cache: features and detections computed once per (drive, timestamp, configuration).

On disk: ``root/<drive>/<config key>/<timestamp_ns>.npz``; a configuration change gives a new key
and so a new folder, which is how stale entries are never read. ``root=None`` keeps it in memory.

Each entry carries what it is (format, drive, timestamp, key) and a SHA-256 over that and every
array's name, dtype, shape and bytes. An entry is used only when the file loads, the checksum and the
names match, and the caller's ``check`` (its schema: keys, shapes) passes; anything else (a damaged or
truncated file, an entry from elsewhere, a hand-edited one) is recomputed and rewritten with one
warning naming it, so a broken entry never crashes a run or changes a result.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vpr_mcap.errors import InputError
from vpr_mcap.io.atomic import atomic_output
from vpr_mcap.io.outputs import make_folders

Arrays = dict[str, np.ndarray]
Check = Callable[[Arrays], object]  # raises KeyError/ValueError/TypeError/IndexError when the arrays are wrong

ENTRY_FORMAT = 1
_INFO, _CHECKSUM = "__entry__", "__sha256__"
_LOAD_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, KeyError, IndexError, TypeError)

log = logging.getLogger(__name__)


@dataclass
class CacheStats:
    hits: int = 0
    misses: int = 0
    bad: int = 0  # entries found damaged or wrong, recomputed


def _safe(part: str) -> str:
    """A path component made of safe characters only."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", part) or "_"


def _checksum(info: bytes, arrays: Arrays) -> np.ndarray:
    """SHA-256 over the entry's identity and every array's name, dtype, shape and bytes, as uint8."""
    h = hashlib.sha256(info)
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(json.dumps([name, a.dtype.str, list(a.shape)]).encode())
        h.update(a.tobytes())
    return np.frombuffer(h.digest(), dtype=np.uint8)


class FrameCache:
    """Map (drive id, timestamp ns, config key) -> arrays, on disk (``root``) or in memory."""

    def __init__(self, root: str | Path | None = None) -> None:
        self.root = Path(root) if root is not None else None
        self._memory: dict[tuple[str, int, str], Arrays] = {}
        self.stats = CacheStats()
        if self.root is not None:  # made now, so that a folder that cannot be made is said before any work
            try:
                make_folders(self.root)
            except OSError as exc:
                raise InputError(self.root, f"the frame cache folder cannot be made ({exc.strerror or exc}: "
                                            f"{exc.filename or self.root}); give another --cache-dir") from None

    def path(self, drive_id: str, timestamp_ns: int, key: str) -> Path:
        assert self.root is not None
        return self.root / _safe(drive_id) / _safe(key) / f"{int(timestamp_ns)}.npz"

    @staticmethod
    def _info(drive_id: str, timestamp_ns: int, key: str) -> bytes:
        return json.dumps({"format": ENTRY_FORMAT, "drive": drive_id, "timestamp_ns": int(timestamp_ns),
                           "key": key}, sort_keys=True).encode()

    def get(self, drive_id: str, timestamp_ns: int, key: str, check: Check | None = None) -> Arrays | None:
        """The stored arrays, or None when absent; a damaged or wrong entry counts as absent (one warning)."""
        if self.root is None:
            return self._memory.get((drive_id, int(timestamp_ns), key))
        path = self.path(drive_id, timestamp_ns, key)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
            problem = self._problem(arrays, drive_id, timestamp_ns, key, check)
        except _LOAD_ERRORS as exc:
            problem = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        if problem is None:
            return arrays
        self.stats.bad += 1
        log.warning("frame cache entry %s is unusable (%s); recomputing it", path, problem)
        return None

    def _problem(self, arrays: Arrays, drive_id: str, timestamp_ns: int, key: str, check: Check | None) -> str | None:
        """What is wrong with a loaded entry (None: nothing); strips the bookkeeping arrays off ``arrays``."""
        if _INFO not in arrays or _CHECKSUM not in arrays:
            return "no checksum"
        info, stored = arrays.pop(_INFO).tobytes(), arrays.pop(_CHECKSUM)
        if info != self._info(drive_id, timestamp_ns, key):
            return "written for another drive, frame or configuration"
        if not np.array_equal(stored, _checksum(info, arrays)):
            return "checksum mismatch"
        if check is not None:
            check(arrays)
        return None

    def put(self, drive_id: str, timestamp_ns: int, key: str, arrays: Arrays) -> None:
        if self.root is None:
            self._memory[(drive_id, int(timestamp_ns), key)] = arrays
            return
        info = self._info(drive_id, timestamp_ns, key)
        # replace=True: an entry is the same whoever writes it, so a concurrent run's copy may be replaced
        with atomic_output(self.path(drive_id, timestamp_ns, key), replace=True) as (_, handle):
            np.savez(handle, **arrays, **{_INFO: np.frombuffer(info, dtype=np.uint8),
                                          _CHECKSUM: _checksum(info, arrays)})

    def get_or_compute(self, drive_id: str, timestamp_ns: int, key: str, compute: Callable[[], Arrays],
                       check: Check | None = None) -> Arrays:
        """Stored arrays if present and sound, else ``compute()`` stored and returned."""
        found = self.get(drive_id, timestamp_ns, key, check)
        if found is not None:
            self.stats.hits += 1
            return found
        self.stats.misses += 1
        arrays = compute()
        self.put(drive_id, timestamp_ns, key, arrays)
        return arrays
