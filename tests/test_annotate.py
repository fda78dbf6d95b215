"""annotate end to end on tiny synthetic drives: real MCAP, real SIFT, ground truth from the synthetic world."""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch
from mcap.reader import make_reader

from annotate_golden import street
from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig, annotate
from vpr_mcap.annotate.candidates import Track, automatic_pairs
from vpr_mcap.cli import main
from vpr_mcap.errors import InputError
from vpr_mcap.io.codecs import decode_image
from vpr_mcap.io.reader import iter_messages, iter_raw_messages, read_metadata
from vpr_mcap.learn import metrics
from vpr_mcap.learn.export import iter_pair_features
from vpr_mcap.matching import MatchingConfig
from vpr_mcap.matching.extractors.sift import SiftExtractor
from vpr_mcap.matching.preprocess import default_bonnet_rows
from vpr_mcap_converters.synthetic import read_poses

torch.set_num_threads(1)
POS, NEG = 3.0, 10.0


def _config(cache: Path, **pairs) -> AnnotateConfig:
    return AnnotateConfig(matching=MatchingConfig(matcher="sift", detector="none"),
                          pairs=PairSelectionConfig(positive_radius_m=POS, negative_radius_m=NEG, **pairs),
                          cache_dir=cache)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Two day traversals of one street (different seeds, 0.5 m apart laterally), annotated once."""
    root = tmp_path_factory.mktemp("annotate")
    drives, truth = street(tmp_path_factory).drives, {}
    for name, folder in street(tmp_path_factory).folders.items():
        t_us, poses = read_poses(folder / "ground_truth" / "camera_poses.csv")
        truth[name] = dict(zip((t_us * 1000).tolist(), poses[:, :3, 3], strict=True))
    out = root / "a.vpr.mcap"
    report = annotate(drives["a"], out, drives["b"], config=_config(root / "cache"))
    return {"root": root, "drives": drives, "truth": truth, "out": out, "report": report}


@pytest.mark.slow
def test_verifier_separates_true_from_false_pairs(run):
    msgs = list(iter_pair_features(run["out"]))
    labels = np.array([m.label for m in msgs])
    assert set(labels) == {0, 1}
    ap = metrics.score(labels, np.array([m.n_matches for m in msgs], dtype=float)).ap
    assert ap > labels.mean() + 0.3, (ap, labels.mean())


@pytest.mark.slow
def test_every_input_message_is_copied_unchanged(run):
    key = lambda r: (r.topic, r.log_time_ns, r.publish_time_ns, r.data)
    src = Counter(key(r) for r in iter_raw_messages(run["drives"]["a"]))
    out = Counter(key(r) for r in iter_raw_messages(run["out"]) if not r.topic.startswith("/vpr/"))
    assert out == src
    assert read_metadata(run["out"], "vpr_mcap.source") == read_metadata(run["drives"]["a"], "vpr_mcap.source")
    assert read_metadata(run["out"], "vpr_mcap.annotate")["matcher"] == "sift"


def test_pair_features_labels_and_distances_match_ground_truth(run):
    msgs = list(iter_pair_features(run["out"]))
    report = run["report"]
    assert len(msgs) == report.n_pairs > 10
    truth_a, truth_b = run["truth"]["a"], run["truth"]["b"]
    for m in msgs:
        true_d = float(np.linalg.norm(truth_a[m.query_timestamp] - truth_b[m.reference_timestamp]))
        assert abs(m.distance_m - true_d) < 0.5  # INS noise only
        assert m.label == (1 if m.distance_m <= POS else 0)
        assert (true_d < POS + 0.5) if m.label == 1 else (true_d > NEG - 0.5)
        assert np.isnan(m.score)  # no model given: written as NaN, not 0
        assert [s.stage for s in m.stages] == ["matches", "dynamic", "ransac"]
        assert m.n_matches_raw >= m.n_matches_dynamic >= m.n_matches_ransac >= m.n_matches
        assert m.query_drive and m.reference_drive and m.query_drive != m.reference_drive
    n_pos = sum(m.label == 1 for m in msgs)
    assert 0 < n_pos < len(msgs)  # positives and negatives both drawn


def test_per_frame_work_once_per_distinct_frame(run):
    msgs = list(iter_pair_features(run["out"]))
    distinct = len({("q", m.query_timestamp) for m in msgs} | {("r", m.reference_timestamp) for m in msgs})
    report = run["report"]
    assert report.n_frames == distinct < 2 * len(msgs)
    assert report.extractions == report.depth_lookups == distinct
    assert report.cache_hits == 0


@pytest.mark.slow
def test_rerun_hits_the_cache_and_gives_the_same_features(run):
    again = run["root"] / "again.vpr.mcap"
    report = annotate(run["drives"]["a"], again, run["drives"]["b"], config=_config(run["root"] / "cache"))
    assert report.extractions == report.depth_lookups == 0
    assert report.cache_hits == 2 * report.n_frames
    first = [m.SerializeToString() for m in iter_pair_features(run["out"])]
    assert [m.SerializeToString() for m in iter_pair_features(again)] == first


def test_match_points_are_keypoints_of_the_stored_image(run):
    images = {t: decode_image(m) for _, t, m in iter_messages(run["out"], ["/stereo/centre/image"])}
    height = next(iter(images.values())).shape[0]
    bonnet = default_bonnet_rows(height)
    sift = SiftExtractor()
    checked = 0
    for _, t, ann in iter_messages(run["out"], ["/vpr/matches"]):
        xy = np.array([(p.x, p.y) for pa in ann.points for p in pa.points])
        if len(xy) == 0:
            continue
        keypoints = sift.extract(images[t][: height - bonnet]).keypoints  # the matcher saw the cropped image
        assert xy[:, 1].max() < height - bonnet  # nothing on the bonnet
        nearest = np.min(np.linalg.norm(xy[:, None] - keypoints[None], axis=2), axis=1)
        assert nearest.max() < 1e-3
        checked += 1
    assert checked >= 3


def test_drawn_fates_agree_with_the_pair_features(run):
    """Each legend line's kept / no_depth counts are the matches ICP used / lacked depth for (its pair)."""
    drawn, written = [], []
    for _, t, ann in iter_messages(run["out"], ["/vpr/matches"]):
        for line in ann.texts:
            legend = dict(part.rsplit(" ", 1) for part in line.text.split("  ")[1:])
            drawn.append((t, int(legend["kept"]), int(legend["no_depth"])))
    for m in iter_pair_features(run["out"]):
        written.append((m.query_timestamp, m.n_matches, m.n_matches_ransac - m.n_matches))
    assert drawn == written and sum(k[1] for k in written) > 0


def test_one_message_per_query_frame_on_every_image_and_annotation_topic(run):
    """A viewer shows one message per topic per instant: each query frame's pairs are in one message."""
    topics = ["/vpr/matches", "/vpr/pair_image", "/vpr/detections", "/vpr/submap"]
    times = {topic: [] for topic in topics}
    for topic, t, msg in iter_messages(run["out"], topics):
        times[topic].append(t)
        stamps = [a.timestamp for a in [*msg.points, *msg.texts]] if topic.endswith(("matches", "detections")) \
            else [msg.timestamp]
        assert all(s.ToNanoseconds() == t for s in stamps)  # the image's timestamp: a viewer overlays it
    pairs_per_query = Counter(m.query_timestamp for m in iter_pair_features(run["out"]))
    for topic in topics:
        assert Counter(times[topic]) == Counter(set(pairs_per_query)), topic  # one each, at the query frames
    for _, t, img in iter_messages(run["out"], ["/vpr/pair_image"]):
        assert decode_image(img).shape[:2] == (240 * pairs_per_query[t], 2 * 320)  # a row per pair
        assert img.frame_id == ""  # not a frame: nothing for a transform tree to miss
    for _, t, ann in iter_messages(run["out"], ["/vpr/matches"]):
        assert [line.text.split(":")[0] for line in ann.texts] == [f"pair {i + 1}/{pairs_per_query[t]}"
                                                                   for i in range(pairs_per_query[t])]


@pytest.mark.slow
def test_pair_files_csv_and_ee5346(run, tmp_path):
    msgs = list(iter_pair_features(run["out"]))[:3]
    csv = tmp_path / "pairs.csv"
    csv.write_text("query_timestamp,reference_timestamp,label\n"
                   + "".join(f"{m.query_timestamp},{m.reference_timestamp},1\n" for m in msgs))
    ee = tmp_path / "pairs.txt"  # microseconds in image names
    ee.write_text("".join(f"q/{m.query_timestamp // 1000}.jpg, r/{m.reference_timestamp // 1000}.jpg\n" for m in msgs))
    for path, label in ((csv, [1, 1, 1]), (ee, [m.label for m in msgs])):
        out = tmp_path / f"{path.stem}.vpr.mcap"
        report = annotate(run["drives"]["a"], out, run["drives"]["b"], pairs_file=path,
                          config=_config(run["root"] / "cache"))
        got = list(iter_pair_features(out))
        assert ([(g.query_timestamp, g.reference_timestamp) for g in got]
                == [(m.query_timestamp, m.reference_timestamp) for m in msgs])
        assert [g.label for g in got] == label  # the file's label wins; else the INS distance labels
        assert report.extractions == 0


@pytest.mark.slow
def test_pair_index_is_the_line_of_a_list_not_in_time_order(run, tmp_path):
    """Positives first, then negatives latest query first: export's pair_index must name the list's line."""
    msgs = list(iter_pair_features(run["out"]))
    ordered = [m for m in msgs if m.label == 1] + sorted((m for m in msgs if m.label == 0),
                                                         key=lambda m: -m.query_timestamp)
    assert [m.query_timestamp for m in ordered] != sorted(m.query_timestamp for m in ordered)
    csv = tmp_path / "positives_first.csv"
    csv.write_text("query_timestamp,reference_timestamp,label\n"
                   + "".join(f"{m.query_timestamp},{m.reference_timestamp},{m.label}\n" for m in ordered))
    out = tmp_path / "listed.vpr.mcap"
    annotate(run["drives"]["a"], out, run["drives"]["b"], pairs_file=csv, config=_config(run["root"] / "cache"))
    from vpr_mcap.learn.export import export_table

    rows = [r for r in export_table([out]).to_pylist() if r["method"] == "sift"]
    assert [r["pair_index"] for r in rows] == list(range(len(ordered)))
    for r in rows:
        line = ordered[r["pair_index"]]
        assert (r["query_timestamp"], r["reference_timestamp"], r["label"]) == (
            line.query_timestamp, line.reference_timestamp, line.label)


def test_provenance_names_version_inputs_sizes_and_content(run, tmp_path):
    from vpr_mcap import __version__
    from vpr_mcap.io.integrity import check_file

    record = read_metadata(run["out"], "vpr_mcap.provenance")
    a, b = run["drives"]["a"], run["drives"]["b"]
    assert record["tool_version"] == __version__ and record["created_utc"].endswith("+00:00")
    assert (record["query.name"], record["reference.name"]) == (a.name, b.name)
    assert (int(record["query.size_bytes"]) == a.stat().st_size
            and int(record["reference.size_bytes"]) == b.stat().st_size)
    query_id, reference_id = (f"mcap-content:{check_file(p).content_id}" for p in (a, b))
    assert record["query.content_hash"] == query_id != record["reference.content_hash"] == reference_id
    assert "pairs_file.name" not in record and "model.name" not in record  # automatic pairs, no model
    # the configuration beside it
    assert json.loads(read_metadata(run["out"], "vpr_mcap.annotate")["config"])["matching"]


@pytest.mark.parametrize("case", ["bad_timestamp", "missing_input", "bad_ransac"])
def test_bad_input_is_one_line_exit_2_no_output(run, tmp_path, capsys, case):
    out = tmp_path / "out.vpr.mcap"
    args = [str(run["drives"]["a"]), "--reference", str(run["drives"]["b"]), "-o", str(out), "--matcher", "sift",
            "--cache-dir", str(run["root"] / "cache")]
    if case == "bad_timestamp":
        t = next(iter(run["truth"]["a"]))
        pairs = tmp_path / "p.csv"
        pairs.write_text(f"query_timestamp,reference_timestamp\n{t},{t}\n")  # t is no image of drive b
        args += ["--pairs", str(pairs)]
    elif case == "bad_ransac":
        args += ["--ransac", "lmeds"]
    else:
        args[0] = str(tmp_path / "nope.mcap")
    capsys.readouterr()
    assert main(["annotate", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error:" in err[0]
    expected = {"bad_timestamp": ["p.csv:2", "reference timestamp"], "bad_ransac": ["--ransac", "magsac", "paper"]}
    assert all(word in err[0] for word in expected.get(case, ["nope.mcap"]))
    assert list(tmp_path.glob("out.vpr.mcap*")) == [] and list(tmp_path.glob(".out.vpr.mcap*")) == []


def test_interrupted_run_leaves_no_file(run, tmp_path):
    out = tmp_path / "cut.vpr.mcap"

    def stop(step, done, total):
        if step == "pairs matched" and done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        annotate(run["drives"]["a"], out, run["drives"]["b"], config=_config(run["root"] / "cache"), progress=stop)
    assert list(tmp_path.iterdir()) == []


def test_automatic_pairs_positives_hard_and_random_negatives():
    x = np.arange(0.0, 100.0, 2.0)  # a straight street, one frame per 2 m, reference 1 m to the side
    q = Track(Path("q"), np.arange(len(x), dtype=np.int64) * 10**9, np.c_[x, 0 * x, 0 * x])
    r = Track(Path("r"), 10**12 + np.arange(len(x), dtype=np.int64) * 10**9, np.c_[x, 0 * x + 1, 0 * x])
    cfg = PairSelectionConfig(positive_radius_m=3.0, negative_radius_m=20.0, seed=4)
    pairs = automatic_pairs(q, r, cfg, same_drive=False)
    assert pairs == automatic_pairs(q, r, cfg, same_drive=False)  # seeded
    by_query = {}
    for p in pairs:
        by_query.setdefault(p.query_timestamp, []).append(p)
    assert len(by_query) == len(x)
    for group in by_query.values():
        labels = [p.label for p in group]
        assert labels == [1, 0, 0]
        assert group[0].distance_m == pytest.approx(1.0)  # the frame beside it
        assert 20.0 <= group[1].distance_m < 22.1  # hard: the nearest beyond the negative radius
        assert group[2].distance_m >= group[1].distance_m  # random, not the hard one
        assert group[2].reference_timestamp != group[1].reference_timestamp
    # within one drive: revisits only (no temporal neighbours); a straight street has none within 3 m
    same = automatic_pairs(q, q, PairSelectionConfig(positive_radius_m=3.0, negative_radius_m=20.0, min_gap_s=5), True)
    assert all(p.label == 0 and abs(p.query_timestamp - p.reference_timestamp) >= 5e9 for p in same)
    assert len(automatic_pairs(q, r, PairSelectionConfig(max_pairs=7), False)) == 7


@pytest.mark.slow
def test_model_scores_each_pair_as_the_exported_row(run, tmp_path):
    from vpr_mcap.learn.export import export_table
    from vpr_mcap.learn.schema import column_as_float
    from vpr_mcap.learn.train import select_rows, table_columns, train

    table = export_table([run["out"]])
    model = train(table, ("n_matches", "sum_euler_deg", "norm_t_m"), "sift+icp")
    model.save(tmp_path / "m.json")
    out = tmp_path / "scored.vpr.mcap"
    annotate(run["drives"]["a"], out, run["drives"]["b"], model_path=tmp_path / "m.json",
             config=_config(run["root"] / "cache"))
    scores = np.array([m.score for m in iter_pair_features(out)])
    expected = model.score(table_columns(select_rows(table, "sift+icp"), model.parsed_features))
    np.testing.assert_allclose(scores, expected, rtol=1e-12)
    assert read_metadata(out, "vpr_mcap.annotate")["model"].endswith("m.json")
    assert {m.scored_method for m in iter_pair_features(out)} == {"sift+icp"}
    exported = select_rows(export_table([out]), "sift+icp")  # the score survives export, on its variant
    np.testing.assert_allclose(column_as_float(exported, "score"), expected, rtol=1e-12)
    assert select_rows(export_table([out]), "sift").column("score").null_count == exported.num_rows
    provenance = read_metadata(out, "vpr_mcap.provenance")
    assert provenance["model.name"] == "m.json" and provenance["model.content_hash"].startswith("sha256:")


@pytest.mark.slow
def test_verifier_probability_and_decision_are_written_and_exported(run, tmp_path):
    """A calibrated verifier on our own pipeline's features: probability and accept flag per pair, in MCAP and
    Parquet."""
    from vpr_mcap.learn.export import export_table
    from vpr_mcap.learn.schema import column_as_float
    from vpr_mcap.learn.train import TrainConfig, select_rows, table_columns, train

    table = export_table([run["out"]])
    features = ("log1p(n_matches)", "log1p(sum_euler_deg)", "icp_failed", "n_matches_ransac/n_matches_dynamic",
                "log1p(icp_rmse_m)", "log1p(n_points_3d)", "depth_coverage_query", "depth_coverage_reference")
    model = train(table, features, "sift+icp+yolo+ransac", config=TrainConfig(kind="logistic", folds=3),
                  name="sift+verifier")
    assert model.calibration is not None and model.threshold is not None
    model.save(tmp_path / "v.json")
    out = tmp_path / "verified.vpr.mcap"
    annotate(run["drives"]["a"], out, run["drives"]["b"], model_path=tmp_path / "v.json",
             config=_config(run["root"] / "cache"))
    exported = export_table([out])
    rows = select_rows(exported, "sift+icp+yolo+ransac")
    expected = model.assess(table_columns(select_rows(table, "sift+icp+yolo+ransac"), model.parsed_features))
    np.testing.assert_allclose(column_as_float(rows, "score"), expected.score, rtol=1e-12)
    np.testing.assert_allclose(column_as_float(rows, "probability"), expected.probability, rtol=1e-12)
    assert rows.column("accepted").to_pylist() == expected.accepted.tolist()
    assert (column_as_float(rows, "score") >= model.threshold).tolist() == expected.accepted.tolist()
    probability = column_as_float(rows, "probability")
    assert ((0 < probability) & (probability < 1)).all()
    labels = column_as_float(rows, "label")
    assert probability[labels == 1].mean() > probability[labels == 0].mean()  # it means something
    for m in iter_pair_features(out):
        assert m.scored_method == "sift+icp+yolo+ransac" and m.accepted in (0, 1) and 0 < m.probability < 1
    other = select_rows(exported, "sift+icp")  # only the scored variant carries them
    assert other.column("probability").null_count == other.column("accepted").null_count == other.num_rows
    # without a model: NaN and -1 in the messages, null in the table
    first = next(iter_pair_features(run["out"]))
    assert np.isnan(first.probability) and first.accepted == -1 and first.scored_method == ""
    assert select_rows(table, "sift+icp+yolo+ransac").column("accepted").null_count == len(rows)


@pytest.mark.slow
def test_pair_pass_holds_at_most_the_lru_and_reloads_frames_from_disk(run, tmp_path):
    import dataclasses
    import gc

    from vpr_mcap.annotate.frames import PreparedFrame
    from vpr_mcap.matching import FrameCache, FrameMatchingStage

    live: list[int] = []

    def progress(step, done, total):
        if step == "pairs matched" and done:
            live.append(sum(type(o) is PreparedFrame for o in gc.get_objects()))

    small = tmp_path / "lru2.vpr.mcap"
    cfg = dataclasses.replace(_config(run["root"] / "cache"), frame_lru_size=2)
    report = annotate(run["drives"]["a"], small, run["drives"]["b"], config=cfg, progress=progress)
    msgs = list(iter_pair_features(run["out"]))
    references = len({m.reference_timestamp for m in msgs})
    per_query = max(Counter(m.query_timestamp for m in msgs).values())
    assert report.n_frames > 10 and len(live) == report.n_pairs
    # held at once: the query frame in hand, its pairs' references (its pair image needs them all), the LRU;
    # evicted frames are freed, not held elsewhere, so this does not grow with the drive
    assert max(live) <= 1 + per_query + 2 < report.n_frames / 3
    assert report.frame_loads > references  # some reference frames loaded back from disk more than once
    assert run["report"].frame_loads == references  # LRU 64 > frames: each loaded once
    # the in-memory cache holds every frame as before (nothing to load back)
    held = tmp_path / "held.vpr.mcap"
    stage = FrameMatchingStage(cfg.matching, FrameCache(None))
    assert annotate(run["drives"]["a"], held, run["drives"]["b"], config=cfg, stage=stage).frame_loads == 0

    def vpr(path):
        return [(r.topic, r.log_time_ns, r.data) for r in iter_raw_messages(path) if r.topic.startswith("/vpr/")]

    first = vpr(run["out"])
    assert any(t == "/vpr/pair_image" for t, _, _ in first)
    assert vpr(small) == first  # features, matches and pair images identical to the large-LRU run
    assert vpr(held) == first


@pytest.mark.slow
def test_smoothing_is_fixed_lag_by_default_selectable_and_recorded(run, tmp_path):
    """Issue 8: annotate used raw INS under the submap. The streaming fixed-lag smoother is the default;
    ``--smoothing none|fixed_lag|rts`` picks another, the output records it, and it moves the ICP features
    (the matches, image-only, stay)."""
    assert read_metadata(run["out"], "vpr_mcap.annotate")["smoothing"] == "fixed_lag"
    base = [str(run["drives"]["a"]), "--reference", str(run["drives"]["b"]), "--matcher", "sift",
            "--cache-dir", str(run["root"] / "cache"), "--positive-radius", str(POS), "--negative-radius", str(NEG)]
    default = {(m.query_timestamp, m.reference_timestamp): m for m in iter_pair_features(run["out"])}
    for mode in ("none", "rts"):
        out = tmp_path / f"{mode}.vpr.mcap"
        assert main(["annotate", *base, "-o", str(out), "--smoothing", mode]) == 0
        assert read_metadata(out, "vpr_mcap.annotate")["smoothing"] == mode
        got = {(m.query_timestamp, m.reference_timestamp): m for m in iter_pair_features(out)}
        assert got.keys() == default.keys()
        assert all(got[k].n_matches_ransac == default[k].n_matches_ransac for k in got)
        both_ok = [k for k in got if got[k].icp_ok and default[k].icp_ok]
        moved = [k for k in both_ok if got[k].translation != default[k].translation]
        assert len(both_ok) > 5 and len(moved) >= 0.8 * len(both_ok)  # ICP results move (by centimetres)
    assert main(["annotate", *base, "-o", str(tmp_path / "bad.vpr.mcap"), "--smoothing", "kalman"]) == 2
    assert not (tmp_path / "bad.vpr.mcap").exists()


def test_provenance_of_a_copy_equals_the_original_and_any_change_differs(tmp_path):
    from vpr_mcap.io.provenance import file_record
    from vpr_mcap.io.writer import McapWriter
    from vpr_mcap.messages import PairFeatures

    def write(path, values):
        with McapWriter(path, chunk_size=256) as writer:
            for i, v in enumerate(values):
                writer.write("/vpr/pair_features", PairFeatures(n_matches=v), 1000 + i)
        return path

    a = write(tmp_path / "a.mcap", range(40))
    (tmp_path / "x").mkdir()
    copy = tmp_path / "x" / "b.mcap"
    copy.write_bytes(a.read_bytes())
    assert file_record(copy)["content_hash"] == file_record(a)["content_hash"]
    assert file_record(copy)["name"] == "b.mcap" and file_record(a)["size_bytes"] == str(a.stat().st_size)
    changed = write(tmp_path / "c.mcap", [*range(17), 999, *range(18, 40)])
    assert file_record(changed)["content_hash"] != file_record(a)["content_hash"]
    text = tmp_path / "pairs.csv"
    text.write_text("query_timestamp,reference_timestamp\n1,2\n")
    assert file_record(text, mcap=False)["content_hash"].startswith("sha256:")


# ---------------------------------------------------------------- playback, reads, layout (issue 10)


def test_output_is_written_in_log_time_order_in_chunks_that_do_not_overlap(run):
    from vpr_mcap.io.reader import open_reader

    with open_reader(run["out"]) as reader:
        chunks = sorted((c.message_start_time, c.message_end_time) for c in reader.get_summary().chunk_indexes)
        stored = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]  # as written
    assert len(chunks) >= 2
    assert all(end <= start for (_, end), (start, _) in zip(chunks, chunks[1:], strict=False))
    assert stored == sorted(stored)


def bench_module(name: str):
    """A module of the ``bench`` package loaded from its file (whatever the current directory), e.g. the read
    counter of ``bench/playback.py``."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, Path(__file__).parents[1] / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_each_input_is_streamed_once_and_pair_selection_reads_only_indexes_and_poses(run, tmp_path, monkeypatch):
    import vpr_mcap.annotate.candidates as candidates
    import vpr_mcap.io.index as index
    from vpr_mcap.io.integrity import verification
    from vpr_mcap.io.sources.source import LogSource

    drives = {name: path.resolve() for name, path in run["drives"].items()}
    topics_read = []
    real_records = LogSource.records
    monkeypatch.setattr(LogSource, "records", lambda self, topics=None, *a, **k: (
        topics_read.append(tuple(sorted(topics or ()))), real_records(self, topics, *a, **k))[1])
    monkeypatch.setattr(index, "_times_by_reading", lambda *a: pytest.fail("image times read from the messages"))
    # the CRC check reads every file once more (io/integrity.py): off here, counted in bench/playback.py
    with verification(False), bench_module("playback").counting_reads(drives) as (_, read):
        candidates.read_track(run["drives"]["b"])
        selection = dict(read)
        annotate(run["drives"]["a"], tmp_path / "o.vpr.mcap", run["drives"]["b"], config=_config(run["root"] / "cache"))
    size = {name: p.stat().st_size for name, p in drives.items()}
    # pair selection: the message indexes (no image) and the pose topic (with the static transforms that place
    # its frame in world), whose messages share every chunk with the images
    # read_track(b) above, then annotate: each drive's preflight (its first images and their calibration, in the
    # first chunk), then the pose track of each (the calibration names the camera's frame in the tree)
    pose, preflight = ("/ins/pose", "/stereo/centre/camera_info", "/tf_static"), ("/stereo/centre/camera_info",
                                                                               "/stereo/centre/image")
    assert topics_read == [pose, preflight, preflight, pose, pose]
    assert 0.8 * size["b"] < selection["b"] < 1.05 * size["b"]
    # annotate: the pose topic once and the drive once, and the first chunk again (the calibration checked
    # against the first image before any work, annotate/frames.py preflight_drive); before, 16-17 reads of each
    # (bench/playback.py)
    for name in drives:
        during = read[name] - selection.get(name, 0)
        with open(drives[name], "rb") as f:
            first_chunk = min(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
        assert 1.5 * size[name] < during < 2.1 * size[name] + first_chunk.chunk_length, (name, during / size[name])


def test_foxglove_layout_names_topics_of_an_annotated_file_and_the_fields_its_panels_read(run):
    from vpr_mcap import contract
    from vpr_mcap.io.info import describe
    from vpr_mcap.messages import PairFeatures

    layout = json.loads((Path(__file__).parents[1] / "docs" / "foxglove-layout.json").read_text())
    schemas = {ch.topic: ch.schema for ch in describe(run["out"]).channels}
    # what each panel reads (Foxglove studio: ThreeDeeRender.tsx RendererConfig, RawMessages, Plot, Map/config.ts)
    renderer = {"imageMode", "cameraState", "followMode", "followTf", "scene", "transforms", "topics", "layers",
                "publish", "synchronize"}
    fields = {
        "Image": ({"imageMode"}, renderer),
        "3D": ({"topics", "followTf"}, renderer),
        "RawMessages": ({"topicPath"}, {"topicPath", "diffEnabled", "diffMethod", "diffTopicPath",
                                        "showFullMessageForDiff", "fontSize", "expansion"}),
        "Plot": ({"paths"}, {"paths", "showLegend", "legendDisplay", "showXAxisLabels", "showYAxisLabels", "isSynced",
                             "xAxisVal", "minYValue", "maxYValue", "followingViewWidth", "showPlotValuesInLegend"}),
        "map": ({"customTileUrl", "disabledTopics", "followTopic", "layer", "topicColors"},
                {"customTileUrl", "disabledTopics", "followTopic", "layer", "topicColors", "zoomLevel",
                 "maxNativeZoom", "center"}),
    }

    def panels(node):
        return [node] if isinstance(node, str) else panels(node["first"]) + panels(node["second"])

    assert sorted(panels(layout["layout"])) == sorted(layout["configById"])
    drawn = {}  # topic -> schema the panel needs
    for panel_id, config in layout["configById"].items():
        kind = panel_id.split("!")[0]
        required, allowed = fields[kind]
        keys = set(config) - {"foxglovePanelTitle"}
        assert required <= keys <= allowed, (panel_id, keys)
        if kind == "Image":
            mode = config["imageMode"]
            assert set(mode) <= {"imageTopic", "calibrationTopic", "annotations", "synchronize"}
            drawn[mode["imageTopic"]] = "foxglove.CompressedImage"
            drawn.update({t: "foxglove.ImageAnnotations" for t in mode.get("annotations", {})})
            assert all(set(v) == {"visible"} for v in mode.get("annotations", {}).values())
            if "calibrationTopic" in mode:
                drawn[mode["calibrationTopic"]] = "foxglove.CameraCalibration"
        elif kind == "3D":
            drawn.update({t: schemas.get(t) for t in config["topics"]})
        elif kind == "RawMessages":
            drawn[config["topicPath"].split(".")[0]] = contract.SCHEMAS[contract.TOPIC_PAIR_FEATURES]
        elif kind == "Plot":
            for path in config["paths"]:
                assert ({"value", "timestampMethod"} <= set(path)
                        and path["timestampMethod"] in {"receiveTime", "headerStamp"})
                topic, field = path["value"].split(".", 1)
                assert field in {f.name for f in PairFeatures.DESCRIPTOR.fields}
                drawn[topic] = "vpr.PairFeatures"
        elif kind == "map":
            drawn[config["followTopic"]] = "foxglove.LocationFix"
    assert {p.split("!")[0] for p in layout["configById"]} == {"Image", "3D", "Plot"}  # vpr_mcap/view/layout.py
    for topic, schema in drawn.items():
        assert schemas.get(topic) == schema, topic  # the topic is in the annotated file, with what the panel draws
    # the 3D panel follows a frame of the transform tree; the pair image names no frame at all
    frames = {f for _, _, tf in iter_messages(run["out"], ["/tf_static", "/tf"])
              for f in (tf.parent_frame_id, tf.child_frame_id)}
    assert layout["configById"]["3D!vprsubmap"]["followTf"] in frames
    assert {img.frame_id for _, _, img in iter_messages(run["out"], ["/vpr/pair_image"])} == {""}


@pytest.mark.slow
def test_three_way_decision_written_and_exported_and_evidence_of_another_matcher(run, tmp_path):
    """A verifier with a decision rule and a feature of another variant: annotate writes its decision per pair
    (the one the exported rows give); a second matcher's run of the same pairs, exported under the same list
    name, gives the rows a verifier of both matchers trains and is evaluated on."""
    from vpr_mcap.learn.decision import DecisionRule
    from vpr_mcap.learn.evaluate import evaluate
    from vpr_mcap.learn.export import ExportConfig, export_table
    from vpr_mcap.learn.train import TrainConfig, select_rows, table_columns, train

    table = export_table([run["out"]])
    features = ("log1p(n_matches)", "log1p(n_matches@sift+icp)", "icp_failed")
    model = train(table, features, "sift+icp+yolo+ransac", config=TrainConfig(kind="logistic", folds=3),
                  rule=DecisionRule("margin", 1.0))
    assert model.reject_threshold is not None and model.threshold is not None
    assert model.reject_threshold <= model.threshold and model.decision_rule == "margin 1"
    model.save(tmp_path / "v.json")
    out = tmp_path / "decided.vpr.mcap"
    annotate(run["drives"]["a"], out, run["drives"]["b"], model_path=tmp_path / "v.json",
             config=_config(run["root"] / "cache"))
    rows = select_rows(table, "sift+icp+yolo+ransac")
    expected = model.assess(table_columns(rows, model.parsed_features, table)).decision.tolist()
    assert [m.decision for m in iter_pair_features(out)] == expected
    assert set(expected) <= {"accept", "reject", "undecided"}
    assert select_rows(export_table([out]), "sift+icp+yolo+ransac").column("decision").to_pylist() == expected
    assert "accept" in expected and "reject" in expected
    # the same pairs through ORB, exported with the SIFT run under one list name: two matchers' rows per pair
    orb_out = tmp_path / "orb.vpr.mcap"
    orb = AnnotateConfig(matching=MatchingConfig(matcher="orb", detector="none"), pairs=_config(run["root"]).pairs,
                         cache_dir=run["root"] / "cache")
    annotate(run["drives"]["a"], orb_out, run["drives"]["b"], config=orb)
    both = export_table([run["out"], orb_out], ExportConfig(pair_list="street"))
    assert {"sift", "orb", "orb+icp+yolo+ransac"} <= set(both.column("method").to_pylist())
    fused = train(both, ("log1p(n_matches)", "log1p(n_matches@orb)"), "sift+icp+yolo+ransac",
                  config=TrainConfig(kind="logistic", folds=3), name="sift+orb+verifier")
    assert fused.inputs == ["sift+icp+yolo+ransac", "orb"]
    orb_counts = table_columns(select_rows(both, "sift+icp+yolo+ransac"), fused.parsed_features, both)["n_matches@orb"]
    assert orb_counts.tolist() == [float(m.n_matches_raw) for m in sorted(iter_pair_features(orb_out),
                                                                         key=lambda m: m.pair_index)]
    with pytest.raises(InputError, match="was trained on 42 of the 42 labelled pairs"):  # its own fit, refused
        evaluate(both, {"sift+orb+verifier": fused}, methods=["sift+icp+yolo+ransac"])
    result = evaluate(both, {"sift+orb+verifier": fused}, methods=["sift+icp+yolo+ransac"], in_sample="label")
    assert [r.method for r in result.results["street"]] == ["sift+icp+yolo+ransac", "sift+orb+verifier"]
    assert [r.in_sample for r in result.results["street"]] == [0, 42]
    with pytest.raises(InputError, match="reads methods \\['orb'\\] of other matchers"):  # annotate cannot join them
        fused.save(tmp_path / "f.json")
        annotate(run["drives"]["a"], tmp_path / "x.vpr.mcap", run["drives"]["b"], model_path=tmp_path / "f.json",
                 config=_config(run["root"] / "cache"))
    assert not (tmp_path / "x.vpr.mcap").exists()


def test_the_summary_counts_frames_not_cache_entries():
    """A rerun over a warm cache said '40 frames (0 extracted, 80 cache hits)': the cache counts entries (a
    frame's features and its 3-D points); the summary counts frames, -v the entries."""
    from vpr_mcap.annotate.run import AnnotateReport

    report = AnnotateReport(Path("x.vpr.mcap"), n_pairs=120, n_positive=60, n_negative=60, n_frames=40,
                            extractions=0, depth_lookups=0, cache_hits=80, cache_misses=0, method="sift",
                            seconds={"frames": 1.0, "pairs": 2.0, "reference": 1.0, "stream": 2.0})
    assert report.frames_said() == "40 frames (0 extracted, 40 from the frame cache)"
    assert "80 entries read" in report.details()
    two = dataclasses.replace(report, method="sift,orb", extractions=30)
    assert two.frames_said() == "40 frames (30 extracted, 50 from the frame cache, for each of 2 methods)"
