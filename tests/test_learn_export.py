"""Export: real annotated MCAP files with vpr.PairFeatures messages -> Parquet -> back, value for value."""

import math

import numpy as np
import pyarrow.parquet as pq
from mcap_protobuf.writer import Writer

from vpr_mcap.cli import main
from vpr_mcap.contract import TOPIC_PAIR_FEATURES
from vpr_mcap.messages import PairFeatures, Pose, StageFeatures

OLD_SENTINELS = (540.0, 173.20508075688772)  # what files annotated before NaN replaced the sentinels hold


def _pair(i: int, pair_index: int | None = None) -> PairFeatures:
    msg = PairFeatures(
        query_drive="2014-12-09-13-21-02", reference_drive="2014-12-16-18-44-24",
        query_timestamp=1_418_133_900_097_164_000 + i, reference_timestamp=1_418_756_902_148_236_000 + i,
        method="sift", n_keypoints_query=500 + i, n_keypoints_reference=600 + i,
        n_matches_raw=100 + i, n_matches_dynamic=80 + i, n_matches_ransac=40 + i, n_matches=30 + i,
        sum_euler_deg=1.5 * i, norm_t_m=0.25 * i, icp_ok=True, label=i % 2, score=math.nan,
        distance_m=math.nan if i == 0 else 2.0 * i, pair_index=i if pair_index is None else pair_index,
    )
    for stage, n in (("matches", 100 + i), ("dynamic", 80 + i), ("ransac", 40 + i)):
        ok = not (i == 2 and stage == "ransac") and not (i == 1 and stage == "dynamic")
        failed = (math.nan, math.nan) if i == 1 else OLD_SENTINELS  # today's NaN, and an older file's sentinels
        msg.stages.append(StageFeatures(
            stage=stage, n_matches=n, n_with_depth=n // 2, icp_ok=ok,
            icp_status="ok" if ok else ("degenerate" if i == 1 else "too_few_pairs"),
            sum_euler_deg=(10.0 * i + len(stage)) if ok else failed[0],
            norm_t_m=(0.5 * i + 0.01 * len(stage)) if ok else failed[1],
        ))
    return msg


def _write_annotated(path, pairs):
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.write_message("/ins/pose", Pose(), log_time=1, publish_time=1)  # another channel, ignored
        for i, msg in enumerate(pairs):
            writer.write_message(TOPIC_PAIR_FEATURES, msg, log_time=msg.query_timestamp, publish_time=10 + i)
        writer.finish()


def test_export_round_trip(tmp_path):
    night = tmp_path / "night.vpr.mcap"
    _write_annotated(night, [_pair(i) for i in range(3)])
    other = tmp_path / "other.vpr.mcap"
    _write_annotated(other, [_pair(7, pair_index=0)])
    out = tmp_path / "features.parquet"
    assert main(["export", str(night), str(other), "-o", str(out)]) == 0
    rows = pq.read_table(out).to_pylist()
    assert len(rows) == 4 * 4  # 4 pairs x {sift, sift+icp, sift+icp+yolo, sift+icp+yolo+ransac}
    by = {(r["pair_list"], r["pair_index"], r["method"]): r for r in rows}
    assert {r["pair_list"] for r in rows} == {"night", "other"}
    i = 2
    base = by[("night", i, "sift")]
    assert base["n_matches"] == 100 + i and base["sum_euler_deg"] is None and base["icp_ok"] is None
    assert base["query_timestamp"] == 1_418_133_900_097_164_000 + i and base["label"] == 0
    assert (base["n_matches_raw"], base["n_matches_dynamic"], base["n_matches_ransac"]) == (102, 82, 42)
    assert base["distance_m"] == 4.0 and by[("night", 0, "sift")]["distance_m"] is None
    yolo = by[("night", i, "sift+icp+yolo")]
    assert (yolo["n_matches"], yolo["sum_euler_deg"], yolo["norm_t_m"], yolo["icp_ok"], yolo["icp_status"]) == (
        82, 27.0, 1.07, True, "ok")
    # ICP failures: null pose features and the reason, whether the file holds NaN or the old sentinels
    ransac = by[("night", i, "sift+icp+yolo+ransac")]
    assert (ransac["icp_ok"], ransac["icp_status"], ransac["sum_euler_deg"], ransac["norm_t_m"]) == (
        False, "too_few_pairs", None, None)
    assert ransac["n_matches_ransac"] == 42 and ransac["n_matches"] == 42
    degenerate = by[("night", 1, "sift+icp+yolo")]
    assert (degenerate["icp_status"], degenerate["sum_euler_deg"], degenerate["norm_t_m"]) == ("degenerate", None, None)
    assert base["icp_status"] is None  # count-only variant: ICP does not apply
    assert all(r["score"] is None for r in rows)  # nothing was scored
    assert by[("other", 0, "sift+icp")]["n_matches"] == 107 and by[("other", 0, "sift")]["label"] == 1
    assert all(r["matcher"] == "sift" for r in rows)
    # the exported table trains: three features, both classes present
    assert main(["train", str(out), "-o", str(tmp_path / "m.json"), "--method", "sift+icp"]) == 0
    assert np.isfinite(json_coef(tmp_path / "m.json")).all()


def json_coef(path):
    import json

    return np.array(json.loads(path.read_text())["scorer"]["coef"])


def test_export_refuses_file_without_pair_features(tmp_path, capsys):
    empty = tmp_path / "drive.mcap"
    _write_annotated(empty, [])
    out = tmp_path / "f.parquet"
    assert main(["export", str(empty), "-o", str(out)]) == 2
    assert "no /vpr/pair_features messages" in capsys.readouterr().err and not out.exists()
    junk = tmp_path / "junk.vpr.mcap"
    junk.write_bytes(b"not an mcap file")
    assert main(["export", str(junk), "-o", str(out)]) == 2 and not out.exists()


def test_pair_index_follows_the_pair_list_not_log_time(tmp_path):
    # a list with its positives first: pair 0 has the latest query, so log-time order reverses the list
    pairs = [_pair(i, pair_index=3 - i) for i in range(4)]
    path = tmp_path / "list.vpr.mcap"
    _write_annotated(path, pairs)
    out = tmp_path / "f.parquet"
    assert main(["export", str(path), "-o", str(out)]) == 0
    rows = [r for r in pq.read_table(out).to_pylist() if r["method"] == "sift"]
    assert [r["pair_index"] for r in rows] == [0, 1, 2, 3]  # rows in pair-list order
    for r in rows:  # and each index names the pair that sits there in the list
        assert r["query_timestamp"] == pairs[3 - r["pair_index"]].query_timestamp


def test_export_writes_the_annotate_score_on_the_scored_variant(tmp_path):
    msg = _pair(3)
    msg.score, msg.scored_method = -0.75, "sift+icp+yolo"
    path = tmp_path / "scored.vpr.mcap"
    _write_annotated(path, [msg])
    out = tmp_path / "f.parquet"
    assert main(["export", str(path), "-o", str(out)]) == 0
    scores = {r["method"]: r["score"] for r in pq.read_table(out).to_pylist()}
    assert scores == {"sift": None, "sift+icp": None, "sift+icp+yolo": -0.75, "sift+icp+yolo+ransac": None}


def test_export_refuses_a_file_whose_pairs_have_no_distinct_index(tmp_path, capsys):
    old = tmp_path / "old.vpr.mcap"
    _write_annotated(old, [_pair(i, pair_index=0) for i in range(3)])  # as before pair_index existed: all 0
    out = tmp_path / "f.parquet"
    assert main(["export", str(old), "-o", str(out)]) == 2
    assert "old.vpr.mcap: pair_index 0 appears more than once" in capsys.readouterr().err and not out.exists()


def test_export_refuses_duplicate_inputs_and_duplicate_keys(tmp_path, capsys):
    a = tmp_path / "night.vpr.mcap"
    _write_annotated(a, [_pair(i) for i in range(3)])
    out = tmp_path / "f.parquet"
    # one file twice, by the same path and through another spelling of it
    for again in (str(a), str(tmp_path / "." / "night.vpr.mcap")):
        assert main(["export", str(a), again, "-o", str(out)]) == 2
        assert "given twice (same file as" in capsys.readouterr().err and not out.exists()
    # a byte-identical copy elsewhere
    (tmp_path / "copy").mkdir()
    copy = tmp_path / "copy" / "other.vpr.mcap"
    copy.write_bytes(a.read_bytes())
    assert main(["export", str(a), str(copy), "-o", str(out)]) == 2
    assert "given twice (same content as" in capsys.readouterr().err and not out.exists()
    # two different files with one name: same pair list, same pair indices
    (tmp_path / "b").mkdir()
    b = tmp_path / "b" / "night.vpr.mcap"
    _write_annotated(b, [_pair(i + 4, pair_index=i) for i in range(2)])
    assert main(["export", str(a), str(b), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "pair 0 of pair list 'night' (sift) is also in" in err and str(a) in err and not out.exists()
    # ... or one --list-name for several files; distinct names are fine
    assert main(["export", str(a), str(b), "--list-name", "L", "-o", str(out)]) == 2
    assert "of pair list 'L'" in capsys.readouterr().err and not out.exists()
    renamed = tmp_path / "b" / "day.vpr.mcap"
    b.rename(renamed)
    assert main(["export", str(a), str(renamed), "-o", str(out)]) == 0 and out.exists()
