"""Issue 18 class 9 (disk full): every writing command on a real full filesystem (a size-limited tmpfs mounted in
a private mount namespace, ``unshare -rm``) and under a real file-size limit (RLIMIT_FSIZE, EFBIG): exit 2, one
line naming the file that could not be written, nothing left behind (no partial, no folder the run made, none
of the files it had written before the one that failed), and every input as it was."""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.shared_data import EE5346
from tests.test_bad_messages import the_error
from tests.tiny_drives import drives, model  # noqa: F401 (fixtures)

ROOT = Path(__file__).resolve().parents[1]
ON_SMALL_DISK = r"""
import json, os, subprocess, sys
mount, size, ballast, args = sys.argv[1], sys.argv[2], sys.argv[3] == "1", sys.argv[4:]
subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", mount], check=True)
if ballast:  # fill it to the last byte
    try:
        with open(os.path.join(mount, "ballast"), "wb") as f:
            while True:
                f.write(b"\0" * 1024)
                f.flush()
    except OSError:
        pass
proc = subprocess.run([sys.executable, "-c", "from vpr_mcap.cli import run; run()", *args], capture_output=True,
                      text=True)
left = sorted(os.path.relpath(os.path.join(d, n), mount) for d, ds, fs in os.walk(mount) for n in ds + fs)
print(json.dumps({"code": proc.returncode, "stderr": proc.stderr, "left": left}))
"""


def _can_mount() -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", "d=$(mktemp -d) && mount -t tmpfs -o size=4k tmpfs $d"],
                           capture_output=True)
    return probe.returncode == 0


SMALL_DISK = pytest.mark.skipif(not _can_mount(), reason="no private mount namespace (unshare -rm) for a small tmpfs")


def _without_training_record(model: Path) -> Path:
    """The model beside itself without the record of its training pairs (these): ``score`` then has no warning to
    give before the error under test."""
    payload = json.loads(model.read_text())
    payload["summary"].pop("training", None)
    target = model.with_name(model.stem + "-no-record.json")
    target.write_text(json.dumps(payload))
    return target


def commands(drives, model, out: Path) -> dict[str, tuple[list[str], Path]]:
    """Each writing command with its output under ``out`` (in folders the run has to make): (args, output)."""
    deep = out / "new" / "deeper"
    return {
        "synth": (["synth", "-o", str(deep), "--frames", "2", "--image-size", "32x24"], deep),
        "convert": (["convert", str(drives.src_a), "-o", str(deep / "a.mcap")], deep / "a.mcap"),
        "submap": (["submap", str(drives.a), "-o", str(deep / "s.mcap")], deep / "s.mcap"),
        "annotate": (drives.annotate_args(drives.a, drives.b, deep / "a.vpr.mcap", "--max-pairs", "2"),
                     deep / "a.vpr.mcap"),
        "export": (["export", str(drives.annotated), "-o", str(deep / "f.parquet")], deep / "f.parquet"),
        "score": (["score", str(drives.annotated), "--model", str(_without_training_record(model)), "-o",
                   str(deep / "s.vpr.mcap")], deep / "s.vpr.mcap"),
        "view": (["view", str(drives.annotated), "-o", str(deep / "a.rrd")], deep / "a.rrd"),
        "train (a file)": (["train", str(drives.parquet), "-o", str(deep / "m.json"), "--method", "sift+icp"],
                           deep / "m.json"),
        "train (a folder)": (["train", str(drives.parquet), "-o", str(deep / "models"), "--method", "sift+icp"],
                             deep / "models"),
        "evaluate": (["evaluate", str(drives.parquet), "--model", str(model), "--in-sample",  # its training pairs
                      "-o", str(deep / "report")], deep / "report"),
        "import-ee5346": (["import-ee5346", str(EE5346), "-o", str(deep / "e.parquet")], deep / "e.parquet"),
        "reproduce-ee5346": (["reproduce-ee5346", str(EE5346), "-o", str(deep / "r")], deep / "r"),
        "demo": (["demo", "-o", str(deep / "demo"), "--frames", "8", "--image-size", "64x48", "--matcher", "sift"],
                 deep / "demo"),
    }


def inputs_digest(drives, model) -> str:
    digest = hashlib.sha256()
    for path in (drives.a, drives.b, drives.annotated, drives.parquet, model):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def assert_named_refusal(code: int, stderr: str, output: Path, reason: str) -> None:
    assert code == 2, stderr
    line = the_error(stderr)  # the one error line (after only what the run chose: matcher, detector)
    named = line.split(": cannot be written: ")
    assert len(named) == 2 and named[1] == reason, line
    assert named[0].startswith(f"error: {output}"), line  # the output, or the file of it that failed


@SMALL_DISK
@pytest.mark.parametrize("name", ["synth", "convert", "submap", "annotate", "score", "export", "view", "train (a file)",
                                  "train (a folder)", "evaluate", "import-ee5346", "reproduce-ee5346", "demo"])
@pytest.mark.slow
def test_a_full_disk_is_one_line_naming_the_file_and_leaves_nothing(drives, model, tmp_path, name):
    if "ee5346" in name and not EE5346.is_dir():
        pytest.skip("EE5346 data not present")
    disk = tmp_path / "disk"
    disk.mkdir()
    args, output = commands(drives, model, disk)[name]
    before = inputs_digest(drives, model)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(["unshare", "-rm", sys.executable, "-c", ON_SMALL_DISK, str(disk), "64k", "1", *args],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert_named_refusal(result["code"], result["stderr"], output, "No space left on device")
    assert result["left"] == ["ballast"]  # not a partial, not the folders it made
    assert inputs_digest(drives, model) == before


@SMALL_DISK
@pytest.mark.slow
def test_a_disk_that_fills_half_way_through_a_folder_output_takes_back_what_was_written(drives, model, tmp_path):
    """The report's first files fit, a later one does not: those written are removed again, and the folders."""
    disk = tmp_path / "disk"
    disk.mkdir()
    args, output = commands(drives, model, disk)["evaluate"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(["unshare", "-rm", sys.executable, "-c", ON_SMALL_DISK, str(disk), "16k", "0", *args],
                          capture_output=True, text=True, env=env, timeout=600)
    result = json.loads(proc.stdout)
    assert_named_refusal(result["code"], result["stderr"], output, "No space left on device")
    assert ".png" in result["stderr"]  # results.json and results.md were written before it
    assert result["left"] == []


@pytest.mark.parametrize("name", ["convert", "export", "evaluate"])
@pytest.mark.slow
def test_a_file_size_limit_is_one_line_naming_the_file_and_leaves_nothing(drives, model, tmp_path, name):
    args, output = commands(drives, model, tmp_path / "out")[name]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", "from vpr_mcap.cli import run; run()", *args], env=env,
                          capture_output=True, text=True, timeout=600,
                          preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (3000, 3000)))
    assert_named_refusal(proc.returncode, proc.stderr, output, "File too large")
    assert list(tmp_path.iterdir()) == []
