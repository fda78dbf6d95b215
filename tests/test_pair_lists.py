"""Pair lists on real drives (issue 18 class 9, issue 19 item 5): a list in the wrong unit, with swapped columns,
a pair labelled both 1 and 0, a pair listed twice; through ``annotate`` and the manifests that share the CSV
reading. Each refusal is one line naming the file, the line, what was expected and what was seen."""

from __future__ import annotations

import pytest

from tests.test_bad_messages import annotate_args, digest, features, problems_record, the_error
from tests.tiny_drives import tiny_drives
from vpr_mcap.cli import main


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    return tiny_drives(tmp_path_factory)


@pytest.fixture(scope="module")
def listed(drives):
    """(query, reference) ns of the clean run's pairs, in pair-list order."""
    return [(f.query_timestamp, f.reference_timestamp) for f in sorted(features(drives.annotated),
                                                                       key=lambda f: f.pair_index)]


def refused(drives, tmp_path, capsys, text: str) -> str:
    pairs = tmp_path / "pairs.csv"
    pairs.write_text(text)
    before = digest(pairs, drives.a, drives.b)
    out = tmp_path / "a.vpr.mcap"
    capsys.readouterr()
    assert main(annotate_args(drives, drives.a, drives.b, out, "--pairs", str(pairs))) == 2
    line = the_error(capsys.readouterr().err)
    assert line.startswith(f"error: {pairs}:")
    assert not out.exists() and digest(pairs, drives.a, drives.b) == before
    return line


@pytest.mark.parametrize("unit, factor", [("microseconds", 1_000), ("milliseconds", 1_000_000),
                                          ("seconds", 1_000_000_000)])
def test_a_csv_list_in_another_unit_says_which_and_the_factor(drives, tmp_path, capsys, listed, unit, factor):
    (q, r), *_ = listed
    line = refused(drives, tmp_path, capsys, f"query_timestamp,reference_timestamp\n{q // factor},{r // factor}\n")
    assert f"pairs.csv:2: query timestamp {q // factor} ns is no image of a.mcap (nearest " in line
    assert line.endswith(f"; times {factor:,} it is one: the list's values look like {unit}, where nanoseconds are "
                         f"expected (multiply them by {factor:,})"), line


def test_an_ee5346_list_named_in_nanoseconds_says_so(drives, tmp_path, capsys, listed):
    (q, r), *_ = listed  # EE5346 names carry microseconds: nanosecond names are 1,000 times too large
    line = refused(drives, tmp_path, capsys, f"Autumn/{q}.jpg, Night/{r}.jpg, 1\n")
    assert line == (f"error: {tmp_path / 'pairs.csv'}:1: image name 'Autumn/{q}.jpg': {q} is too large for "
                    f"microseconds ({q * 1000} ns is beyond an int64 of nanoseconds); EE5346 names carry microseconds "
                    "(19 digits here, 16 in RobotCar's): are these nanoseconds? divide them by 1,000"), line


def test_swapped_columns_are_named(drives, tmp_path, capsys, listed):
    reference_only = next((q, r) for q, r in listed if r not in {x for x, _ in listed})
    line = refused(drives, tmp_path, capsys, "query_timestamp,reference_timestamp\n"
                                             f"{reference_only[1]},{reference_only[0]}\n")
    assert line.endswith("; it is an image of b.mcap: are the query and reference columns swapped?"), line


def test_a_pair_labelled_both_1_and_0_is_refused_naming_both_lines(drives, tmp_path, capsys, listed):
    (q, r), (q2, r2), *_ = listed
    line = refused(drives, tmp_path, capsys, "query_timestamp,reference_timestamp,label\n"
                                             f"{q},{r},1\n{q2},{r2},0\n{q + 200},{r},0\n")
    assert line == (f"error: {tmp_path / 'pairs.csv'}:4: lines 2 and 4 list the same pair (query {q} ns, reference {r} "
                    "ns) with labels 1 and 0: one of them is wrong")


def test_a_pair_listed_twice_is_annotated_once_and_counted(drives, tmp_path, capsys, listed):
    (q, r), (q2, r2), *_ = listed
    pairs = tmp_path / "pairs.csv"
    pairs.write_text(f"query_timestamp,reference_timestamp,label\n{q},{r},\n{q2},{r2},0\n{q},{r},1\n")
    out = tmp_path / "a.vpr.mcap"
    capsys.readouterr()
    assert main(annotate_args(drives, drives.a, drives.b, out, "--pairs", str(pairs))) == 0
    err = capsys.readouterr().err.splitlines()
    assert f"warning: {pairs}: 1 line lists a pair listed before (line 4 repeats line 2); each pair is annotated once" \
        in err
    assert "1 pair dropped (1 listed twice (annotated once))" in err[-1]
    got = sorted(features(out), key=lambda f: f.pair_index)
    assert [(f.pair_index, f.query_timestamp, f.reference_timestamp, f.label) for f in got] == [
        (0, q, r, 1), (1, q2, r2, 0)]  # the first line's open label is the later line's
    record = problems_record(out)
    assert (record["pairs_dropped_indexes"] == [2]
            and record["pairs_dropped_why"] == {"listed twice (annotated once)": 1})


def test_manifests_share_the_csv_reading_and_its_messages(drives, tmp_path, capsys):
    manifest = tmp_path / "jobs.csv"
    manifest.write_text(f"query;reference;pairs;output\n{drives.a};{drives.b};;out.vpr.mcap\n")
    capsys.readouterr()
    assert main(["batch", str(manifest), "--matcher", "sift", "--cache-dir", str(tmp_path / "cache")]) == 2
    assert the_error(capsys.readouterr().err) == (
        f"error: {manifest}:1: the header's columns are separated by ';': expected commas "
        "('query,reference,pairs,output')")
    manifest.write_text(f"query,reference,pairs,output\n{drives.a} {drives.b},,out.vpr.mcap\n")
    assert main(["batch", str(manifest), "--matcher", "sift", "--cache-dir", str(tmp_path / "cache")]) == 2
    assert the_error(capsys.readouterr().err).endswith("(a missing comma?)")
    assert not (tmp_path / "out.vpr.mcap").exists()
