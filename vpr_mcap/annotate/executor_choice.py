"""The executor an :class:`~vpr_mcap.annotate.config.ExecutorConfig` names: inline, threads, a process pool or
Ray. Above both :mod:`~vpr_mcap.annotate.executors` and :mod:`~vpr_mcap.annotate.ray_executor`, so neither
imports the other's module to build one."""

from __future__ import annotations

from vpr_mcap.annotate import executors
from vpr_mcap.annotate.config import ExecutorConfig
from vpr_mcap.annotate.executors import PassExecutor, ProcessPoolPassExecutor, ThreadPassExecutor
from vpr_mcap.choices import Executor


def make_executor(config: ExecutorConfig | None = None) -> PassExecutor:
    """The executor ``config`` describes (workers start on first use)."""
    c = config or ExecutorConfig()
    if c.executor == Executor.RAY:
        from vpr_mcap.annotate.ray_executor import RayPassExecutor

        return RayPassExecutor(c)
    if c.executor == Executor.THREADS or (c.workers is None and executors.available_cores() > 1):
        return ThreadPassExecutor(c.workers, c.threads_per_worker or 1)
    if (c.workers or 1) > 1:
        return ProcessPoolPassExecutor(c.workers or 1, c.threads_per_worker)
    return PassExecutor()
