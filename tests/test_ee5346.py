"""EE5346 importer: the numpy-only unpickler, row counts and values against the published arrays."""

import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from shared_data import EE5346
from vpr_mcap.cli import main
from vpr_mcap.errors import InputError
from vpr_mcap.importers.ee5346 import import_ee5346, load_npy_restricted
from vpr_mcap.learn.schema import column_as_float, read_table
from vpr_mcap.learn.train import select_rows

DATA = EE5346
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason="EE5346 data not present")


def _write_object_npy(path: Path, payload: bytes) -> None:
    """A .npy file whose header says 'object array', followed by ``payload`` as the pickle."""
    with path.open("wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "|O", "fortran_order": False, "shape": ()})
        f.write(payload)


class _RunsCode:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def test_published_file_loads_and_equals_numpy(tmp_path):
    path = DATA / "published_features" / "dbNight_easy.npy"
    ours = load_npy_restricted(path)
    trusted = np.load(path, allow_pickle=True).item()  # the shared copy is known to be safe
    assert sorted(ours) == sorted(trusted)
    for key in trusted:
        assert ours[key].dtype == trusted[key].dtype and np.array_equal(ours[key], trusted[key])


def test_pickle_that_runs_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.npy"
    _write_object_npy(evil, pickle.dumps(_RunsCode(marker), protocol=2))
    with pytest.raises(InputError, match=r"refused to load posix\.system|refused to load os\.system"):
        load_npy_restricted(evil)
    # also hidden inside an otherwise legitimate dict of arrays
    nested = tmp_path / "nested.npy"
    _write_object_npy(nested, pickle.dumps(np.array({"pp": np.arange(3), "x": _RunsCode(marker)}), protocol=2))
    with pytest.raises(InputError, match="only numpy arrays are allowed"):
        load_npy_restricted(nested)
    # and through the importer's CLI, in the real folder layout
    (tmp_path / "pairs").mkdir()
    (tmp_path / "published_features").mkdir()
    (tmp_path / "pairs" / "robotcar_qAutumn_dbNight_easy_final.txt").write_text(
        "Autumn_mini_query/1418133846479457.jpg, Night_mini_ref/1418756841156480.jpg, 1\n")
    evil.rename(tmp_path / "published_features" / "dbNight_easy.npy")
    assert main(["import-ee5346", str(tmp_path), "-o", str(tmp_path / "x.parquet")]) == 2
    assert not (tmp_path / "x.parquet").exists()
    assert not marker.exists()


def test_importer_rows_and_values(tmp_path):
    out = tmp_path / "published.parquet"
    assert main(["import-ee5346", str(DATA), "-o", str(out)]) == 0
    table = read_table(out)
    raw = np.load(DATA / "published_features" / "dbSunCloud_diff.npy", allow_pickle=True).item()
    for name in ("Night-easy", "Night-diff", "SunCloud-easy", "SunCloud-diff"):
        for method in ("sift", "orb", "pp", "pp+icp", "pp+icp+yolo", "pp+icp+yolo+ransac"):
            rows = select_rows(table, method, [name])
            assert rows.num_rows == 400 and int(column_as_float(rows, "label").sum()) == 200
    val = select_rows(table, "pp", ["Night-val"])
    assert val.num_rows == 1600 and set(val.column("label").to_pylist()) == {-1}
    rows = select_rows(table, "pp+icp+yolo+ransac", ["SunCloud-diff"])
    published = raw["pp+icp+yolo+geo"]
    assert np.array_equal(column_as_float(rows, "n_matches"), published[0])
    # rows 2 and 3 exactly as published, sentinels included, for the paper protocol ...
    assert np.array_equal(column_as_float(rows, "published_sum_euler"), published[1])
    assert np.array_equal(column_as_float(rows, "published_norm_t"), published[2])
    # ... and in the meaningful columns a sentinel is null, with icp_status saying ICP failed
    sentinel = np.isin(np.round(published, 4), np.round([100 * np.sqrt(3), -3.0, 540.0], 4))
    for row, name in ((1, "sum_euler_deg"), (2, "norm_t_m")):
        values = column_as_float(rows, name)
        assert np.array_equal(np.isnan(values), sentinel[row])
        assert np.array_equal(values[~sentinel[row]], published[row][~sentinel[row]])
    failed = sentinel[1] | sentinel[2]
    assert (sentinel[1].sum(), sentinel[2].sum(), failed.sum()) == (89, 11, 100)  # counted in docs/results.md
    assert rows.column("icp_status").to_pylist() == ["failed" if f else "ok" for f in failed]
    assert rows.column("icp_ok").to_pylist() == list(~failed)
    assert np.array_equal(column_as_float(rows, "n_matches_raw"), raw["pp"])
    assert np.array_equal(column_as_float(select_rows(table, "orb", ["SunCloud-diff"]), "n_matches"), raw["orb"])
    first = rows.slice(0, 1).to_pylist()[0]
    line = (DATA / "pairs" / "robotcar_qAutumn_dbSunCloud_diff_final.txt").read_text().splitlines()[0]
    q_us = int(line.split(",")[0].split("/")[1].split(".")[0])
    assert first["query_timestamp"] == q_us * 1000
    assert (first["query_drive"], first["reference_drive"]) == ("2014-12-09-13-21-02", "2014-11-18-13-20-12")


def test_missing_folder_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="no 'pairs/' folder"):
        import_ee5346(tmp_path)


COUNTS = DATA / "external_counts"
CRAYON = ("crayon:sift", "crayon:orb", "crayon:aspanformer", "crayon:aspanformer-removeego",
          "crayon:aspanformer-removeego-bgmask")


def test_published_counts_are_methods_on_the_same_pairs(tmp_path):
    """external_counts/ as the source 'crayon': its numbers, on the pairs of the same lines, scored as published."""
    from vpr_mcap.learn.metrics import score

    table = import_ee5346(DATA)
    for name in ("Night-easy", "Night-diff", "SunCloud-easy", "SunCloud-diff"):
        pp = select_rows(table, "pp", [name])
        for method in CRAYON:
            rows = select_rows(table, method, [name])
            assert rows.num_rows == 400
            for column in ("pair_index", "query_timestamp", "reference_timestamp", "label"):
                assert rows.column(column).to_pylist() == pp.column(column).to_pylist()
    assert select_rows(table, "crayon:sift", ["Night-val"]).num_rows == 0  # the source scored no val list
    rows = select_rows(table, "crayon:aspanformer-removeego-bgmask", ["SunCloud-diff"])
    published = np.loadtxt(COUNTS / "Aspanformer_RemoveEgo_BgMask" /
                           "match_points_cnt_robotcar_qAutumn_dbSunCloud_diff_final.txt")
    assert np.array_equal(column_as_float(rows, "n_matches"), published)
    assert set(rows.column("matcher").to_pylist()) == {"aspanformer"}
    s = score(column_as_float(rows, "label"), column_as_float(rows, "n_matches"))
    assert (round(100 * s.ap, 1), round(100 * s.r_at_100p, 1)) == (99.1, 73.0)  # the README's table
    assert import_ee5346(DATA, scores={}).num_rows == table.num_rows - 5 * 4 * 400  # no sources: the paper's alone


def _layout(tmp_path: Path) -> Path:
    """A two-pair EE5346 folder (one list) built from the shared one's first lines."""
    root = tmp_path / "ee"
    (root / "pairs").mkdir(parents=True)
    (root / "published_features").mkdir()
    name = "robotcar_qAutumn_dbNight_easy_final.txt"
    lines = (DATA / "pairs" / name).read_text().splitlines()[:2]
    (root / "pairs" / name).write_text("\n".join(lines) + "\n")
    full = np.load(DATA / "published_features" / "dbNight_easy.npy", allow_pickle=True).item()
    small = {k: v[..., :2] for k, v in full.items()}
    np.save(root / "published_features" / "dbNight_easy.npy", np.array(small, dtype=object), allow_pickle=True)
    return root


def test_any_score_source_by_name_floats_as_scores_and_bad_files_refused(tmp_path):
    root = _layout(tmp_path)
    netvlad = tmp_path / "netvlad" / "cosine"
    netvlad.mkdir(parents=True)
    (netvlad / "sim_robotcar_qAutumn_dbNight_easy_final.txt").write_text("0.93\n0.125\n")
    out = tmp_path / "t.parquet"
    assert main(["import-ee5346", str(root), "-o", str(out), "--scores", f"lab={netvlad.parent}"]) == 0
    rows = select_rows(read_table(out), "lab:cosine")
    assert column_as_float(rows, "pair_score").tolist() == [0.93, 0.125]  # not counts: a score, n_matches null
    assert rows.column("n_matches").null_count == 2 and rows.column("pair_index").to_pylist() == [0, 1]
    for content, message in (("0.5\n", "1 scores for a pair list of 2 pairs"),
                             ("0.5\nnan\n", r"final.txt:2: score .nan. is not a finite"),
                             ("0.5\nabc\n", "expected one number per line")):
        (netvlad / "sim_robotcar_qAutumn_dbNight_easy_final.txt").write_text(content)
        with pytest.raises(InputError, match=message):
            import_ee5346(root, scores={"lab": netvlad.parent})
    (netvlad / "sim_robotcar_qAutumn_dbNight_easy_final.txt").rename(netvlad / "sim_other_list.txt")
    with pytest.raises(InputError, match="names no pair list"):
        import_ee5346(root, scores={"lab": netvlad.parent})
    bad = tmp_path / "bad.parquet"
    assert main(["import-ee5346", str(root), "-o", str(bad), "--scores", "nofolder"]) == 2
    assert not bad.exists()
