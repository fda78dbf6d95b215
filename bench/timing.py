"""Timing helpers the benchmarks share."""

from __future__ import annotations

import time
from collections.abc import Callable


def best_seconds(fn: Callable[[], object], repeat: int, clock: Callable[[], float] = time.perf_counter) -> float:
    """Least seconds of ``repeat`` calls of ``fn`` on ``clock`` (the call least disturbed by other jobs). The
    default clock is wall time; ``time.process_time`` gives this process's CPU seconds (all its threads): on a
    shared machine the work a call costs, where its wall time would be mostly the other jobs' share."""
    times = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return min(times)
