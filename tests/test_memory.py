"""The process settings of ``vpr_mcap.memory``: each measured by what it changes (page faults, the collector's
thresholds and frozen objects), each in a fresh interpreter so that this test process keeps its own."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

glibc = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")

KEPT = """
import os, sys, threading
import numpy as np
from vpr_mcap.memory import keep_freed_memory
if sys.argv[1] == "kept":
    assert keep_freed_memory() is True
    assert keep_freed_memory() is True  # once per process: the answer is the first call's
def resident() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
grown = []
def frames():  # in a worker thread, as annotate's jobs run: 5 frames' tensors of 80 MB, written then freed
    before = resident()
    for _ in range(5):
        block = np.empty(20 << 20, dtype=np.float32)
        block.fill(1.0)
        del block
    grown.append(resident() - before)
worker = threading.Thread(target=frames)
worker.start()
worker.join()
print(grown[0] >> 20)
"""


def run_python(code: str, *args: str) -> str:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, check=True).stdout


@glibc
def test_a_freed_block_is_kept_for_the_next_frame_not_handed_back():
    handed_back = int(run_python(KEPT, "default"))  # MiB still resident after the five frames
    kept = int(run_python(KEPT, "kept"))
    assert handed_back < 16  # glibc's default: each 80 MB block mapped anew and unmapped when freed
    assert 70 < kept < 100  # the block stays in the heap, and the next frames reuse it rather than add their own


def test_full_collections_are_rarer_and_young_ones_unchanged():
    out = run_python("import gc; young = gc.get_threshold()[:2]; from vpr_mcap.memory import fewer_full_collections;"
                     "fewer_full_collections(); print(gc.get_threshold()[:2] == young, gc.get_threshold()[2])")
    assert out.split() == ["True", "100"]


def test_skipping_the_exit_collections_freezes_every_object_alive():
    out = run_python("import gc; from vpr_mcap.memory import skip_exit_collections; n = len(gc.get_objects());"
                     "skip_exit_collections(); print(gc.get_freeze_count() >= n, len(gc.get_objects()))")
    assert out.split() == ["True", "0"]


def test_the_console_entry_point_runs_the_command_with_the_batch_settings():
    code = ("import gc, sys; sys.argv = ['vpr-mcap', '--version']; from vpr_mcap import cli;"
            "import atexit; atexit.register(lambda: print(gc.get_threshold()[2], gc.get_freeze_count() > 0));"
            "cli.run()")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-2:] == ["100", "True"]
