"""Results of work running elsewhere, handed to the single writer in the order it needs them.

A :class:`Job` is one frame-pass or pair-pass call: done or not, and its result (which may raise what the
work raised). :class:`InOrder` keeps a processor's jobs in submission order and gives back the finished
head of the queue, so the processor emits exactly what it would have emitted had it computed each result
on the spot; only *when* changes, never *what* or in which order (docs/annotate.md, "Executors").
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any, Generic, NamedTuple, Protocol, TypeVar

from vpr_mcap.timing import Timer

T = TypeVar("T")
U = TypeVar("U")
T_co = TypeVar("T_co", covariant=True)  # a Job of a subclass is a Job of its base


class Job(Protocol[T_co]):
    """One unit of work somewhere; ``seconds`` is its work time (valid once :meth:`result` returned)."""

    seconds: float

    def done(self) -> bool:
        """True when :meth:`result` would not block."""
        ...

    def result(self) -> T_co:
        """The result (blocks until there is one); raises what the work raised."""
        ...


class Deferred(Generic[T]):
    """Work done in this process when its result is asked for: the inline executor's job."""

    def __init__(self, fn: Callable[..., T], *args: Any) -> None:
        self.fn, self.args = fn, args
        self.seconds = 0.0
        self._value: tuple[T] | None = None

    def done(self) -> bool:
        return True

    def result(self) -> T:
        if self._value is None:
            with Timer() as timer:
                self._value = (self.fn(*self.args),)
            self.args, self.seconds = (), timer.seconds
        return self._value[0]


class Collected(Generic[U, T]):
    """A remote job whose raw outcome ``finish`` turns into the result (in the writer's process, once);
    ``seconds`` is the outcome's own work time when it carries one."""

    def __init__(self, job: Job[U], finish: Callable[[U], T]) -> None:
        self.job, self.finish = job, finish
        self.seconds = 0.0
        self._value: tuple[T] | None = None

    def done(self) -> bool:
        return self._value is not None or self.job.done()

    def result(self) -> T:
        if self._value is None:
            outcome = self.job.result()
            self.seconds = float(getattr(outcome, "seconds", self.job.seconds))
            self._value = (self.finish(outcome),)
        return self._value[0]


class Finished(NamedTuple):
    """An item whose jobs are all done: its time, the item, the jobs' results in order, their work time."""

    time_ns: int
    item: Any
    results: list[Any]
    seconds: float


class InOrder(Generic[T]):
    """Jobs grouped by an item (a frame), in submission order; at most ``limit`` items in flight."""

    def __init__(self, limit: int) -> None:
        self.limit = max(1, int(limit))
        self._queue: deque[tuple[int, Any, list[Job[T]]]] = deque()

    def __len__(self) -> int:
        return len(self._queue)

    def add(self, time_ns: int, item: Any, jobs: list[Job[T]]) -> None:
        """Queue ``jobs`` for ``item`` (emitted at ``time_ns``)."""
        self._queue.append((int(time_ns), item, jobs))

    def oldest(self) -> int | None:
        """The time of the oldest item still queued (what the processor's ``pending_since`` reports)."""
        return self._queue[0][0] if self._queue else None

    def ready(self, wait_head: bool = False) -> list[Finished]:
        """Items whose jobs are all done, from the head: waits for the head while more than ``limit`` items are
        queued (and once, with ``wait_head``); never returns an item before one queued earlier."""
        out = []
        while self._queue:
            time_ns, item, jobs = self._queue[0]
            if not (wait_head or len(self._queue) > self.limit or all(j.done() for j in jobs)):
                break
            self._queue.popleft()
            wait_head = False
            results = [j.result() for j in jobs]
            out.append(Finished(time_ns, item, results, sum(j.seconds for j in jobs)))
        return out
