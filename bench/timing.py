"""Timing helpers the benchmarks share."""

from __future__ import annotations

import gc
import time
import timeit
from collections.abc import Callable


def best_seconds(fn: Callable[[], object], repeat: int, clock: Callable[[], float] = time.perf_counter) -> float:
    """Least seconds of ``repeat`` calls of ``fn`` on ``clock`` (the call least disturbed by other jobs), with the
    garbage collector on, as in the commands (timeit turns it off unless told). The default clock is wall time;
    ``time.process_time`` gives this process's CPU seconds (all its threads): on a shared machine the work a
    call costs, where its wall time would be mostly the other jobs' share of the cores."""
    return min(timeit.repeat(fn, setup="gc.enable()", repeat=repeat, number=1, globals={"gc": gc}, timer=clock))
