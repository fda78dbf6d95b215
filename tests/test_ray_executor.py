"""annotate and batch on Ray (issue 11 §4): one local Ray instance for the module (``ray.init(num_cpus=2)``),
real actors, real SIGKILLs. Outputs are compared byte for byte with the inline run at the same cache path.
"""

from __future__ import annotations

import os
import shutil
import signal
import threading
import time
from pathlib import Path

import psutil
import pytest

from tests.tiny_drives import tiny_drives
from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig, annotate
from vpr_mcap.annotate.batch import read_manifest, run_batch
from vpr_mcap.annotate.config import ExecutorConfig
from vpr_mcap.errors import WorkerLost

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.ray

from vpr_mcap.annotate.ray_executor import RayPassExecutor  # imports ray: after the skip above
from vpr_mcap.matching import MatchingConfig  # after the skip above

EPOCH = "1700000000"


# The module's Ray instance keeps its session (logs, sockets) in a folder of its own, removed afterwards: by default
# every test run left a session folder in /tmp/ray. Short, under /tmp: Ray's socket paths must fit 107 bytes.
RAY_TEMP = Path("/tmp") / f"vpr-mcap-ray-{os.getpid()}"


@pytest.fixture(scope="module")
def local_ray():
    started = not ray.is_initialized()
    if started:
        RAY_TEMP.mkdir(exist_ok=True)
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir=str(RAY_TEMP))
    yield ray
    if started:
        ray.shutdown()
        shutil.rmtree(RAY_TEMP, ignore_errors=True)


@pytest.mark.slow
def test_the_test_ray_instance_keeps_its_session_in_a_folder_removed_afterwards(local_ray):
    temp = Path(ray._private.worker.global_worker.current_temp_dir)
    assert temp == RAY_TEMP and (temp / "session_latest").exists()  # not /tmp/ray, which nothing cleans


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    return tiny_drives(tmp_path_factory)


@pytest.fixture(scope="module")
def inline(drives, tmp_path_factory):
    """The inline run of the tiny drives (cold cache), and its configuration."""
    root = tmp_path_factory.mktemp("ray")
    config = AnnotateConfig(matching=MatchingConfig(matcher="sift", detector="none"),
                            pairs=PairSelectionConfig(positive_radius_m=3, negative_radius_m=10),
                            cache_dir=root / "cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SOURCE_DATE_EPOCH", EPOCH)
        report = annotate(drives.a, root / "inline.vpr.mcap", drives.b, config=config)
    return {"root": root, "config": config, "report": report, "bytes": (root / "inline.vpr.mcap").read_bytes()}


class _Killer(threading.Thread):
    """SIGKILLs the first worker of this test's Ray instance (a process below this one: another job's Ray
    workers on the machine are left alone) seen running one of PassWorker's methods (its title says so)."""

    def __init__(self, methods=("prepare", "verify")) -> None:
        super().__init__(daemon=True)
        self.titles = tuple(f"ray::PassWorker.{m}" for m in methods)
        self.killed: list[tuple[int, str]] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set() and not self.killed:
            for p in psutil.Process().children(recursive=True):
                try:
                    title = (p.cmdline() or [""])[0]
                except psutil.Error:  # gone meanwhile
                    continue
                if title.startswith(self.titles):
                    os.kill(p.pid, signal.SIGKILL)
                    self.killed.append((p.pid, title))
                    break
            time.sleep(0.005)


def _cold(inline) -> None:
    shutil.rmtree(inline["config"].cache_dir, ignore_errors=True)


@pytest.mark.slow
def test_a_worker_killed_mid_job_is_retried_and_the_output_is_the_inline_bytes(local_ray, drives, inline,
                                                                                 monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", EPOCH)
    _cold(inline)
    out = inline["root"] / "ray.vpr.mcap"
    killer = _Killer()
    with RayPassExecutor(ExecutorConfig(executor="ray", workers=2)) as passes:
        killer.start()
        report = annotate(drives.a, out, drives.b, config=inline["config"], executor=passes)
        killer.stop.set()
    assert killer.killed, "no worker was seen at work: nothing was killed"
    assert out.read_bytes() == inline["bytes"]
    assert report.extractions == inline["report"].extractions == report.n_frames  # the actors did the frames
    assert not psutil.pid_exists(killer.killed[0][0])


@pytest.mark.slow
def test_when_retries_run_out_the_run_fails_and_nothing_half_written_appears(local_ray, drives, inline):
    _cold(inline)
    folder = inline["root"] / "failed"
    folder.mkdir()
    killer = _Killer()
    with pytest.raises(WorkerLost, match="died"):
        with RayPassExecutor(ExecutorConfig(executor="ray", workers=2, retries=0)) as passes:
            killer.start()
            annotate(drives.a, folder / "cut.vpr.mcap", drives.b, config=inline["config"], executor=passes)
    killer.stop.set()
    assert killer.killed and list(folder.iterdir()) == []


@pytest.mark.slow
def test_batch_on_ray_writes_each_row_as_its_own_run_and_a_rerun_skips_them(local_ray, drives, inline,
                                                                           monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", EPOCH)
    _cold(inline)
    root = inline["root"]
    manifest = root / "manifest.csv"
    manifest.write_text(f"query,reference,output\n{drives.a},{drives.b},batch/ab.vpr.mcap\n"
                        f"{drives.b},{drives.a},batch/ba.vpr.mcap\n")
    rows = read_manifest(manifest)
    with RayPassExecutor(ExecutorConfig(executor="ray", workers=2)) as passes:
        first = run_batch(rows, inline["config"], executor=passes)
        again = run_batch(rows, inline["config"], executor=passes)
    assert [r.status for r in first] == ["written", "written"] and [r.status for r in again] == ["skipped"] * 2
    assert (root / "batch" / "ab.vpr.mcap").read_bytes() == inline["bytes"]
    assert first[1].report.cache_hits > 0  # b against a: frames the first row prepared come from the cache
    _cold(inline)
    alone = root / "ba.vpr.mcap"
    annotate(drives.b, alone, drives.a, config=inline["config"])
    assert (root / "batch" / "ba.vpr.mcap").read_bytes() == alone.read_bytes()
    assert not list(Path(root / "batch").glob(".*partial"))
