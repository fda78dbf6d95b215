"""Timing helpers the benchmarks share."""

from __future__ import annotations

import gc
import timeit
from collections.abc import Callable


def best_seconds(fn: Callable[[], object], repeat: int) -> float:
    """Least wall seconds of ``repeat`` calls of ``fn`` (the call least disturbed by other jobs), with the garbage
    collector on, as in the commands (timeit turns it off unless told)."""
    return min(timeit.repeat(fn, setup="gc.enable()", repeat=repeat, number=1, globals={"gc": gc}))
