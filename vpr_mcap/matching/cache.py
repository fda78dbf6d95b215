"""Per-frame cache: features and detections computed once per (drive, timestamp, configuration).

On disk: ``root/<drive>/<config key>/<timestamp_ns>.npz``; a configuration change gives a new key
and so a new folder, which is how stale entries are never read. ``root=None`` keeps it in memory.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vpr_mcap.io.atomic import atomic_output

Arrays = dict[str, np.ndarray]


@dataclass
class CacheStats:
    hits: int = 0
    misses: int = 0


def _safe(part: str) -> str:
    """A path component made of safe characters only."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", part) or "_"


class FrameCache:
    """Map (drive id, timestamp ns, config key) -> arrays, on disk (``root``) or in memory."""

    def __init__(self, root: str | Path | None = None) -> None:
        self.root = Path(root) if root is not None else None
        self._memory: dict[tuple[str, int, str], Arrays] = {}
        self.stats = CacheStats()

    def path(self, drive_id: str, timestamp_ns: int, key: str) -> Path:
        assert self.root is not None
        return self.root / _safe(drive_id) / _safe(key) / f"{int(timestamp_ns)}.npz"

    def get(self, drive_id: str, timestamp_ns: int, key: str) -> Arrays | None:
        """The stored arrays, or None. A corrupt file counts as missing (it is recomputed)."""
        if self.root is None:
            return self._memory.get((drive_id, int(timestamp_ns), key))
        path = self.path(drive_id, timestamp_ns, key)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                return {name: data[name] for name in data.files}
        except (OSError, ValueError, EOFError):
            return None

    def put(self, drive_id: str, timestamp_ns: int, key: str, arrays: Arrays) -> None:
        if self.root is None:
            self._memory[(drive_id, int(timestamp_ns), key)] = arrays
            return
        with atomic_output(self.path(drive_id, timestamp_ns, key)) as (_, handle):
            np.savez(handle, **arrays)

    def get_or_compute(self, drive_id: str, timestamp_ns: int, key: str, compute: Callable[[], Arrays]) -> Arrays:
        """Stored arrays if present, else ``compute()`` stored and returned."""
        found = self.get(drive_id, timestamp_ns, key)
        if found is not None:
            self.stats.hits += 1
            return found
        self.stats.misses += 1
        arrays = compute()
        self.put(drive_id, timestamp_ns, key, arrays)
        return arrays
