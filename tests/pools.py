"""What of a process pool is still running: its thread in this process, its spawned worker processes."""

from __future__ import annotations

import contextlib
import threading

import psutil


def pool_threads() -> list[threading.Thread]:
    """The process pools' own threads still running in this process (concurrent.futures' manager threads)."""
    return [t for t in threading.enumerate() if type(t).__name__ == "_ExecutorManagerThread" and t.is_alive()]


def pool_workers() -> list[psutil.Process]:
    """This process's spawned children (pool workers) not yet exited; a child gone meanwhile is left out."""
    workers = []
    for child in psutil.Process().children():
        with contextlib.suppress(psutil.Error):
            if "spawn_main" in " ".join(child.cmdline()) and child.status() != psutil.STATUS_ZOMBIE:
                workers.append(child)
    return workers
