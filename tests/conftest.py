"""Settings for the whole test session.

Under pytest-xdist (the fast set: ``python -m pytest -m "not slow" -n auto``) every worker process runs torch
at one thread: the workers already keep every core busy, and two workers' thread teams contending for the same
cores cost more than they gain (fast set on 2 cores: 55-63 s at one thread a worker, 65-73 s at two).

A process pool that outlives its test fails the session, named, instead of hanging the interpreter's exit.
"""

from __future__ import annotations

import contextlib
import os
import sys

import psutil
import pytest

from tests.pools import pool_threads, pool_workers

if "PYTEST_XDIST_WORKER" in os.environ:  # set before any test module imports torch
    os.environ.setdefault("OMP_NUM_THREADS", "1")


# ---------------------------------------------------------------- nothing of a process pool outlives the tests
# A process pool's own thread left running is joined by the interpreter at exit, which then waits for ever if the
# thread polls a worker someone else reaped: CI's pytest hung after its summary line, twice, until CI's timeout.
# Such a leftover fails the session by name instead, and the exit does not wait for it.

_leftover_exit: list[int] = []


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    threads, workers = pool_threads(), pool_workers()
    if not (threads or workers):
        return
    for worker in workers:  # their pool's thread may end once they are gone
        with contextlib.suppress(psutil.Error):
            worker.kill()
    for thread in threads:
        thread.join(10)
    session.exitstatus = pytest.ExitCode.TESTS_FAILED
    still = [t for t in threads if t.is_alive()]
    sys.stderr.write(f"\nconftest: a process pool outlived its test: {len(threads)} pool thread(s) running "
                     f"({len(still)} still after its workers were killed), {len(workers)} worker(s) "
                     f"alive ({', '.join(str(w.pid) for w in workers) or 'none'})\n")
    if still:
        _leftover_exit.append(int(session.exitstatus))


def pytest_unconfigure(config: pytest.Config) -> None:
    if _leftover_exit:  # the interpreter's exit would join the running pool thread for ever
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_leftover_exit[0])
