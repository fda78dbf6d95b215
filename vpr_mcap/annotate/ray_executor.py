"""The frame and pair passes on Ray (optional extra ``vpr-mcap[ray]``): one actor per worker.

Each actor is a :class:`~vpr_mcap.annotate.worker.PassWorker` (its own model, loaded once) that requests
``cpus_per_worker`` CPUs and ``gpus_per_worker`` GPUs, so Ray places actors where those are free, on this
machine or across a cluster (``ray_address``). A call goes to the actor with the fewest calls outstanding.
When an actor's process dies (killed, out of memory, its node lost) Ray restarts it (``max_restarts``) and
runs its calls again (``max_task_retries``); the passes are pure functions, so a retried call returns
what the first would have. The writer keeps the frame cache and the output; the actors read no file.
"""

from __future__ import annotations

import signal
from typing import Any

from vpr_mcap.annotate.config import ExecutorConfig
from vpr_mcap.annotate.executors import RemotePassExecutor
from vpr_mcap.annotate.worker import PassWorker, WorkSpec
from vpr_mcap.choices import Executor
from vpr_mcap.errors import InputError, WorkerLost


def import_ray() -> Any:
    """The ``ray`` module, or an error naming the extra that installs it."""
    try:
        import ray
    except ImportError as exc:
        raise InputError("--executor ray", f"needs the optional extra: pip install 'vpr-mcap[ray]' ({exc})") from None
    return ray


class _RayJob:
    """One actor call: its object ref, and the actor's count of outstanding calls to give back."""

    seconds = 0.0

    def __init__(self, ray: Any, ref: Any, release) -> None:
        self.ray, self.ref, self.release = ray, ref, release

    def done(self) -> bool:
        ready, _ = self.ray.wait([self.ref], timeout=0, fetch_local=False)
        return bool(ready)

    def result(self) -> Any:
        exceptions = self.ray.exceptions
        try:
            return self.ray.get(self.ref)
        except exceptions.RayTaskError as exc:  # the work raised: raise that, as the inline pass would
            cause = exc.cause if isinstance(getattr(exc, "cause", None), Exception) else exc
            raise cause from None
        except exceptions.RayActorError as exc:
            raise WorkerLost(f"a Ray worker died and its retries ran out: {exc}") from None
        finally:
            self.release()


class RayPassExecutor(RemotePassExecutor):
    """Actors on a Ray cluster (started here when none is running and no address is given)."""

    name = "ray"

    def __init__(self, config: ExecutorConfig | None = None) -> None:
        super().__init__()
        self.config = config or ExecutorConfig(executor=Executor.RAY)
        self.ray = import_ray()
        self.actors: list[Any] = []
        self.outstanding: list[int] = []
        self._started_ray = False
        self.capacity = 2

    def _connect(self) -> None:
        """Join the cluster (or start a local one); Ray's SIGTERM handler is put back to the caller's."""
        if self.ray.is_initialized():
            return
        handler = signal.getsignal(signal.SIGTERM)
        self.ray.init(address=self.config.ray_address, log_to_driver=False)
        if handler is not None:
            signal.signal(signal.SIGTERM, handler)
        self._started_ray = True

    def start(self, spec: WorkSpec) -> None:
        self._connect()
        c = self.config
        resources = self.ray.cluster_resources()
        cpus, gpus = float(resources.get("CPU", 0)), float(resources.get("GPU", 0))
        if cpus < c.cpus_per_worker or gpus < c.gpus_per_worker:
            raise InputError("--executor ray", f"the Ray cluster has {cpus:g} CPUs and {gpus:g} GPUs; a worker "
                                               f"asks for {c.cpus_per_worker:g} CPUs and {c.gpus_per_worker:g} GPUs")
        workers = c.workers or max(1, int(cpus // c.cpus_per_worker))
        threads = c.threads_per_worker or max(1, int(c.cpus_per_worker))
        actor = self.ray.remote(PassWorker).options(num_cpus=c.cpus_per_worker, num_gpus=c.gpus_per_worker,
                                                    max_restarts=c.retries, max_task_retries=c.retries)
        self.actors = [actor.remote(spec, threads) for _ in range(workers)]
        self.outstanding = [0] * workers
        self.capacity = 2 * workers

    def submit(self, method: str, *args: Any) -> _RayJob:
        i = min(range(len(self.actors)), key=self.outstanding.__getitem__)
        self.outstanding[i] += 1

        def release() -> None:
            self.outstanding[i] -= 1

        return _RayJob(self.ray, getattr(self.actors[i], method).remote(*args), release)

    def stop(self, abort: bool = False) -> None:
        actors, self.actors = self.actors, []
        for a in actors:  # calls still queued die with them
            self.ray.kill(a, no_restart=True)

    def close(self, abort: bool = False) -> None:
        super().close(abort)
        if self._started_ray:
            self.ray.shutdown()
            self._started_ray = False
