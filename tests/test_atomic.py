"""Atomic output: fsync before and after the rename, stale partials of dead runs removed, live ones kept,
outputs that cannot be written refused before any work (issue 9 items 6 and 7)."""

from __future__ import annotations

import logging
import os
import signal
import stat
import subprocess
import sys
import time

import pytest

from vpr_mcap.errors import InputError
from vpr_mcap.io import atomic
from vpr_mcap.io.atomic import atomic_output, atomic_path, check_output, remove_stale_partials

HOLD_PARTIAL = """
import sys, time
from vpr_mcap.io.atomic import atomic_output
with atomic_output(sys.argv[1]) as (tmp, f):
    f.write(b"x" * 1000); f.flush()
    print(tmp, flush=True)
    time.sleep(60)
"""


def hold_partial(target):
    """A real process writing ``target`` through atomic_output, stopped mid-write; returns (process, partial)."""
    p = subprocess.Popen([sys.executable, "-c", HOLD_PARTIAL, str(target)], stdout=subprocess.PIPE, text=True)
    partial = p.stdout.readline().strip()
    assert partial, "the helper process did not start"
    return p, partial


def test_partial_of_a_killed_run_is_removed_by_the_next_write_and_a_live_one_is_kept(tmp_path, caplog):
    live, running = hold_partial(tmp_path / "out.mcap")  # a concurrent run writing the same target
    killed, stale = hold_partial(tmp_path / "out.mcap")
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    try:
        assert os.path.exists(stale) and os.path.exists(running)
        atomic._swept.clear()
        with caplog.at_level(logging.WARNING, logger="vpr_mcap"):
            with atomic_output(tmp_path / "out.mcap") as (_, f):
                f.write(b"done")
        assert not os.path.exists(stale) and os.path.exists(running)
        assert [r.getMessage() for r in caplog.records] == [
            f"removed {stale}, left by an interrupted run (pid {killed.pid})"]
        assert (tmp_path / "out.mcap").read_bytes() == b"done"
    finally:
        live.kill()
        live.wait()


def test_partials_of_other_hosts_and_other_files_are_not_touched(tmp_path):
    foreign = tmp_path / ".out.mcap.otherhost-1.abcd.partial"
    user_file = tmp_path / "notes.partial"
    foreign.write_text("x")
    user_file.write_text("x")
    assert remove_stale_partials(tmp_path) == []
    assert foreign.exists() and user_file.exists()


def test_partial_of_an_interrupted_write_is_removed_at_once(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(tmp_path / "out.parquet", ".parquet") as tmp:
            tmp.write_bytes(b"half")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("existing", [False, True])
@pytest.mark.parametrize("writer", ["atomic_output", "atomic_path"])
def test_file_is_fsynced_before_the_rename_and_the_folder_after(tmp_path, monkeypatch, writer, existing):
    target = tmp_path / "out.bin"
    if existing:
        target.write_bytes(b"old")
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):  # the real fsync, recording what it was given and whether the target holds the new bytes
        kind = "folder" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file"
        events.append(("fsync", kind, target.exists() and target.read_bytes() == b"data"))
        real_fsync(fd)

    def replace(a, b):
        events.append(("replace", os.path.basename(b)))
        real_replace(a, b)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    if writer == "atomic_output":
        with atomic_output(target) as (_, f):
            f.write(b"data")
    else:
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"data")
    # a new target is renamed without replacing (renameat2), an existing one replaced by os.replace
    assert events == [("fsync", "file", False), *([("replace", "out.bin")] if existing else []),
                      ("fsync", "folder", True)]
    assert target.read_bytes() == b"data"


def test_outputs_that_cannot_be_written_are_refused(tmp_path):
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="is a folder"):
        check_output(tmp_path / "folder")
    with pytest.raises(InputError, match="is a file, not a folder"):
        check_output(tmp_path / "file" / "deeper" / "out.mcap")
    with pytest.raises(InputError, match="is a file; the output is a folder"):
        check_output(tmp_path / "file", folder=True)
    with pytest.raises(InputError, match="already exists"):
        check_output(tmp_path / "file", overwrite=False)
    (tmp_path / "folder" / "x").write_text("x")
    with pytest.raises(InputError, match="already exists"):
        check_output(tmp_path / "folder", overwrite=False, folder=True)
    assert check_output(tmp_path / "new" / "out.mcap", overwrite=False) == tmp_path / "new" / "out.mcap"
    (tmp_path / "empty").mkdir()
    assert check_output(tmp_path / "empty", overwrite=False, folder=True)  # nothing there to lose
    with pytest.raises(InputError, match="is a folder"):  # the writers refuse too, before creating anything
        with atomic_output(tmp_path / "folder"):
            pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "file", "folder"]


def test_kill_during_a_write_leaves_the_old_target(tmp_path):
    target = tmp_path / "out.mcap"
    target.write_bytes(b"old")
    p, partial = hold_partial(target)
    p.send_signal(signal.SIGKILL)
    p.wait()
    time.sleep(0.05)
    assert target.read_bytes() == b"old" and os.path.exists(partial)
