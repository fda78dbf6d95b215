"""Cores that a pool of job threads leaves idle, lent to the jobs still running (annotate's threads executor).

The pool runs one job per core at one torch thread each: no op waits on another thread. When fewer jobs run
than the pool has cores (the last frames of a pass, the last pairs of a run, a run of three pairs), a job may
take the idle cores, but only inside a stack of layers whose answers do not depend on torch's thread count,
one layer at a time (:func:`lent_cores`). Matrix products with at most 512 terms a sum, fused
attention and oneDNN's direct convolutions are such layers here; a matrix-vector product, a long sum or a
1x1 convolution on a dense map is not (oneMKL and oneDNN split those sums by thread), so the transport,
SuperPoint's 1x1 heads and ALIKED's block 4 and descriptor head keep the job's own threads. The answers are
thus the same bits however the cores were shared (tests/test_cores.py, in float32 and bfloat16).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

import torch


class CoreShare:
    """The cores of a pool of job threads, split evenly over the jobs running in it, ``floor`` threads at least."""

    def __init__(self, cores: int, floor: int = 1) -> None:
        self.cores, self.floor = max(1, int(cores)), max(1, int(floor))
        self.running = 0
        self._lock = threading.Lock()

    def threads(self) -> int:
        """The torch threads a running job may use now."""
        return max(self.floor, self.cores // max(1, self.running))

    @contextlib.contextmanager
    def job(self) -> Iterator[None]:
        """One job on this thread: counted while it runs, started at ``floor`` threads, its layer stacks free to
        take their share (:func:`lent_cores`)."""
        # a thread's first call sets its count from the process's latest set_num_threads, whichever thread made
        # it: get_num_threads makes that first call before we compare
        if torch.get_num_threads() != self.floor:
            torch.set_num_threads(self.floor)
        with self._lock:
            self.running += 1
        _job.share = self
        try:
            yield
        finally:
            _job.share = None
            with self._lock:
                self.running -= 1


_job = threading.local()  # .share: the CoreShare of the job running on this thread, if any


@contextlib.contextmanager
def lent_cores() -> Iterator[None]:
    """Around one layer whose answers do not depend on the thread count: this thread runs its job's share of the
    pool's cores now, and the job's own threads again after the layer. Outside a pool's job nothing changes."""
    share: CoreShare | None = getattr(_job, "share", None)
    threads = share.threads() if share is not None else 0
    if share is None or threads == share.floor:
        yield
        return
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(share.floor)
