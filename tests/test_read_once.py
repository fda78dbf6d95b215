"""Issue 18 class 2: every input that is not an MCAP file is read once, so a pipe works (a FIFO, /dev/stdin),
and what a run records (provenance hashes) is the hash of the bytes it read. An MCAP input needs seeking, so a
pipe there is refused at once with a message that says so, without ever opening it.

Each command runs as a real process with a timeout, fed by a real writer process through a real FIFO: a
regression (an input opened twice) fails at the timeout instead of hanging the suite."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tests.tiny_drives import drives, messages, model  # noqa: F401 (fixtures)
from vpr_mcap.cli import main
from vpr_mcap.contract import METADATA_PROVENANCE
from vpr_mcap.io.inputs import read_input, reading_once
from vpr_mcap.io.reader import read_metadata

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 600  # a hang fails here; a clean run of these tiny inputs takes seconds


@pytest.fixture(scope="module")
def pair_list(drives, tmp_path_factory):
    rows = pq.read_table(drives.parquet).to_pylist()
    lines = sorted({(r["query_timestamp"], r["reference_timestamp"], r["label"]) for r in rows})[:3]
    path = tmp_path_factory.mktemp("pairs") / "pairs.csv"
    path.write_text("query_timestamp,reference_timestamp,label\n" + "".join(f"{q},{r},{l}\n" for q, r, l in lines))
    return path


class Fifos:
    """Real FIFOs, each fed by its own writer process (killed at the end if nobody read it)."""

    def __init__(self, folder: Path) -> None:
        self.folder, self.writers = folder, []

    def make(self, name: str, content: bytes | Path) -> Path:
        path = self.folder / name
        os.mkfifo(path)
        source = self.folder / f".{name}.source"
        source.write_bytes(content.read_bytes() if isinstance(content, Path) else content)
        self.writers.append(subprocess.Popen(
            [sys.executable, "-c", "import sys; open(sys.argv[1], 'wb').write(open(sys.argv[2], 'rb').read())",
             str(path), str(source)]))
        return path

    def close(self) -> None:
        for w in self.writers:
            w.kill()
            w.wait()


@pytest.fixture
def fifos(tmp_path):
    f = Fifos(tmp_path)
    yield f
    f.close()


def vpr_mcap(*args: str, stdin=None, input_bytes: bytes | None = None) -> subprocess.CompletedProcess:
    """The CLI as its own process; fails the test at the timeout instead of hanging."""
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    return subprocess.run([sys.executable, "-c", "from vpr_mcap.cli import run; run()", *args], env=env,
                          stdin=stdin, input=input_bytes, capture_output=True, timeout=TIMEOUT_S, cwd=ROOT)


def error_line(proc: subprocess.CompletedProcess) -> str:
    lines = proc.stderr.decode().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    return lines[0]


def sha256(path: Path) -> str:
    return "sha256:" + hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_annotate_reads_its_pair_list_model_and_config_from_fifos_once_and_records_their_hashes(
        drives, model, pair_list, fifos, tmp_path):
    config = tmp_path / "settings.toml"
    config.write_text("[pairs]\nseed = 3\n")
    files = tmp_path / "files.vpr.mcap"
    assert main(drives.annotate_args(drives.a, drives.b, files, "--pairs", str(pair_list), "--model", str(model),
                                     "--config", str(config), "-q")) == 0
    piped = tmp_path / "piped.vpr.mcap"
    proc = vpr_mcap(*drives.annotate_args(drives.a, drives.b, piped, "--pairs", str(fifos.make("p.csv", pair_list)),
                                          "--model", str(fifos.make("m.json", model)),
                                          "--config", str(fifos.make("c.toml", config)), "-q"))
    assert proc.returncode == 0, proc.stderr.decode()
    recorded = read_metadata(piped, METADATA_PROVENANCE)
    assert recorded["pairs_file.content_hash"] == sha256(pair_list)  # hashed from the bytes read, not re-read
    assert recorded["model.content_hash"] == sha256(model)
    assert recorded["pairs_file.size_bytes"] == str(pair_list.stat().st_size)
    features = [m for m in messages(piped) if m[0] == "/vpr/pair_features"]
    assert features and features == [m for m in messages(files) if m[0] == "/vpr/pair_features"]


@pytest.mark.slow
def test_pair_list_on_stdin(drives, pair_list, tmp_path):
    out = tmp_path / "stdin.vpr.mcap"
    proc = vpr_mcap(*drives.annotate_args(drives.a, drives.b, out, "--pairs", "/dev/stdin", "-q"),
                    input_bytes=pair_list.read_bytes())  # a pipe: subprocess feeds stdin through one
    assert proc.returncode == 0, proc.stderr.decode()
    assert read_metadata(out, METADATA_PROVENANCE)["pairs_file.content_hash"] == sha256(pair_list)


@pytest.mark.slow
def test_train_and_evaluate_read_features_and_models_from_fifos(drives, model, fifos, tmp_path):
    trained = tmp_path / "t.json"
    proc = vpr_mcap("train", str(fifos.make("f.parquet", drives.parquet)), "-o", str(trained),
                    "--method", "sift+icp", "-q")
    assert proc.returncode == 0, proc.stderr.decode()
    assert json.loads(trained.read_text())["scorer"] == json.loads(model.read_text())["scorer"]
    proc = vpr_mcap("evaluate", str(fifos.make("g.parquet", drives.parquet)),
                    "--model", str(fifos.make("m.json", model)),
                    "-o", str(tmp_path / "report"), "--json", "-q", "--in-sample")  # the model's own pairs
    assert proc.returncode == 0, proc.stderr.decode()
    assert main(["evaluate", str(drives.parquet), "--model", str(model), "-o", str(tmp_path / "files"), "-q",
                 "--in-sample"]) == 0
    assert (tmp_path / "report" / "results.json").read_bytes() != b""
    piped, files = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("report", "files"))
    assert piped == files and piped["pair_lists"]


@pytest.mark.slow
def test_batch_reads_its_manifest_and_a_pair_list_named_by_two_rows_from_fifos(drives, model, pair_list, fifos,
                                                                                tmp_path):
    pairs = fifos.make("p.csv", pair_list)
    manifest = fifos.make("jobs.csv", f"query,reference,pairs,output\n{drives.a},{drives.b},{pairs},one.vpr.mcap\n"
                                      f"{drives.a},{drives.b},{pairs},two.vpr.mcap\n".encode())
    proc = vpr_mcap("batch", str(manifest), "-o", str(tmp_path / "out"), "--model", str(fifos.make("m.json", model)),
                    "--matcher", "sift", "--cache-dir", str(drives.cache), "--positive-radius", "3",
                    "--negative-radius", "10", "-q")
    assert proc.returncode == 0, proc.stderr.decode()
    for name in ("one", "two"):
        recorded = read_metadata(tmp_path / "out" / f"{name}.vpr.mcap", METADATA_PROVENANCE)
        assert recorded["pairs_file.content_hash"] == sha256(pair_list)
        assert recorded["model.content_hash"] == sha256(model)


@pytest.mark.parametrize("command", ["info", "annotate", "export", "submap", "view", "config-from"])
@pytest.mark.slow
def test_an_mcap_fifo_is_refused_at_once_without_being_opened(drives, tmp_path, command):
    pipe = tmp_path / "drive.mcap"
    os.mkfifo(pipe)  # no writer: opening it would block, so a pass shows it was never opened
    out = str(tmp_path / "out")
    args = {"info": ["info", str(pipe)],
            "annotate": drives.annotate_args(pipe, drives.b, Path(out)),
            "export": ["export", str(drives.annotated), str(pipe), "-o", out],
            "submap": ["submap", str(pipe), "-o", out],
            "view": ["view", str(pipe), "-o", out],
            "config-from": drives.annotate_args(drives.a, drives.b, Path(out), "--config-from", str(pipe))}[command]
    proc = vpr_mcap(*args)
    assert proc.returncode == 2
    line = error_line(proc)
    assert f"{pipe}: is a pipe (FIFO), not an MCAP file" in line and "save it to a file first" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive.mcap"]


def test_an_mcap_on_stdin_is_refused_when_it_is_a_pipe_and_read_when_it_is_a_file(drives):
    proc = vpr_mcap("info", "/dev/stdin", input_bytes=drives.a.read_bytes())
    assert proc.returncode == 2 and "is a pipe (FIFO), not an MCAP file" in error_line(proc)
    with open(drives.a, "rb") as stdin:  # `< drive.mcap`: stdin is the file itself, which can be sought
        proc = vpr_mcap("info", "/dev/stdin", stdin=stdin)
    assert proc.returncode == 0, proc.stderr.decode()


def test_within_a_run_a_file_is_read_once_even_if_it_changes(tmp_path):
    path = tmp_path / "p.csv"
    path.write_bytes(b"first")
    with reading_once():
        assert read_input(path).data == b"first"
        with open(path, "r+b") as f:  # the same file (inode), rewritten in place
            f.write(b"later")
        assert read_input(path).data == b"first"  # what the run used is what it records
    assert read_input(path).data == b"later"


def test_a_folder_given_as_a_pair_list_is_one_line(drives, tmp_path, capsys):
    folder = tmp_path / "lists"
    folder.mkdir()
    shutil.copy(drives.a, tmp_path / "a.mcap")
    assert main(drives.annotate_args(tmp_path / "a.mcap", drives.b, tmp_path / "o.vpr.mcap",
                                     "--pairs", str(folder))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {folder}: is a folder, not a pair list"]
