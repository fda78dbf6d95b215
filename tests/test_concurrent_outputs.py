"""Issue 18 class 6: two runs onto one new output. Without --overwrite the final rename never replaces a file
that appeared meanwhile (renameat2 RENAME_NOREPLACE, else a hard link): the later run fails with one line and
leaves nothing; with --overwrite the later run replaces, atomically. Files, folders, and whole commands, each
against a real second process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.tiny_drives import drives, messages, model  # noqa: F401 (fixtures)
from vpr_mcap.cli import main
from vpr_mcap.contract import METADATA_ANNOTATE
from vpr_mcap.errors import InputError
from vpr_mcap.io.atomic import atomic_folder, atomic_output, atomic_path
from vpr_mcap.io.outputs import OutputAppeared, command_outputs, declare
from vpr_mcap.io.reader import read_metadata

ROOT = Path(__file__).resolve().parents[1]


def other_process_writes(path: Path, data: bytes = b"theirs") -> None:
    """A real second process puts a complete file at ``path`` (its own atomic write)."""
    code = ("import sys; from pathlib import Path; from vpr_mcap.io.atomic import atomic_output\n"
            "with atomic_output(sys.argv[1]) as (_, f): f.write(sys.argv[2].encode())")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    subprocess.run([sys.executable, "-c", code, str(path), data.decode()], check=True, env=env, timeout=120)


@pytest.mark.parametrize("writer", ["atomic_output", "atomic_path", "atomic_folder"])
def test_a_new_output_that_appears_meanwhile_is_not_replaced(tmp_path, writer):
    target = tmp_path / "new" / "out.bin"
    with pytest.raises(OutputAppeared, match="appeared while this run was writing it"):
        if writer == "atomic_output":
            with atomic_output(target) as (_, f):
                f.write(b"ours")
                other_process_writes(target)
        elif writer == "atomic_path":
            with atomic_path(target) as tmp:
                tmp.write_bytes(b"ours")
                other_process_writes(target)
        else:
            with atomic_folder(target) as tmp:
                (tmp / "a").write_bytes(b"ours")
                other_process_writes(target)
    assert target.read_bytes() == b"theirs"  # the other run's complete file, untouched
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.bin"]  # and no partial of ours


def test_with_overwrite_the_later_run_replaces_it_whole(tmp_path):
    target = tmp_path / "out.bin"
    with command_outputs(overwrite=True):
        declare(target)
        with atomic_output(target) as (_, f):
            f.write(b"ours")
            other_process_writes(target)
    assert target.read_bytes() == b"ours"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]


def test_a_failed_command_puts_back_what_it_replaced_and_removes_what_it_added(tmp_path):
    report = tmp_path / "report"
    report.mkdir()
    (report / "results.json").write_text("old")
    with pytest.raises(InputError, match="disk"):
        with command_outputs(overwrite=True) as run:
            declare(report)
            with atomic_output(report / "results.json", "w") as (_, f):
                f.write("new")
            with atomic_output(report / "plots" / "a.png") as (_, f):
                f.write(b"png")
            assert (report / "results.json").read_text() == "new"
            raise InputError(report / "plots" / "b.png", "disk")
    assert run.replaced and sorted(p.name for p in report.iterdir()) == ["results.json"]
    assert (report / "results.json").read_text() == "old"


def start_cli(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "SOURCE_DATE_EPOCH": "0"}
    return subprocess.Popen([sys.executable, "-c", "from vpr_mcap.cli import run; run()", *args], env=env, cwd=ROOT,
                            stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_two_annotate_runs_onto_one_new_output_one_wins_and_the_other_says_so(drives, tmp_path):
    out = tmp_path / "shared.vpr.mcap"
    runs = {n: start_cli(*drives.annotate_args(drives.a, drives.b, out, "--max-pairs", str(n), "-q")) for n in (4, 1)}
    results = {n: (p.wait(timeout=600), p.stderr.read().strip().splitlines()) for n, p in runs.items()}
    codes = sorted(code for code, _ in results.values())
    assert codes == [0, 2], results
    winner = next(n for n, (code, _) in results.items() if code == 0)
    _, loser_err = next(r for r in results.values() if r[0] == 2)
    assert len(loser_err) == 1 and loser_err[0].startswith(f"error: {out}: "), loser_err
    assert any(why in loser_err[0] for why in ("is being written by another run", "appeared while this run was writing",
                                                "already exists")), loser_err
    assert read_metadata(out, METADATA_ANNOTATE)["n_pairs"] == str(winner)  # the winner's whole file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shared.vpr.mcap"]


@pytest.mark.slow
def test_two_evaluate_runs_onto_one_new_report_folder(drives, model, tmp_path):
    out = tmp_path / "report"
    runs = [start_cli("evaluate", str(drives.parquet), "-o", str(out), "-q", *extra) for extra in
            (["--model", str(model), "--in-sample"], [])]
    results = [(p.wait(timeout=600), p.stderr.read().strip().splitlines()) for p in runs]
    assert sorted(code for code, _ in results) == [0, 2], results
    winner = next(i for i, (code, _) in enumerate(results) if code == 0)
    loser_err = results[1 - winner][1]
    assert len(loser_err) == 1 and loser_err[0].startswith("error: ") and str(out) in loser_err[0], loser_err
    alone = tmp_path / "alone"
    assert main(["evaluate", str(drives.parquet), "-o", str(alone), "-q",
                 *(["--model", str(model), "--in-sample"] if winner == 0 else [])]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in alone.iterdir())
    assert json.loads((out / "results.json").read_text()) == json.loads((alone / "results.json").read_text())


@pytest.mark.slow
def test_two_annotate_runs_with_overwrite_both_succeed_and_the_file_is_whole(drives, tmp_path):
    out = tmp_path / "o.vpr.mcap"
    assert main(drives.annotate_args(drives.a, drives.b, out, "--max-pairs", "2", "-q")) == 0
    runs = [start_cli(*drives.annotate_args(drives.a, drives.b, out, "--max-pairs", str(n), "--overwrite", "-q"))
            for n in (3, 1)]
    assert [p.wait(timeout=600) for p in runs] == [0, 0]
    assert read_metadata(out, METADATA_ANNOTATE)["n_pairs"] in ("3", "1")
    assert messages(out)  # a whole, readable file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.vpr.mcap"]


HOLD = """
import sys, time
from vpr_mcap.io.outputs import command_outputs, declare
with command_outputs(overwrite=False):
    declare(sys.argv[1])
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
"""


@pytest.mark.slow
def test_a_run_writing_an_output_holds_it_the_next_is_refused_or_with_overwrite_waits(drives, tmp_path, capsys):
    out = tmp_path / "f.parquet"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out), "8"], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert holder.stdout.readline().strip() == "held"
        held_at = time.monotonic()
        capsys.readouterr()
        assert main(["export", str(drives.annotated), "-o", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"error: {out}: is being written by another run (wait for it to finish, or pass --overwrite to "
                       "replace its result when it is done)"]
        assert not out.exists()
        assert main(["export", str(drives.annotated), "-o", str(out), "--overwrite"]) == 0  # waits, then writes
        assert time.monotonic() - held_at >= 8  # it wrote only after the other run had finished
        assert "waiting for it to finish" in capsys.readouterr().err
    finally:
        holder.kill()
        holder.wait()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.parquet"]  # the lock file gone with its run
