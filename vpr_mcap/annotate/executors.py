"""Where annotate's frame pass and pair pass run: inline, in a process pool, or on Ray.

The writer's process streams the drives, owns the frame cache and writes the output; an executor computes
the per-frame work (:meth:`FramePass.prepare <vpr_mcap.annotate.frames.FramePass.prepare>`) and the
per-pair work (:func:`~vpr_mcap.annotate.verify.verify_pair`), both pure functions of the configuration and
their inputs, and hands the results back as :class:`~vpr_mcap.annotate.jobs.Job` objects, which the frames
and matches processors emit in stream order. So every executor writes the same bytes (docs/annotate.md,
"Executors"):

* :class:`PassExecutor` (``--workers 1``): inline, each result computed when the writer needs it.
* :class:`ProcessPoolPassExecutor` (``--workers N``): N spawned processes, each with its own
  :class:`~vpr_mcap.annotate.worker.PassWorker` (own model, torch threads = cores / N).
* :class:`ThreadPassExecutor` (the default on a machine with more than one core; ``--executor threads``): one
  thread per core in the writer's process, sharing its stage (one model, loaded once), torch at 1 thread each,
  so frames and pairs run side by side while the writer reads, decodes and writes.
* :class:`~vpr_mcap.annotate.ray_executor.RayPassExecutor` (``--executor ray``): Ray actors with CPU/GPU
  requests, restarted and their calls retried by Ray when a worker dies.

A frame whose cache entries are all present is prepared in the writer's process (a read, no model); only
cache misses travel, with whatever entries the writer has, and the writer stores what comes back.
"""

from __future__ import annotations

import concurrent.futures
import copy
import dataclasses
import multiprocessing
import os
import pickle
import signal
import threading
import warnings
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool  # the name: the submodule is not an attribute until imported
from typing import Any

from vpr_mcap.annotate.candidates import LabelledPair
from vpr_mcap.annotate.frames import Drive, FramePass, PreparedFrame, UnusableFrame, depth_check
from vpr_mcap.annotate.jobs import Collected, Deferred, Job
from vpr_mcap.annotate.verify import VerifiedPair, verify_pair
from vpr_mcap.annotate.worker import EntryKey, FrameOutcome, PairOutcome, PassWorker, WorkSpec, set_threads
from vpr_mcap.errors import WorkerLost
from vpr_mcap.io.sources.records import Image
from vpr_mcap.io.sync import CameraFrame
from vpr_mcap.matching import Features, MatchingConfig
from vpr_mcap.matching.cache import Arrays
from vpr_mcap.matching.cores import CoreShare
from vpr_mcap.matching.pipeline import check_frame_arrays
from vpr_mcap.memory import tune_for_batch_job


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class PassExecutor:
    """Inline: each result computed in this process when the writer asks for it (the reference behaviour)."""

    name = "inline"
    capacity = 1  # items (frames) each pass keeps in flight
    # the workers build their own stage from the run's matching configuration (other processes or machines),
    # so a stage passed to annotate must have that configuration; False: they run on the writer's stage
    builds_stage = False

    def __init__(self) -> None:
        self.frames: FramePass | None = None
        self.model: Any = None

    def bind(self, frames: FramePass, model: Any = None, matching: MatchingConfig | None = None) -> None:
        """Use this run's frame pass (the writer's stage and cache) and model; ``matching`` is the stage's
        configuration with its ``auto`` choices written in (what workers build theirs from)."""
        self.frames, self.model = frames, model

    def lane(self, frames: FramePass, model: Any = None, matching: MatchingConfig | None = None) -> PassExecutor:
        """An executor for a further method's frame pass in the same run (``--matcher a,b``), on this one's
        workers; closing this one closes it. Inline: another inline executor."""
        lane = PassExecutor()
        lane.bind(frames, model, matching)
        return lane

    @property
    def bound(self) -> FramePass:
        """The frame pass :meth:`bind` gave (an error before it)."""
        if self.frames is None:
            raise RuntimeError(f"{type(self).__name__} used before bind()")
        return self.frames

    def prepare(self, drive: Drive, frame: CameraFrame) -> Job[PreparedFrame | UnusableFrame]:
        return Deferred(self.bound.prepare, drive, frame)

    def verify(self, query: PreparedFrame, reference: PreparedFrame, pair: LabelledPair,
               index: int) -> Job[VerifiedPair]:
        return Deferred(verify_pair, self.bound.stage, query, reference, pair, index, self.model)

    def close(self, abort: bool = False) -> None:
        """Stop the workers (``abort``: at once, dropping queued work)."""

    def __enter__(self) -> PassExecutor:
        return self

    def __exit__(self, exc_type, *_exc) -> None:
        self.close(abort=exc_type is not None)


def cached_entries(frames: FramePass, drive: Drive, frame: CameraFrame) -> tuple[dict[EntryKey, Arrays], bool]:
    """The writer's sound cache entries for ``frame`` (features, 3-D points), and whether both are there."""
    rows = frames.bonnet_rows(drive, frame.image_size[1])
    cache, t = frames.stage.cache, frame.timestamp_ns
    keys = (frames.stage.frame_key(rows), frames.depth_key(rows))
    found: dict[EntryKey, Arrays] = {}
    features = cache.get(drive.drive_id, t, keys[0], check_frame_arrays)
    if features is not None:
        found[(drive.drive_id, t, keys[0])] = features
        depth = cache.get(drive.drive_id, t, keys[1], depth_check(len(Features.from_arrays(features))))
        if depth is not None:
            found[(drive.drive_id, t, keys[1])] = depth
    return found, len(found) == 2


class RemotePassExecutor(PassExecutor):
    """Workers elsewhere: the writer sends cache misses and pairs, stores what comes back. Subclasses start
    the workers for a :class:`WorkSpec` and submit one call to them."""

    builds_stage = True

    def __init__(self) -> None:
        super().__init__()
        self._spec_key: bytes | None = None

    def bind(self, frames: FramePass, model: Any = None, matching: MatchingConfig | None = None) -> None:
        super().bind(frames, model, matching)
        spec = WorkSpec(matching or frames.stage.config, frames.sync, frames.depth, model)
        key = pickle.dumps(spec)
        if key != self._spec_key:  # another configuration (a batch row with other settings): new workers
            self.stop()
            self.start(spec)
            self._spec_key = key

    def lane(self, frames: FramePass, model: Any = None, matching: MatchingConfig | None = None) -> PassExecutor:
        """These workers (bound to the run's methods, each with a stage per method) for another method's frame
        pass: its calls name that method."""
        lane = copy.copy(self)
        PassExecutor.bind(lane, frames, model, matching)
        return lane

    def start(self, spec: WorkSpec) -> None:
        """Start the workers for ``spec``."""
        raise NotImplementedError

    def stop(self, abort: bool = False) -> None:
        """Stop the workers (``abort``: at once, dropping queued and running work)."""
        raise NotImplementedError

    def close(self, abort: bool = False) -> None:
        self.stop(abort)
        self._spec_key = None

    def submit(self, method: str, *args: Any) -> Job:
        """Run ``PassWorker.<method>(*args)`` on a worker."""
        raise NotImplementedError

    def prepare(self, drive: Drive, frame: CameraFrame) -> Job[PreparedFrame | UnusableFrame]:
        found, complete = cached_entries(self.bound, drive, frame)
        if complete:
            return super().prepare(drive, frame)
        return Collected(self.submit("prepare", drive, frame, found, self.bound.stage.method.name),
                         lambda outcome: self._store(outcome, frame.stored))

    def _store(self, outcome: FrameOutcome, stored: Image) -> PreparedFrame | UnusableFrame:
        """Put what a worker computed into the writer's cache and counters; the frame keeps the image as read."""
        if isinstance(outcome.prepared, PreparedFrame):
            outcome.prepared.stored = stored
        stage = self.bound.stage
        for (drive_id, t, key), arrays in outcome.written.items():
            stage.cache.put(drive_id, t, key, arrays)
        stage.cache.stats.hits += outcome.stats.hits
        stage.cache.stats.misses += outcome.stats.misses
        stage.extractions += outcome.extractions
        self.bound.depth_lookups += outcome.depth_lookups
        return outcome.prepared

    def verify(self, query: PreparedFrame, reference: PreparedFrame, pair: LabelledPair,
               index: int) -> Job[VerifiedPair]:
        def attach(outcome: PairOutcome) -> VerifiedPair:
            outcome.verified.reference = reference
            return outcome.verified

        return Collected(self.submit("verify", without_image(query), without_image(reference), pair, index,
                                     self.bound.stage.method.name), attach)


def without_image(frame: PreparedFrame) -> PreparedFrame:
    """``frame`` without its stored image, which the pair pass does not read (only the writer draws it)."""
    return dataclasses.replace(frame, stored=None)


# ---------------------------------------------------------------- process pool

_worker: PassWorker | None = None  # this process's worker, in a pool process


def _start_worker(spec: WorkSpec, threads: int) -> None:
    """Pool-process initializer: build the worker; Ctrl-C is the writer's to handle (it stops the pool)."""
    global _worker
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    tune_for_batch_job()  # as the CLI's process (vpr_mcap/memory.py)
    _worker = PassWorker(spec, threads)


def _call(method: str, *args: Any) -> Any:
    return getattr(_worker, method)(*args)


class _FutureJob:
    """A job of the process pool."""

    seconds = 0.0

    def __init__(self, future: concurrent.futures.Future) -> None:
        self.future = future

    def done(self) -> bool:
        return self.future.done()

    def result(self) -> Any:
        try:
            return self.future.result()
        except BrokenProcessPool as exc:
            raise WorkerLost(f"a worker process died (killed, or out of memory?): {exc}") from None


class ProcessPoolPassExecutor(RemotePassExecutor):
    """``workers`` spawned processes, each with its own model and ``threads`` torch threads."""

    name = "processes"

    def __init__(self, workers: int, threads: int | None = None) -> None:
        super().__init__()
        self.workers = int(workers)
        self.threads = threads or max(1, available_cores() // self.workers)
        self.capacity = 2 * self.workers
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None

    def start(self, spec: WorkSpec) -> None:
        self._pool = concurrent.futures.ProcessPoolExecutor(
            self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_start_worker,
            initargs=(spec, self.threads))

    def submit(self, method: str, *args: Any) -> Job:
        assert self._pool is not None, "submit() before start()"
        return _FutureJob(self._pool.submit(_call, method, *args))

    def stop(self, abort: bool = False) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if abort:  # queued work is dropped and running work killed: the output it was for is being removed
            _kill_pool(pool)
        pool.shutdown(wait=True)


def _kill_pool(pool: concurrent.futures.ProcessPoolExecutor, grace_s: float = 5.0) -> None:
    """Drop ``pool``'s queued work, kill its workers (SIGTERM, SIGKILL after ``grace_s``) and return once
    multiprocessing has reaped every one and the pool's own thread has ended. Nothing of the pool outlives the
    call: a thread left behind is joined by the interpreter at exit, which then waits for as long as the thread
    polls a worker that someone else reaped (CI's pytest hung after its summary line, twice)."""
    # the stdlib has no public way to wait for them after shutdown(wait=False) (typeshed mistypes the thread)
    thread: threading.Thread | None = getattr(pool, "_executor_manager_thread", None)
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(grace_s)
        if process.exitcode is None:  # a worker that handles or ignores SIGTERM
            process.kill()
            process.join()
    if thread is not None:
        thread.join(grace_s)  # every worker is gone, so the thread sees its pool broken and ends
        if thread.is_alive():  # said, not raised: the run is already stopping on an error or Ctrl-C
            warnings.warn(f"vpr-mcap: the process pool's thread still runs {grace_s:g} s after its workers were "
                          "killed; this process may not exit", RuntimeWarning, stacklevel=2)


# ---------------------------------------------------------------- threads of this process


class ThreadPassExecutor(RemotePassExecutor):
    """``workers`` threads (default: one per core) of the writer's process running its frame and pair jobs on the
    writer's own stage: the model is loaded once and shared, frames are not copied, and the writer's reading,
    decoding and writing go on beside the jobs. Torch runs ``threads`` intra-op threads (default 1) while the
    pool lives, so each core runs one job instead of every core waiting on every op; results equal those of the
    inline pass at that thread count (OpenCV's threads follow torch's). Cores left idle (the last jobs of a
    pass) are lent to the jobs still running, in the layers whose answers do not depend on the thread count
    (:mod:`vpr_mcap.matching.cores`). A plugin not declared ``thread_safe`` is called one job at a time."""

    name = "threads"
    builds_stage = False  # its threads run the writer's own stage (PassWorker.sharing)

    def __init__(self, workers: int | None = None, threads: int = 1) -> None:
        super().__init__()
        self.workers = int(workers or available_cores())
        self.threads = int(threads)
        self.capacity = 2 * self.workers
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._worker: PassWorker | None = None
        self._threads_before = (0, 0)  # torch's and OpenCV's threads before the pool started
        self._cores = CoreShare(self.workers * self.threads, floor=self.threads)  # idle cores lent to running jobs

    def bind(self, frames: FramePass, model: Any = None, matching: MatchingConfig | None = None) -> None:
        PassExecutor.bind(self, frames, model, matching)
        if self._pool is None:
            self.start(WorkSpec(frames.stage.config, frames.sync, frames.depth, model))
        self._worker = PassWorker.sharing(frames, model)  # this run's stage: a batch row may bring another

    def lane(self, frames: FramePass, model: Any = None, matching: MatchingConfig | None = None) -> PassExecutor:
        """This executor's threads on another method's frame pass (the threads run whichever stage a job names)."""
        lane = copy.copy(self)
        PassExecutor.bind(lane, frames, model, matching)
        lane._worker = PassWorker.sharing(frames, model)
        return lane

    def start(self, spec: WorkSpec) -> None:
        self._threads_before = threads_for_jobs(self.threads)
        self._pool = concurrent.futures.ThreadPoolExecutor(self.workers, thread_name_prefix="vpr-mcap-pass")

    def submit(self, method: str, *args: Any) -> Job:
        assert self._pool is not None, "submit() before start()"
        return _FutureJob(self._pool.submit(self._run, getattr(self._worker, method), *args))

    def _run(self, work: Callable[..., Any], *args: Any) -> Any:
        """A job on a pool thread, counted in the pool's core share (the last jobs of a pass take the idle cores)."""
        with self._cores.job():
            return work(*args)

    def stop(self, abort: bool = False) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        pool.shutdown(wait=True, cancel_futures=abort)  # running jobs finish (a thread cannot be killed)
        restore_threads(self._threads_before)


def threads_for_jobs(threads: int) -> tuple[int, int]:
    """Torch's and OpenCV's threads set to ``threads`` (each job's, while a pool of job threads runs); the counts
    before, for :func:`restore_threads`."""
    import cv2
    import torch

    before = (torch.get_num_threads(), cv2.getNumThreads())
    set_threads(threads)
    return before


def restore_threads(before: tuple[int, int]) -> None:
    """Torch's and OpenCV's threads as :func:`threads_for_jobs` found them."""
    import cv2
    import torch

    torch.set_num_threads(before[0])
    cv2.setNumThreads(before[1])
