"""A new user's first hour (issue 19, and evaluate's items of issue 18 §9): what a user sees, through the real
command in a real process, on a real terminal (a pty) where the output depends on it.

Missing extras and system libraries are made unimportable for real in the child process (a meta-path finder
that refuses the package, or a ``cv2`` raising the ImportError the dynamic loader gives without libGL), never
by replacing our own code.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import pty
import re
import struct
import subprocess
import sys
import termios
import textwrap
from pathlib import Path

import pytest

from vpr_mcap.cli import main

ROOT = Path(__file__).parents[1]
ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
RUN_CLI = "from vpr_mcap.cli import run; run()"  # what the console script runs, with sys.argv[1:] as the arguments


def child_env(**extra: str) -> dict[str, str]:
    """This tree first on the path; no colour or width from the test runner's own terminal."""
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES", "FORCE_COLOR", "NO_COLOR")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.update(extra)
    return env


def in_pty(args: list[str], columns: int = 100, env: dict[str, str] | None = None, timeout: float = 300,
           cwd: Path | None = None) -> tuple[int, str]:
    """Run ``vpr-mcap ARGS`` with stdin, stdout and stderr on one pseudo-terminal of ``columns`` columns; its exit
    status and everything it printed (ANSI codes removed, ``\\r\\n`` as ``\\n``)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, columns, 0, 0))
    proc = subprocess.Popen([sys.executable, "-c", RUN_CLI, *args], stdin=slave, stdout=slave, stderr=slave,
                            env=env or child_env(), cwd=cwd, close_fds=True)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError as exc:  # EIO: the child closed the terminal
            if exc.errno != errno.EIO:
                raise
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    status = proc.wait(timeout=timeout)
    return status, ANSI.sub("", b"".join(chunks).decode("utf-8", "replace")).replace("\r\n", "\n")


def cli(args: list[str], env: dict[str, str] | None = None, timeout: float = 300,
        python_args: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    """``vpr-mcap ARGS`` in a child process, stdout and stderr captured (pipes: not a terminal)."""
    return subprocess.run([sys.executable, *python_args, "-c", RUN_CLI, *args], capture_output=True,
                          text=True, env=env or child_env(), timeout=timeout)


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    """A small converted synthetic drive (8 frames)."""
    root = tmp_path_factory.mktemp("drive")
    assert main(["synth", "-o", str(root / "src"), "--frames", "8", "--image-size", "64x48", "-q"]) == 0
    (folder,) = (root / "src").iterdir()
    assert main(["convert", str(folder), "-o", str(root / "day.mcap"), "-q"]) == 0
    return root / "day.mcap"


# ---------------------------------------------------------------- item 2: info and plugins on a terminal


def test_info_on_a_terminal_is_a_table_in_seconds_with_rounded_rates_and_iso_times(drive):
    status, text = in_pty(["info", str(drive)], columns=80)
    assert status == 0, text
    assert "{" not in text and '"rate_hz"' not in text  # before: 101 lines of JSON on a terminal too
    lines = text.splitlines()
    assert re.fullmatch(r".*day\.mcap: \d+\.\d MB, \d+ messages on 8 topics in \d+ chunks? \(written by vpr-mcap\)",
                        lines[0]), lines[0]
    assert re.fullmatch(r"\d+\.\d s of log, 2014-12-09T13:21:\d\d\.\d{3}Z to \d\d:\d\d:\d\d\.\d{3}Z", lines[1]), lines[1]
    table = [line for line in lines if re.match(r"/\S+ +foxglove\.", line)]
    rows = {line.split()[0]: line.split() for line in table}
    assert rows["/ins/pose"][1:4] == ["foxglove.PoseInFrame", rows["/ins/pose"][2], "50.0"]  # 50.00014... rounded
    assert rows["/tf_static"][3] == "-"  # messages at one instant have no rate
    assert len(rows) == 8 and all(len(line.rstrip()) <= 80 for line in table), text  # fits the terminal
    assert "/stereo/centre/camera_info" in rows  # topic names whole (before: "/stereo/centre…")


def test_info_json_is_the_switch_on_a_terminal_and_in_a_pipe(drive):
    status, text = in_pty(["info", str(drive), "--json"])
    assert status == 0
    data = json.loads(text)
    assert data["command"] == "info" and len(data["channels"]) == 8
    piped = cli(["info", str(drive), "--json"])
    assert json.loads(piped.stdout)["messages"] == data["messages"]
    plain = cli(["info", str(drive)])  # no --json in a pipe: the same table as on a terminal
    assert plain.returncode == 0 and plain.stdout.startswith(f"{drive}: ") and "{" not in plain.stdout


def test_plugins_on_a_terminal_is_a_table_and_json_only_when_asked():
    status, text = in_pty(["plugins"], columns=120)
    assert status == 0, text
    assert not text.lstrip().startswith("{") and '"plugins"' not in text
    assert re.search(r"│ converter\s+│ robotcar\s+│ vpr-mcap", text), text
    assert "methods (--matcher NAME): sift = sift + nn-ratio" in text
    status, text = in_pty(["plugins", "--json"])
    assert status == 0 and {"robotcar", "sift"} <= {p["name"] for p in json.loads(text)["plugins"]}
