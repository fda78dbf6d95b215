"""The command-line conventions of docs/cli.md, each pinned on the real commands (issue 13 "Command line",
issue 9 items 4, 6, 7, 9, 13 and the exit codes)."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from importlib.metadata import version
from pathlib import Path

import pytest

from tests.shared_data import EE5346
from tests.tiny_drives import tiny_drives
from vpr_mcap.cli import app, main
from vpr_mcap.io.reader import copy_messages, iter_messages
from vpr_mcap.io.writer import McapWriter
from vpr_mcap.matching import available_methods

CLI = str(Path(sys.executable).with_name("vpr-mcap"))


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    return tiny_drives(tmp_path_factory)


@pytest.fixture(scope="module")
def models(drives, tmp_path_factory):
    out = tmp_path_factory.mktemp("models") / "m.json"
    assert main(["train", str(drives.parquet), "-o", str(out), "--method", "sift+icp", "-q"]) == 0
    return out


def writing_commands(drives, models, out: Path) -> dict[str, list[str]]:
    """Each command that writes, with cheap real inputs and ``out`` as its output (the EE5346 commands where the
    shared data is present: a clone without ``../shared`` runs the rest)."""
    commands = {
        "synth": ["synth", "-o", str(out), "--frames", "1", "--image-size", "32x24"],
        "convert": ["convert", str(drives.src_a), "-o", str(out), "--sensors", "ins"],
        "submap": ["submap", str(drives.a), "-o", str(out), "--every", "5"],
        "annotate": drives.annotate_args(drives.a, drives.b, out, "--max-pairs", "2"),
        "score": ["score", str(drives.annotated), "--model", str(models), "-o", str(out)],
        "export": ["export", str(drives.annotated), "-o", str(out)],
        "train": ["train", str(drives.parquet), "-o", str(out), "--method", "sift+icp"],
        # --in-sample: its training rows
        "evaluate": ["evaluate", str(drives.parquet), "--model", str(models), "-o", str(out), "--in-sample"],
        "import-ee5346": ["import-ee5346", str(EE5346), "-o", str(out)],
        "reproduce-ee5346": ["reproduce-ee5346", str(EE5346), "-o", str(out)],
        "demo": ["demo", "-o", str(out), "--frames", "8", "--image-size", "64x48", "--matcher", "sift"],
    }
    return {name: args for name, args in commands.items() if "ee5346" not in name or EE5346.is_dir()}


FOLDER_OUTPUTS = {"synth", "evaluate", "reproduce-ee5346", "demo"}
READ_ONLY = {"info", "plugins", "verify"}  # commands that write nothing (a new writing command takes -o, --overwrite)
IDEMPOTENT = {"download-ee5346"}  # keeps what is already right (checksummed files): -o but no --overwrite
ALL_COMMANDS = {"synth", "convert", "info", "plugins", "submap", "annotate", "score", "demo", "export", "train",
                "evaluate", "import-ee5346", "reproduce-ee5346", "download-ee5346", "verify"}


def one_error_line(capsys, *words: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    for w in words:
        assert w in err[0], (w, err[0])
    return err[0]


def registered():
    import typer.main

    return typer.main.get_command(app).commands


# ---------------------------------------------------------------- options every command has


def test_every_command_has_quiet_and_verbose_and_every_writer_json_output_and_overwrite():
    commands = registered()
    assert set(commands) >= ALL_COMMANDS
    for name, cmd in commands.items():
        opts = {o for p in cmd.params for o in p.opts}
        assert {"-q", "--quiet", "-v", "--verbose", "--json"} <= opts, name
        if name not in READ_ONLY:
            assert {"-o", "--output"} <= opts and ("--overwrite" in opts) == (name not in IDEMPOTENT), name
        assert "--out" not in opts and "--pair-list" not in opts, name


def test_help_shows_flags_as_flags_and_lists_the_matchers(capsys):
    for name in ALL_COMMANDS:
        assert main([name, "--help"]) == 0
        text = capsys.readouterr().out
        assert "<bool>" not in text, name
    main(["convert", "--help"])
    assert "  --lossless " in capsys.readouterr().out
    main(["annotate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert all(m in text for m in available_methods())


def shown_help(command: str) -> dict[str, str]:
    """Each option of ``command`` and the help text ``--help`` shows for it (settings: filled in as help is shown)."""
    import typer.main

    cmd = typer.main.get_command(app).commands[command]
    cmd.get_help(cmd.make_context(command, [], resilient_parsing=True))
    return {p.opts[-1]: p.help for p in cmd.params if p.param_type_name == "option"}


def test_every_option_has_help_and_a_setting_shows_the_help_declared_on_its_configuration_field():
    """A setting's help is declared once, beside the configuration field it sets (``setting(help=...)``), and
    shown with the field's limits: the same words wherever two commands set the same field."""
    from vpr_mcap.annotate.config import AnnotateConfig
    from vpr_mcap.io.plugins import ConvertConfig
    from vpr_mcap.io.sync import SyncConfig
    from vpr_mcap.io.synthesizers import synthetic_config

    for name in registered():
        assert all(shown_help(name).values()), name

    def declared(config, name: str) -> str:
        return next(f for f in dataclasses.fields(config) if f.name == name).metadata["help"]

    assert (shown_help("synth")["--frames"] == declared(synthetic_config(), "frames") + " (>= 1, <= 100000)"
            == "camera frames (>= 1, <= 100000)")
    assert shown_help("convert")["--start"] == declared(ConvertConfig, "start_s") + " (>= 0)"
    smoothing = declared(SyncConfig, "smoothing")
    assert smoothing.startswith("pose smoothing") and "sync" in {f.name for f in dataclasses.fields(AnnotateConfig)}
    assert shown_help("submap")["--smoothing"] == shown_help("annotate")["--smoothing"] == smoothing
    assert shown_help("reproduce-ee5346")["--C"] == "the paper SVMs' regularisation C (> 0)"  # its own words


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"vpr-mcap {version('vpr-mcap')}"


@pytest.mark.slow
def test_shell_completion_is_on():
    script = subprocess.run([CLI, "--show-completion", "bash"], capture_output=True, text=True)
    assert script.returncode == 0 and "_VPR_MCAP_COMPLETE" in script.stdout
    env = {**os.environ, "_VPR_MCAP_COMPLETE": "complete_bash", "COMP_WORDS": "vpr-mcap annotate --matcher su",
           "COMP_CWORD": "3"}
    done = subprocess.run([CLI], capture_output=True, text=True, env=env)
    assert done.stdout.split() == ["superpoint-superglue"]


@pytest.mark.slow
def test_json_on_every_writing_command(drives, models, tmp_path, capsys):
    for name, args in writing_commands(drives, models, tmp_path / "x").items():
        out = tmp_path / name
        args = [a if a != str(tmp_path / "x") else str(out) for a in args]
        capsys.readouterr()
        assert main([*args, "--json"]) == 0, name
        captured = capsys.readouterr()
        result = json.loads(captured.out)  # stdout is exactly one JSON object
        assert result["command"] == name and result["written"], name
        assert all(Path(p).exists() for p in result["written"]), name
        assert captured.err.strip(), name  # the human summary stays on stderr
    assert json.loads(_json(capsys, ["export", str(drives.annotated), "-o", str(tmp_path / "e2"),
                                     "--list-name", "x"]))["rows"] > 0


def _json(capsys, args):
    capsys.readouterr()
    assert main([*args, "--json"]) == 0
    return capsys.readouterr().out


@pytest.mark.slow
def test_quiet_prints_nothing_and_verbose_prints_more(drives, tmp_path, capsys):
    lines = {}
    for flag in ("-q", None, "-v"):
        capsys.readouterr()
        drive = tmp_path / f"{flag}-in.mcap"  # a file this process has not checked yet
        drive.write_bytes(drives.a.read_bytes())
        args = ["submap", str(drive), "-o", str(tmp_path / f"{flag}.mcap"), "--every", "5"]
        assert main(args + ([flag] if flag else [])) == 0
        lines[flag] = capsys.readouterr().err.strip().splitlines()
    assert lines["-q"] == []
    assert len(lines[None]) == 1 and lines[None][0].startswith("wrote ")
    assert len(lines["-v"]) > 1 and any("CRCs verified" in line for line in lines["-v"])


@pytest.mark.slow
def test_verbose_adds_details_on_every_writing_command(drives, models, tmp_path, capsys):
    for name, args in writing_commands(drives, models, tmp_path / "x").items():
        if name in ("demo", "reproduce-ee5346"):  # the slow ones; their -v lines come from the same Ui.detail
            continue
        counts = []
        for flag in ([], ["-v"]):
            out = tmp_path / f"{name}{len(flag)}"
            capsys.readouterr()
            assert main([a if a != str(tmp_path / "x") else str(out) for a in args] + flag) == 0, name
            counts.append(len(capsys.readouterr().err.strip().splitlines()))
        assert counts[1] > counts[0] >= 1, (name, counts)


def test_off_a_terminal_progress_is_plain_lines_and_nothing_wraps(drives, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("VPR_MCAP_PROGRESS_SECONDS", "1e-9")  # a line per step (0 is refused: issue 29)
    out = tmp_path / ("a-long-output-name-so-that-the-summary-line-is-well-beyond-eighty-columns" * 2 + ".mcap")
    capsys.readouterr()
    assert main(["convert", str(drives.src_a), "-o", str(out)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    progress = [line for line in err if line.startswith("convert: ")]
    assert len(progress) >= 2 and progress[-1].startswith("convert: ") and "(100 %)" in progress[-1]
    done = [int(line.split()[1].split("/")[0]) for line in progress]
    assert done == sorted(done) and "\x1b" not in "".join(err)  # no escape codes in a log
    assert err[-1] == f"wrote {out}: " + err[-1].split(": ", 1)[1] and len(err[-1]) > 160  # one line


def test_plain_progress_says_the_time_a_step_has_left_at_its_rate_so_far(monkeypatch):
    """The demo's progress lines gave no idea of how long a step would take; now each says its time left."""
    from vpr_mcap import cli_support

    now = [100.0]
    monkeypatch.setattr(cli_support.time, "monotonic", lambda: now[0])
    said: list[str] = []
    progress = cli_support._PlainProgress(said.append, "demo", 0.0)
    for t, done in ((105.0, 0), (115.0, 10), (125.0, 20), (130.0, 50)):
        now[0] = t
        progress("annotate day", done, 50)
    assert said == ["demo annotate day: 0/50 (0 %), 5 s",  # nothing done yet: no rate, no guess
                    "demo annotate day: 10/50 (20 %), 15 s, about 40 s left",  # 10 in 10 s since the step began
                    "demo annotate day: 20/50 (40 %), 25 s, about 30 s left",
                    "demo annotate day: 50/50 (100 %), 30 s"]
    assert cli_support.time_left(600.0, 1, 4) == ", about 30 min left"
    assert cli_support.time_left(1.0, 3, None) == ""


# ---------------------------------------------------------------- outputs: one policy, checked before any work


def test_existing_outputs_are_refused_without_overwrite(drives, models, tmp_path, capsys):
    for name, args in writing_commands(drives, models, tmp_path / "x").items():
        out = tmp_path / (name + (".json" if name == "train" else ""))  # train -o x.json: one model file
        out.mkdir() if name in FOLDER_OUTPUTS else out.write_bytes(b"keep me")
        if name in FOLDER_OUTPUTS:
            (out / "keep.txt").write_text("keep me")
        if name == "synth":  # synth's output is the traversal folder inside -o
            args = [a if a != str(tmp_path / "x") else str(tmp_path) for a in args]
            assert main(args) == 0
            capsys.readouterr()
        else:
            args = [a if a != str(tmp_path / "x") else str(out) for a in args]
        t0 = time.perf_counter()
        assert main(args) == 2, name
        one_error_line(capsys, "already exists", "--overwrite")
        assert time.perf_counter() - t0 < 5, f"{name} refused only after working"
        if name in FOLDER_OUTPUTS and name != "synth":
            assert [p.name for p in out.iterdir()] == ["keep.txt"]
        elif name != "synth":
            assert out.read_bytes() == b"keep me"
    convert = writing_commands(drives, models, tmp_path / "convert")["convert"]
    assert main([*convert, "--overwrite", "-q"]) == 0 and (tmp_path / "convert").read_bytes() != b"keep me"


@pytest.mark.parametrize("where", ["existing folder", "under a file"])
def test_unwritable_outputs_are_refused_before_any_work(drives, models, tmp_path, capsys, where):
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    for name, args in writing_commands(drives, models, tmp_path / "x").items():
        if where == "under a file":
            target = tmp_path / "file" / "sub" / "out"
        else:
            target = tmp_path / ("file" if name in FOLDER_OUTPUTS else "folder")
        if name == "train":  # train writes a folder of models unless -o ends in .json
            target = target / "m.json" if where == "under a file" else tmp_path / "file"
        args = [a if a != str(tmp_path / "x") else str(target) for a in args]
        t0 = time.perf_counter()
        assert main(args) == 2, name
        one_error_line(capsys, str(target.parent if where == "under a file" else target))
        assert time.perf_counter() - t0 < 5, f"{name} refused only after working"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "folder"]  # nothing else was written


# ---------------------------------------------------------------- options checked up front


@pytest.mark.parametrize("args, words", [
    (["--max-pairs", "-1"], "--max-pairs"),
    (["--max-pairs", "0"], "--max-pairs"),
    (["--max-side", "0"], "--max-side"),
    (["--matcher", "foo"], "sift"),
    (["--positive-radius", "30"], "radius"),
])
def test_bad_annotate_options_are_refused_before_any_work(drives, tmp_path, capsys, args, words):
    cache = tmp_path / "cache"
    args = [*drives.annotate_args(drives.a, drives.b, tmp_path / "o.vpr.mcap"), *args]
    args[args.index("--cache-dir") + 1] = str(cache)
    assert main(args) == 2
    one_error_line(capsys, words)
    assert not cache.exists() and not (tmp_path / "o.vpr.mcap").exists()  # no frame was extracted


@pytest.mark.parametrize("args, words", [
    (["--C", "0"], "--C"), (["--C", "-1"], "--C"), (["--features", ""], "--features"),
    (["--features", " , "], "--features"), (["--pair-lists", ""], "--pair-lists"),
])
def test_bad_train_options_are_one_line(drives, tmp_path, capsys, args, words):
    assert main(["train", str(drives.parquet), "-o", str(tmp_path / "m.json"), "--method", "sift+icp", *args]) == 2
    one_error_line(capsys, words)
    assert not (tmp_path / "m.json").exists()


def test_pair_list_name_and_filter_have_two_names(drives, models, tmp_path, capsys):
    import pyarrow.parquet as pq

    out = tmp_path / "named.parquet"
    assert main(["export", str(drives.annotated), "-o", str(out), "--list-name", "street", "-q"]) == 0
    assert set(pq.read_table(out).column("pair_list").to_pylist()) == {"street"}
    assert main(["train", str(out), "-o", str(tmp_path / "m.json"), "--method", "sift+icp", "--pair-lists", "street",
                 "-q"]) == 0
    assert main(["train", str(out), "-o", str(tmp_path / "n.json"), "--method", "sift+icp",
                 "--pair-lists", "nope"]) == 2
    one_error_line(capsys, "nope")
    for cmd in (["export", str(drives.annotated), "-o", str(tmp_path / "x.parquet")],
                ["train", str(out), "-o", str(tmp_path / "y.json")]):
        assert main([*cmd, "--pair-list", "street"]) == 2
        one_error_line(capsys, "--pair-list")


def test_submap_refuses_drives_without_its_topics(drives, tmp_path, capsys):
    for missing, says in (("/ins/pose", "no pose: no pose topic"),
                          ("/stereo/centre/image", "no topic for the image role")):
        drive = tmp_path / f"without{missing.replace('/', '_')}.mcap"
        topics = [t for t in ("/tf_static", "/ins/pose", "/lms_front/points", "/stereo/centre/camera_info",
                              "/stereo/centre/image") if t != missing]
        with McapWriter(drive) as writer:
            copy_messages(drives.a, writer, topics=topics)
        out = tmp_path / "out.mcap"
        assert main(["submap", str(drive), "-o", str(out)]) == 2
        one_error_line(capsys, drive.name, says)
        assert not out.exists()


# ---------------------------------------------------------------- exit codes: 0, 2, 130 (and 143, 129), 1


def _as_in_a_terminal() -> None:
    """The child's SIGINT and SIGHUP as a terminal gives them: a suite started in the background (``cmd &`` in a
    script) inherits SIGINT ignored, and Python then installs no KeyboardInterrupt handler, rightly (nohup's way)."""
    for sig in (signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)


def _run_until_partial(args, target: Path, sig) -> subprocess.CompletedProcess:
    """Start the real CLI, wait for its partial output file, send ``sig``, collect the result."""
    env = {**os.environ, "VPR_MCAP_PROGRESS_SECONDS": "3600"}
    p = subprocess.Popen([CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                         preexec_fn=_as_in_a_terminal)
    deadline = time.monotonic() + 120
    while not list(target.parent.glob(f".{target.name}.*.partial*")):
        assert p.poll() is None and time.monotonic() < deadline, p.communicate()
        time.sleep(0.01)
    p.send_signal(sig)
    out, err = p.communicate(timeout=120)
    return subprocess.CompletedProcess(args, p.returncode, out, err)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_signals_stop_with_their_status_one_line_and_no_files(drives, tmp_path, sig, code):
    target = tmp_path / "out.mcap"
    done = _run_until_partial(["convert", str(drives.src_a), "-o", str(target), "--workers", "1"], target, sig)
    assert done.returncode == code, done.stderr
    assert done.stderr.strip().splitlines() == [
        f"error: interrupted by {sig.name}; the output being written was removed"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_ctrl_c_during_annotate(drives, tmp_path):
    target = tmp_path / "out.vpr.mcap"
    args = drives.annotate_args(drives.a, drives.b, target)
    args[args.index("--cache-dir") + 1] = str(tmp_path / "cache")  # cold: it has work to do
    done = _run_until_partial(args, target, signal.SIGINT)
    # what the run chose (said before its work: the method; a converted drive's topics are its own, not said),
    # then the one error line
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 130 and lines[:-1] == ["matcher: sift", lines[1]] and lines[1].startswith("detector: ")
    assert lines[-1] == "error: interrupted by SIGINT; the output being written was removed"
    assert not list(tmp_path.glob("*.vpr.mcap")) and not list(tmp_path.glob(".*.partial"))


def test_a_bug_is_a_traceback_and_status_1(drives):
    code = ("import sys, vpr_mcap.io.info as info, vpr_mcap.cli as cli\n"
            "def broken(path): raise RuntimeError('a bug')\n"
            "info.describe = broken\n"
            "sys.argv = ['vpr-mcap', 'info', sys.argv[1]]\n"
            "cli.run()\n")
    done = subprocess.run([sys.executable, "-c", code, str(drives.a)], capture_output=True, text=True)
    assert done.returncode == 1 and "Traceback" in done.stderr and "RuntimeError: a bug" in done.stderr


def test_bad_input_is_status_2_and_success_0(drives, tmp_path, capsys):
    assert main(["info", str(drives.a)]) == 0
    assert main(["info", str(tmp_path / "missing.mcap")]) == 2
    one_error_line(capsys, "missing.mcap", "no such MCAP file")
    assert main(["info", str(drives.a), "--no-such-option"]) == 2
    one_error_line(capsys, "--no-such-option")
    assert sum(1 for _ in iter_messages(drives.a)) > 0  # (the drive itself is untouched)


def test_the_command_line_starts_without_importing_torch():
    """`vpr-mcap --help`, `info`, `convert` must not wait seconds for torch (the matchers import it lazily)."""
    code = "import sys, vpr_mcap.cli; print(sorted(m for m in ('torch', 'cv2') if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_info_and_plugins_print_tables_and_json_only_with_json(drives, capsys):
    """Their --json is the common option (it was their own, always on: every `info` printed JSON)."""
    assert main(["info", str(drives.a)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{drives.a}: ") and "/ins/pose" in out and not out.lstrip().startswith("{")
    assert main(["info", str(drives.a), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["path"] == str(drives.a)
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    assert "methods (--matcher NAME):" in out and not out.lstrip().startswith("{")
    assert main(["plugins", "--json"]) == 0
    assert "sift" in json.loads(capsys.readouterr().out)["methods"]
