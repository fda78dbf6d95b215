"""Wall-clock time of work: the one stopwatch behind every step time the library reports and every benchmark
figure (``time.perf_counter``: monotonic, the finest clock there is)."""

from __future__ import annotations

import time


class Timer:
    """A stopwatch started when made: ``with Timer() as t: ...`` then ``t.seconds`` (inside the block: so far);
    or, for steps one after another, ``seconds["step"] = t.lap()`` after each (``restart()`` skips what is not
    a step)."""

    def __init__(self) -> None:
        self.restart()

    def __enter__(self) -> Timer:
        self.restart()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.end, self.cpu_end = time.perf_counter(), time.process_time()

    @property
    def seconds(self) -> float:
        """Wall seconds."""
        return (time.perf_counter() if self.end is None else self.end) - self.start

    @property
    def cpu_seconds(self) -> float:
        """CPU seconds of this process (every thread of it) over the same span."""
        return (time.process_time() if self.cpu_end is None else self.cpu_end) - self.cpu_start

    def restart(self) -> None:
        self.start, self.end = time.perf_counter(), None
        self.cpu_start, self.cpu_end = time.process_time(), None

    def lap(self) -> float:
        """The wall seconds since the start or the last lap, and start again."""
        seconds = self.seconds
        self.restart()
        return seconds


def process_seconds() -> float:
    """Wall seconds since this process started (its imports and start-up too: what ``time`` measures of it)."""
    import psutil

    return time.time() - psutil.Process().create_time()
