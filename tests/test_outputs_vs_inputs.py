"""Issue 18 class 1: no command writes over its own input. Every command, every kind of input (drives, pair
lists, models, configurations, manifests, feature tables, data folders, mirrors) and every way an output can
name an input (the same path, ``..``, a symlink, a hard link, a file inside an input folder, a folder holding
an input) is refused before any work: exit 2, one line naming both paths, every byte of the folder as before."""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest

from tests.shared_data import EE5346
from tests.tiny_drives import drives, model  # noqa: F401 (fixtures)
from vpr_mcap.cli import main
from vpr_mcap.errors import InputError
from vpr_mcap.io.outputs import check_output, overlap


def snapshot(root: Path) -> dict[str, str]:
    """Every file (its SHA-256), link (its target) and folder under ``root``."""
    found = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            path = Path(folder) / name
            rel = str(path.relative_to(root))
            if path.is_symlink():
                found[rel] = "-> " + os.readlink(path)
            elif path.is_dir():
                found[rel] = "folder"
            else:
                found[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
    return found


@pytest.fixture
def work(drives, model, tmp_path):
    """A folder holding copies of every kind of input: drives, annotated file, features, model, pair list,
    config, the RobotCar source folder, the EE5346 data folder."""
    shutil.copy(drives.a, tmp_path / "a.mcap")
    shutil.copy(drives.b, tmp_path / "b.mcap")
    shutil.copy(drives.annotated, tmp_path / "a.vpr.mcap")
    shutil.copy(drives.parquet, tmp_path / "f.parquet")
    (tmp_path / "models").mkdir()
    shutil.copy(model, tmp_path / "models" / "m.json")
    shutil.copytree(drives.src_a, tmp_path / "src")
    (tmp_path / "pairs.csv").write_text("query_timestamp,reference_timestamp,label\n1,2,1\n")
    (tmp_path / "c.toml").write_text("[pairs]\nseed = 1\n")
    if EE5346.is_dir():
        shutil.copytree(EE5346, tmp_path / "ee5346")
    return tmp_path


def annotate(w: Path, out: str, *extra: str) -> list[str]:
    return ["annotate", str(w / "a.mcap"), "--reference", str(w / "b.mcap"), "-o", out, "--matcher", "sift",
            "--cache-dir", str(w / "cache"), *extra]


# (what the output is, command line given the work folder; each the output named as an input another way)
CASES = {
    "export onto its input": lambda w: ["export", str(w / "a.vpr.mcap"), "-o", str(w / "a.vpr.mcap")],
    "view onto its input": lambda w: ["view", str(w / "a.vpr.mcap"), "-o", str(w / "a.vpr.mcap")],
    "convert into its source folder (a file there)": lambda w: ["convert", str(w / "src"), "-o",
                                                                 str(w / "src" / "stereo.timestamps")],
    "convert into its source folder (a new file)": lambda w: ["convert", str(w / "src"),
                                                              "-o", str(w / "src" / "x.mcap")],
    "submap onto a symlink to its drive": lambda w: ["submap", str(w / "a.mcap"), "-o", str(w / "link.mcap")],
    "annotate onto a hard link of its reference": lambda w: annotate(w, str(w / "hard.mcap")),
    "annotate onto its pair list through ..": lambda w: annotate(w, str(w / "models" / ".." / "pairs.csv"),
                                                                "--pairs", str(w / "pairs.csv")),
    "annotate onto its model": lambda w: annotate(w, str(w / "models" / "m.json"),
                                                  "--model", str(w / "models" / "m.json")),
    "annotate onto its config": lambda w: annotate(w, str(w / "c.toml"), "--config", str(w / "c.toml")),
    "annotate into the folder of its --config-from": lambda w: annotate(w, str(w / "a.vpr.mcap"), "--config-from",
                                                                       str(w / "a.vpr.mcap")),
    "train onto its features": lambda w: ["train", str(w / "f.parquet"), "-o", str(w / "f.parquet")],
    "train into a folder holding its features": lambda w: ["train", str(w / "f.parquet"), "-o", str(w)],
    "evaluate onto its model folder": lambda w: ["evaluate", str(w / "f.parquet"), "--model", str(w / "models"),
                                                 "-o", str(w / "models")],
    "evaluate into a folder holding its model": lambda w: ["evaluate", str(w / "f.parquet"), "--model",
                                                           str(w / "models" / "m.json"), "-o", str(w / "models")],
    "evaluate into a symlink to its model folder": lambda w: ["evaluate", str(w / "f.parquet"), "--model",
                                                              str(w / "models"), "-o", str(w / "link")],
}
EE5346_CASES = {
    "import-ee5346 into its data folder": lambda w: ["import-ee5346", str(w / "ee5346"), "-o",
                                                     str(w / "ee5346" / "pairs" / "x.parquet")],
    "reproduce-ee5346 onto its data folder": lambda w: ["reproduce-ee5346", str(w / "ee5346"), "-o", str(w / "ee5346")],
    "reproduce-ee5346 into a folder holding its data": lambda w: ["reproduce-ee5346", str(w / "ee5346"), "-o", str(w)],
    "download-ee5346 into its file:// mirror": lambda w: ["download-ee5346", "--mirror", f"file://{w / 'ee5346'}",
                                                          "-o", str(w / "ee5346")],
}


def _links(w: Path, case: str) -> None:
    if "symlink to its drive" in case:
        (w / "link.mcap").symlink_to(w / "a.mcap")
    if "symlink to its model" in case:
        (w / "link").symlink_to(w / "models")
    if "hard link" in case:
        os.link(w / "b.mcap", w / "hard.mcap")


@pytest.mark.parametrize("case", [*CASES, *EE5346_CASES])
def test_an_output_that_is_an_input_is_refused_before_any_work(work, case, capsys):
    if case in EE5346_CASES and not EE5346.is_dir():
        pytest.skip("EE5346 data not present")
    _links(work, case)
    args = (CASES | EE5346_CASES)[case](work)
    before = snapshot(work)
    capsys.readouterr()
    code = main([*args, *([] if args[0] == "download-ee5346" else ["--overwrite"])])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, (case, err)
    assert len(err) == 1 and err[0].startswith("error: "), err
    output = args[args.index("-o") + 1]
    assert output in err[0] and "input" in err[0], err[0]
    given = [a.removeprefix("file://") for a in args[1:] if a.startswith((str(work), "file://")) and a != output or
             a == output and args.count(a) > 1]
    assert any(f"input {g}" in err[0] or f"input folder {g}" in err[0] for g in given), (given, err[0])
    assert snapshot(work) == before  # every input byte-identical, nothing added, not even a folder


def test_batch_refuses_a_row_output_that_is_the_manifest_the_model_or_another_rows_input(work, capsys):
    rows = {"the manifest": "jobs.csv", "the model": "models/m.json", "the config": "c.toml",
            "a pair list": "pairs.csv", "a drive through ..": "models/../b.mcap"}
    for what, output in rows.items():
        (work / "jobs.csv").write_text(f"query,reference,pairs,output\na.mcap,b.mcap,pairs.csv,{output}\n")
        before = snapshot(work)
        capsys.readouterr()
        code = main(["batch", str(work / "jobs.csv"), "--model", str(work / "models" / "m.json"),
                     "--config", str(work / "c.toml"),
                     "--matcher", "sift", "--cache-dir", str(work / "cache"), "--overwrite"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and "jobs.csv:2" in err[0] and "input" in err[0], (what, err)
        assert snapshot(work) == before, what


def test_the_check_sees_through_links_and_dot_dot_and_leaves_outputs_alone(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "a.bin").write_bytes(b"a")
    (tmp_path / "other").mkdir()
    os.link(tmp_path / "in" / "a.bin", tmp_path / "other" / "hard.bin")
    (tmp_path / "ln").symlink_to(tmp_path / "in")
    src = tmp_path / "in" / "a.bin"
    assert (overlap(tmp_path / "other" / "hard.bin", [src])
            == f"would overwrite the input {src} (the same file: a link to it)")
    assert overlap(tmp_path / "ln" / "a.bin", [src]) == f"would overwrite the input {src}"
    assert overlap(tmp_path / "other" / ".." / "in" / "new.bin", [tmp_path / "in"]) == \
        f"lies inside the input folder {tmp_path / 'in'}"
    assert overlap(tmp_path / "ln" / "deep" / "new.bin", [tmp_path / "in"]) is not None  # through the link
    assert overlap(tmp_path, [src], folder=True) == f"is a folder that holds the input {src}"
    assert overlap(tmp_path / "other" / "out.bin", [src, None, tmp_path / "missing"]) is None
    assert overlap(tmp_path / "other", [src], folder=True) is None
    with pytest.raises(InputError, match="output would overwrite the input"):
        check_output(tmp_path / "other" / "hard.bin", inputs=[src])
