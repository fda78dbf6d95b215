"""``vpr-mcap batch`` (issue 11 §4): one annotated MCAP per manifest row, the same bytes as ``annotate`` of
that row; a rerun skips finished outputs and reuses the frame cache; stale outputs are refused; a bad row
leaves nothing and the others are written. Real drives (the tiny synthetic pair), real SIFT, the CLI."""

from __future__ import annotations

import json

import pytest

from tests.tiny_drives import tiny_drives
from vpr_mcap.cli import main

EPOCH = "1700000000"
OPTIONS = ["--matcher", "sift", "--positive-radius", "3", "--negative-radius", "10"]


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    return tiny_drives(tmp_path_factory)


def _batch(capsys, manifest, cache, *extra) -> tuple[int, dict | None, list[str]]:
    capsys.readouterr()
    code = main(["batch", str(manifest), *OPTIONS, "--cache-dir", str(cache), "--json", *extra])
    captured = capsys.readouterr()
    return code, json.loads(captured.out) if captured.out.strip() else None, captured.err.strip().splitlines()


@pytest.mark.slow
def test_batch_writes_each_row_as_annotate_would_skips_finished_and_refuses_stale(drives, tmp_path, capsys,
                                                                                  monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", EPOCH)
    cache = tmp_path / "cache"
    manifest = tmp_path / "jobs.csv"
    manifest.write_text(f"# two directions of one street\nquery,reference,pairs,output\n"
                        f"{drives.a},{drives.b},,out/ab.vpr.mcap\n\n{drives.b},{drives.a},,out/ba.vpr.mcap\n")
    ab, ba = tmp_path / "out" / "ab.vpr.mcap", tmp_path / "out" / "ba.vpr.mcap"
    code, result, _ = _batch(capsys, manifest, cache)
    assert code == 0 and result["written"] == [str(ab), str(ba)] and result["skipped"] == []
    for query, reference, out in ((drives.a, drives.b, ab), (drives.b, drives.a, ba)):
        alone = tmp_path / f"alone-{out.name}"
        assert main(["annotate", str(query), "--reference", str(reference), "-o", str(alone), *OPTIONS,
                     "--cache-dir", str(cache), "-q"]) == 0
        assert out.read_bytes() == alone.read_bytes()
    stamps = {p: p.stat().st_mtime_ns for p in (ab, ba)}

    code, result, _ = _batch(capsys, manifest, cache)  # finished: nothing to do
    assert code == 0 and result["written"] == [] and result["skipped"] == [str(ab), str(ba)]
    assert {p: p.stat().st_mtime_ns for p in (ab, ba)} == stamps

    ab.unlink()  # a row to redo: its frames come from the cache
    code, result, _ = _batch(capsys, manifest, cache)
    assert code == 0 and result["written"] == [str(ab)] and result["rows"][0]["extractions"] == 0
    assert ab.read_bytes() == (tmp_path / "alone-ab.vpr.mcap").read_bytes()

    before = {p: p.read_bytes() for p in (ab, ba)}
    code, result, err = _batch(capsys, manifest, cache, "--max-pairs", "2")  # other settings: stale outputs
    assert code == 2 and result is None and len(err) == 1
    assert err[0].startswith("error: ") and "--overwrite" in err[0] and "out/" in err[0]
    assert {p: p.read_bytes() for p in (ab, ba)} == before
    code, result, _ = _batch(capsys, manifest, cache, "--max-pairs", "2", "--overwrite")
    assert code == 0 and result["written"] == [str(ab), str(ba)]
    assert all(row["n_pairs"] == 2 for row in result["rows"])


@pytest.mark.parametrize("case, words", [
    ("empty", ["manifest is empty"]),
    ("columns", ["jobs.csv:1", "expected the columns"]),
    ("missing", ["jobs.csv:2", "nope.mcap", "no such MCAP file"]),
    ("twice", ["jobs.csv:3", "also the output of line 2"]),
    ("input", ["jobs.csv:2", "would overwrite the input"]),
])
def test_a_bad_manifest_is_one_line_exit_2_before_any_work(drives, tmp_path, capsys, case, words):
    text = {"empty": "# nothing\n",
            "columns": "query,output,model\nx,y,z\n",
            "missing": f"query,output\n{tmp_path / 'nope.mcap'},o.vpr.mcap\n",
            "twice": f"query,output\n{drives.a},o.vpr.mcap\n{drives.b},o.vpr.mcap\n",
            "input": f"query,reference,output\n{drives.a},{drives.b},{drives.b}\n"}[case]
    (tmp_path / "jobs.csv").write_text(text)
    code, _, err = _batch(capsys, tmp_path / "jobs.csv", tmp_path / "cache")
    assert code == 2 and len(err) == 1 and err[0].startswith("error: "), err
    assert all(w in err[0] for w in words), (words, err[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["jobs.csv"]  # no cache, no output


@pytest.mark.slow
def test_a_failing_row_leaves_no_output_and_the_other_rows_are_written(drives, tmp_path, capsys):
    bad_pairs = tmp_path / "bad.csv"
    bad_pairs.write_text("query_timestamp,reference_timestamp\n1,2\n")  # no image near these times
    manifest = tmp_path / "jobs.csv"
    manifest.write_text(f"query,reference,pairs,output\n{drives.a},{drives.b},{bad_pairs},bad.vpr.mcap\n"
                        f"{drives.a},{drives.b},,good.vpr.mcap\n")
    code, _, err = _batch(capsys, manifest, tmp_path / "cache")
    assert code == 2
    assert any(line.startswith(f"failed: {manifest}:2: {bad_pairs}") for line in err), err
    assert err[-1].startswith("error: ") and "1 of 2 rows failed (line 2)" in err[-1]
    assert (tmp_path / "good.vpr.mcap").is_file() and not (tmp_path / "bad.vpr.mcap").exists()
    assert not list(tmp_path.glob(".*partial"))
