"""annotate's frame and pair passes in worker processes (issue 11 §3) and in threads of the writer's process
(issue 17 §3): the same bytes as inline, in order.

Real drives (the tiny synthetic pair), real SIFT and ALIKED+LightGlue, real spawned processes and threads; a cold
frame cache at the same path for each run, so the workers do the work (the cache path is part of the recorded
configuration).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import psutil
import pytest
import torch

from tests.pools import pool_threads, pool_workers
from tests.tiny_drives import tiny_drives
from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig, annotate
from vpr_mcap.annotate.config import ExecutorConfig
from vpr_mcap.annotate.executor_choice import make_executor
from vpr_mcap.annotate.executors import PassExecutor, ProcessPoolPassExecutor, ThreadPassExecutor
from vpr_mcap.annotate.jobs import InOrder
from vpr_mcap.annotate.processors import FramesProcessor
from vpr_mcap.annotate.worker import set_threads
from vpr_mcap.cli import main
from vpr_mcap.io.reader import read_metadata
from vpr_mcap.matching import MatchingConfig
from vpr_mcap.processors.base import FRAMES

EPOCH = "1700000000"  # SOURCE_DATE_EPOCH: the provenance time of every run below, so files compare byte for byte


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    return tiny_drives(tmp_path_factory)


class _Gate:
    """A job that finishes when the test opens it (from another thread, for the blocking case)."""

    seconds = 0.5

    def __init__(self, value) -> None:
        self.value, self.opened = value, threading.Event()

    def done(self) -> bool:
        return self.opened.is_set()

    def result(self):
        self.opened.wait(10)
        return self.value


def test_in_order_gives_back_finished_items_from_the_head_only_and_bounds_what_is_in_flight():
    queue = InOrder(limit=2)
    jobs = {t: [_Gate(f"{t}a"), _Gate(f"{t}b")] for t in (10, 20, 30, 40)}
    for t in (10, 20):
        queue.add(t, f"item{t}", jobs[t])
    assert queue.oldest() == 10
    for j in jobs[20] + jobs[10][:1]:
        j.opened.set()
    assert queue.ready() == []  # item 20 is done, but 10 (before it) is not: nothing yet, and no waiting
    queue.add(30, "item30", jobs[30])
    threading.Timer(0.2, jobs[10][1].opened.set).start()
    start = time.perf_counter()
    done = queue.ready()  # three items queued, limit 2: waits for the head, then takes 20 (done) too
    assert time.perf_counter() - start >= 0.15
    assert [(d.time_ns, d.item, d.results, d.seconds) for d in done] == [
        (10, "item10", ["10a", "10b"], 1.0), (20, "item20", ["20a", "20b"], 1.0)]
    assert queue.oldest() == 30 and len(queue) == 1
    queue.add(40, "item40", jobs[40])
    threading.Timer(0.1, lambda: [j.opened.set() for j in jobs[30]]).start()
    assert [d.time_ns for d in queue.ready(wait_head=True)] == [30]  # waits for the head only, not for 40
    assert queue.oldest() == 40


class _GatedFramePass:
    """A frame pass's executor side whose job for each frame is a gate the test opens."""

    capacity = 4

    def __init__(self) -> None:
        self.gates: dict[int, _Gate] = {}

    def prepare(self, drive, frame) -> _Gate:
        self.gates[frame.timestamp_ns] = _Gate(f"prepared {frame.timestamp_ns}")
        return self.gates[frame.timestamp_ns]


def test_a_flush_hands_on_each_frame_as_it_is_done_not_once_all_are():
    """The pairs of a pass's first frames start while its last frame is still prepared (the frame pass's end
    overlaps the pair pass): flush gives back frame 10 while frame 20's job runs, and frame 20 once it is done."""
    gated = _GatedFramePass()
    frames = FramesProcessor(SimpleNamespace(sync=SimpleNamespace()), SimpleNamespace(path="d", image_topic="/camera"),
                             needed={10, 20}, executor=gated)
    for t in (10, 20):
        assert list(frames.process(FRAMES, t, SimpleNamespace(timestamp_ns=t))) == []
    gated.gates[10].opened.set()
    threading.Timer(1.0, gated.gates[20].opened.set).start()  # a flush waiting for all would wait for this
    flushed = iter(frames.flush())
    assert next(flushed).message == "prepared 10" and not gated.gates[20].done()
    assert [e.message for e in flushed] == ["prepared 20"] and frames.skipped == set()


def test_a_jobs_own_error_comes_out_as_itself_in_a_process_that_never_imported_the_process_pool():
    """A worker's error (a calibration that cannot be right) is the error the user sees, not an AttributeError of
    the clause that tells a dead worker process apart (the threads executor never imports that module)."""
    probe = ("import concurrent.futures\n"
             "from vpr_mcap.annotate.executors import _FutureJob\n"
             "future = concurrent.futures.Future()\n"
             "future.set_exception(ValueError('calib.yaml: focal length 0'))\n"
             "try:\n"
             "    _FutureJob(future).result()\n"
             "except ValueError as exc:\n"
             "    print(type(exc).__name__, exc)\n")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "ValueError calib.yaml: focal length 0"


def _annotate_args(drives, out, cache, *extra):
    args = drives.annotate_args(drives.a, drives.b, out, "--json", "-q", *extra)
    args[args.index("--cache-dir") + 1] = str(cache)
    return args


def _run(capsys, args) -> dict:
    capsys.readouterr()
    assert main(args) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.slow
def test_workers_2_write_the_bytes_of_workers_1(drives, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", EPOCH)
    cache = tmp_path / "cache"
    one = _run(capsys, _annotate_args(drives, tmp_path / "one.vpr.mcap", cache))
    shutil.rmtree(cache)  # cold again, at the same path: the workers extract every frame
    two = _run(capsys, _annotate_args(drives, tmp_path / "two.vpr.mcap", cache, "--workers", "2"))
    warm = _run(capsys, _annotate_args(drives, tmp_path / "warm.vpr.mcap", cache, "--workers", "2"))
    assert one["n_pairs"] == two["n_pairs"] > 3
    assert one["extractions"] == two["extractions"] == one["n_frames"] > 6 and warm["extractions"] == 0
    for key in ("depth_lookups", "cache_hits", "cache_misses", "frame_loads"):  # the writer counts workers' work
        assert one[key] == two[key], key
    first = (tmp_path / "one.vpr.mcap").read_bytes()
    assert (tmp_path / "two.vpr.mcap").read_bytes() == first
    assert (tmp_path / "warm.vpr.mcap").read_bytes() == first  # frames from the writer's cache, pairs on workers
    assert read_metadata(tmp_path / "one.vpr.mcap", "vpr_mcap.provenance")["created_utc"] == "2023-11-14T22:13:20+00:00"


def _interrupt_at_the_first_pair(drives, tmp_path, executor, before=lambda: None) -> Path:
    """annotate (SIFT) on ``executor`` stopped by Ctrl-C (``before()``, then KeyboardInterrupt) once its first pair
    is matched; the output's folder."""
    config = AnnotateConfig(matching=MatchingConfig(matcher="sift", detector="none"),
                            pairs=PairSelectionConfig(positive_radius_m=3, negative_radius_m=10),
                            cache_dir=tmp_path / "cache")

    def stop(step, done, total):
        if step == "pairs matched" and done == 1:
            before()
            raise KeyboardInterrupt

    out = tmp_path / "out" / "cut.vpr.mcap"
    out.parent.mkdir()
    with pytest.raises(KeyboardInterrupt), executor as passes:
        annotate(drives.a, out, drives.b, config=config, progress=stop, executor=passes)
    return out.parent


@pytest.mark.slow
def test_an_interrupted_pool_run_leaves_no_file_and_no_worker(drives, tmp_path):
    workers: list[psutil.Process] = []

    def note_workers():
        workers.extend(pool_workers())

    folder = _interrupt_at_the_first_pair(drives, tmp_path, ProcessPoolPassExecutor(2), note_workers)
    assert list(folder.iterdir()) == []
    assert len(workers) >= 2
    # at once, and without reaping them here (a second reaper left the pool's thread polling them for ever):
    # every worker reaped by the pool, and the pool's own thread ended, when the executor closes
    assert [w.pid for w in workers if w.is_running()] == []
    assert pool_threads() == []


def _learned_inline_at_one_thread(drives, tmp_path):
    """ALIKED+LightGlue (256 keypoints, 6 pairs) inline at 1 torch thread into ``one.vpr.mcap``; the cache emptied
    after, so the next run extracts every frame again."""
    config = AnnotateConfig(matching=MatchingConfig(matcher="aliked-lightglue", detector="none",
                                                    matcher_options={"max_keypoints": 256}),
                            pairs=PairSelectionConfig(positive_radius_m=3, negative_radius_m=10, max_pairs=6),
                            cache_dir=tmp_path / "cache")
    threads = torch.get_num_threads()
    set_threads(1)
    try:
        one = annotate(drives.a, tmp_path / "one.vpr.mcap", drives.b, config=config)
    finally:
        set_threads(threads)
    shutil.rmtree(config.cache_dir)
    return config, one


@pytest.mark.slow
def test_a_learned_matcher_on_2_processes_writes_the_bytes_of_one_process_at_the_same_torch_threads(drives,
                                                                                                     tmp_path,
                                                                                                     monkeypatch):
    """ALIKED+LightGlue: torch's float sums depend on its thread count only, not on where a job runs."""
    monkeypatch.setenv("SOURCE_DATE_EPOCH", EPOCH)
    config, one = _learned_inline_at_one_thread(drives, tmp_path)
    with ProcessPoolPassExecutor(2, threads=1) as passes:
        two = annotate(drives.a, tmp_path / "two.vpr.mcap", drives.b, config=config, executor=passes)
    assert one.n_pairs == two.n_pairs == 6 and two.extractions == one.extractions == one.n_frames
    assert (tmp_path / "two.vpr.mcap").read_bytes() == (tmp_path / "one.vpr.mcap").read_bytes()


@pytest.mark.slow
def test_threads_write_the_bytes_of_the_inline_pass_at_one_torch_thread(drives, tmp_path, monkeypatch):
    """ALIKED+LightGlue on 2 threads of this process sharing one model: the inline pass's bytes at 1 torch thread
    (each job runs torch at 1 thread), and torch's thread count back as it was once the executor closes."""
    monkeypatch.setenv("SOURCE_DATE_EPOCH", EPOCH)
    config, one = _learned_inline_at_one_thread(drives, tmp_path)
    threads = torch.get_num_threads()
    set_threads(2)
    try:
        with ThreadPassExecutor(2) as passes:
            two = annotate(drives.a, tmp_path / "two.vpr.mcap", drives.b, config=config, executor=passes)
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
    finally:
        set_threads(threads)
    assert one.n_pairs == two.n_pairs == 6 and two.extractions == one.extractions == one.n_frames
    assert (two.cache_hits, two.cache_misses, two.depth_lookups) == (one.cache_hits, one.cache_misses,
                                                                     one.depth_lookups)
    assert (tmp_path / "two.vpr.mcap").read_bytes() == (tmp_path / "one.vpr.mcap").read_bytes()


class _Probe:
    """An extractor that records how many of its calls overlap (each takes 200 ms)."""

    name = "probe"

    def __init__(self, thread_safe: bool) -> None:
        self.thread_safe, self.running, self.most = thread_safe, 0, 0
        self.guard = threading.Lock()

    def extract(self, image):
        with self.guard:
            self.running += 1
            self.most = max(self.most, self.running)
        time.sleep(0.2)
        with self.guard:
            self.running -= 1
        return image


def _ratio_matcher():
    from vpr_mcap.matching.matchers.nearest_neighbor import RatioMatcher

    return RatioMatcher()


@pytest.mark.parametrize("thread_safe", [False, True])
def test_threads_call_a_plugin_not_declared_thread_safe_one_job_at_a_time(thread_safe):
    import concurrent.futures

    from vpr_mcap.annotate.worker import concurrent_stage
    from vpr_mcap.matching import FrameMatchingStage, NoDetector
    from vpr_mcap.matching.methods import Method

    probe = _Probe(thread_safe)
    stage = FrameMatchingStage(MatchingConfig(matcher="sift", detector="none"), detector=NoDetector(),
                               method=Method("probe-nn", probe, _ratio_matcher()))
    shared = concurrent_stage(stage)
    with concurrent.futures.ThreadPoolExecutor(4) as pool:
        assert list(pool.map(shared.method.extract, range(8))) == list(range(8))
    assert (probe.most >= 2) if thread_safe else (probe.most == 1)
    assert shared.method.extractor.name == "probe" and shared.detector.name == "none"


@pytest.mark.slow
def test_an_interrupted_threads_run_leaves_no_file_and_no_thread(drives, tmp_path):
    folder = _interrupt_at_the_first_pair(drives, tmp_path, ThreadPassExecutor(2))
    assert list(folder.iterdir()) == []
    assert not [t for t in threading.enumerate() if t.name.startswith("vpr-mcap-pass")]


def test_the_default_executor_is_threads_on_several_cores_and_inline_for_one_worker(monkeypatch):
    from vpr_mcap.annotate import executors

    monkeypatch.setattr(executors, "available_cores", lambda: 4)
    assert isinstance(make_executor(ExecutorConfig()), ThreadPassExecutor)
    assert make_executor(ExecutorConfig()).workers == 4
    assert type(make_executor(ExecutorConfig(workers=1))) is PassExecutor
    assert isinstance(make_executor(ExecutorConfig(workers=3)), ProcessPoolPassExecutor)
    assert make_executor(ExecutorConfig(executor="threads", workers=3)).workers == 3
    monkeypatch.setattr(executors, "available_cores", lambda: 1)
    assert type(make_executor(ExecutorConfig())) is PassExecutor


def test_a_stage_given_is_refused_only_where_workers_build_their_own(drives, tmp_path):
    """Processes build their stage from the configuration, so a stage of another one is refused before any worker
    starts; threads run the stage given (as inline does): what each executor declares (``builds_stage``)."""
    from vpr_mcap.matching import FrameCache, FrameMatchingStage

    config = AnnotateConfig(matching=MatchingConfig(matcher="sift", detector="none"),
                            pairs=PairSelectionConfig(positive_radius_m=3, negative_radius_m=10, max_pairs=4),
                            cache_dir=tmp_path / "cache")
    orb = FrameMatchingStage(MatchingConfig(matcher="orb", detector="none"), FrameCache(None))
    refused = tmp_path / "pool.vpr.mcap"
    with ProcessPoolPassExecutor(2) as pool:
        with pytest.raises(ValueError, match="workers build their stage from config.matching"):
            annotate(drives.a, refused, drives.b, config=config, stage=orb, executor=pool)
        assert pool._pool is None  # no worker was started
    assert not refused.exists()
    with ThreadPassExecutor(2) as threads:
        report = annotate(drives.a, tmp_path / "threads.vpr.mcap", drives.b, config=config, stage=orb,
                          executor=threads)
    assert report.method == "orb" and report.n_pairs == 4 and orb.extractions == report.n_frames
