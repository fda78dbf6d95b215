"""``vpr-mcap score``: a real trained model applied to a real annotated file's pair features, without matching
again. The copy differs from the input only in the pair features' scored fields and the ``/vpr/matches`` legend;
its scores are those ``annotate --model`` computes; its summary counts the decisions and warns about training
pairs; a viewer shows the decision (the legend, and a log in the Rerun recording)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.tiny_drives import tiny_drives
from vpr_mcap.cli import main
from vpr_mcap.contract import TOPIC_MATCHES, TOPIC_PAIR_FEATURES
from vpr_mcap.io.reader import iter_messages, iter_raw_messages, read_metadata
from vpr_mcap.learn.heldout import trained_mask
from vpr_mcap.learn.schema import read_table
from vpr_mcap.learn.train import select_rows
from vpr_mcap.score import METADATA_SCORE, SCORED_FIELDS
from vpr_mcap.verifier import load_verifier

METHOD = "sift+icp+yolo+ransac"


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    """The tiny annotated file scored by a model trained on all its pairs (through the CLI, --json)."""
    drives = tiny_drives(tmp_path_factory)
    root = tmp_path_factory.mktemp("score")
    model = root / "model.json"
    assert main(["train", str(drives.parquet), "-o", str(model), "--method", METHOD, "-q"]) == 0
    out = root / "scored.vpr.mcap"
    return {"drives": drives, "root": root, "model": model, "out": out}


def _scored_run(scored, capsys) -> tuple[dict, list[str]]:
    capsys.readouterr()
    assert main(["score", str(scored["drives"].annotated), "--model", str(scored["model"]), "-o",
                 str(scored["out"]), "--json", "--overwrite"]) == 0
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err.strip().splitlines()


def _without_scored_fields(msg) -> bytes:
    """The message's bytes with the fields scoring sets cleared (NaN compares unequal, bytes do not)."""
    copy = type(msg)()
    copy.CopyFrom(msg)
    for name in SCORED_FIELDS:
        copy.ClearField(name)
    return copy.SerializeToString(deterministic=True)


def test_the_copy_differs_only_in_the_scored_fields_and_the_legend(scored, capsys):
    report, _ = _scored_run(scored, capsys)
    source, out = scored["drives"].annotated, scored["out"]
    before = list(iter_raw_messages(source))
    after = list(iter_raw_messages(out))
    assert [(r.topic, r.log_time_ns) for r in before] == [(r.topic, r.log_time_ns) for r in after]  # same places
    replaced = {TOPIC_PAIR_FEATURES, TOPIC_MATCHES}
    for a, b in zip(before, after, strict=True):
        if a.topic not in replaced:
            assert a.data == b.data and a.publish_time_ns == b.publish_time_ns, a.topic  # byte for byte
    features = {t: [m for _, _, m in iter_messages(path, [TOPIC_PAIR_FEATURES])] for t, path in
                (("before", source), ("after", out))}
    assert len(features["after"]) == report["scored"] > 5
    for a, b in zip(features["before"], features["after"], strict=True):
        assert _without_scored_fields(b) == _without_scored_fields(a)
        assert b.scored_method == METHOD and b.decision in ("accept", "reject") and np.isfinite(b.probability)
    decided = [m.decision for m in features["after"]]
    assert report["accepted"] == decided.count("accept") and report["rejected"] == decided.count("reject")
    assert report["accepted"] + report["rejected"] + report["undecided"] == report["scored"]
    assert read_metadata(out, METADATA_SCORE)["model_file"] == str(scored["model"])
    assert read_metadata(out, "vpr_mcap.annotate") == read_metadata(source, "vpr_mcap.annotate")


def test_the_scores_are_those_annotate_with_the_model_computes(scored, capsys, tmp_path):
    _scored_run(scored, capsys)
    drives = scored["drives"]
    again = tmp_path / "annotated-with-model.vpr.mcap"
    assert main(drives.annotate_args(drives.a, drives.b, again, "--model", str(scored["model"]), "-q")) == 0
    want = {m.pair_index: m for _, _, m in iter_messages(again, [TOPIC_PAIR_FEATURES])}
    got = {m.pair_index: m for _, _, m in iter_messages(scored["out"], [TOPIC_PAIR_FEATURES])}
    assert sorted(got) == sorted(want)
    for index, m in got.items():  # the same code on the same features in this process: the same floats
        w = want[index]
        assert (m.score, m.probability, m.accepted, m.decision, m.scored_method) == (
            w.score, w.probability, w.accepted, w.decision, w.scored_method), index


def test_the_legend_says_each_drawn_pair_s_decision(scored, capsys):
    _scored_run(scored, capsys)
    before = [m for _, _, m in iter_messages(scored["drives"].annotated, [TOPIC_MATCHES])]
    after = [(t, m) for _, t, m in iter_messages(scored["out"], [TOPIC_MATCHES])]
    pairs = {}
    for _, _, m in iter_messages(scored["out"], [TOPIC_PAIR_FEATURES]):
        pairs.setdefault(m.query_timestamp, []).append(m)
    lines = 0
    for old, (t, new) in zip(before, after, strict=True):
        frame = sorted(pairs[t], key=lambda m: m.pair_index)
        assert [p.SerializeToString() for p in new.points] == [p.SerializeToString() for p in old.points]
        for i, (o, n) in enumerate(zip(old.texts, new.texts, strict=True)):
            head, _, counts = n.text.partition("  ")
            words = {"accept": "accepted", "reject": "rejected"}[frame[i].decision]
            assert head == (f"pair {i + 1}/{len(frame)}: {frame[i].distance_m:.1f} m, label {frame[i].label}, "
                            f"{words}, p {frame[i].probability:.2f}"), n.text
            assert counts == o.text.partition("  ")[2]  # the counts by fate unchanged
            lines += 1
    assert lines == sum(len(v) for v in pairs.values())


def test_the_summary_warns_about_the_pairs_the_model_was_trained_on(scored, capsys, tmp_path):
    report, err = _scored_run(scored, capsys)  # trained on every pair of the file
    warning = [line for line in err if line.startswith("warning: ")]
    assert len(warning) == 1 and f"trained on {report['scored']} of these {report['scored']} pairs" in warning[0]
    assert err[-1].startswith(f"wrote {scored['out']}: {report['scored']} pairs scored by {METHOD} without "
                              f"matching again: {report['accepted']} accepted, {report['rejected']} rejected, "
                              "0 undecided"), err[-1]
    # a model trained on the first half of the route (train --holdout): the warning counts its own pairs only
    held = tmp_path / "held.json"
    assert main(["train", str(scored["drives"].parquet), "-o", str(held), "--method", METHOD, "--holdout", "0.5",
                 "-q"]) == 0
    rows = select_rows(read_table(scored["drives"].parquet), METHOD)
    trained = int(trained_mask(load_verifier(held).summary["training"], rows).sum())
    assert 0 < trained < rows.num_rows
    capsys.readouterr()
    out = tmp_path / "held.vpr.mcap"
    assert main(["score", str(scored["drives"].annotated), "--model", str(held), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"trained on {trained} of these {rows.num_rows} pairs" in err


def test_a_model_of_another_matcher_is_one_error_line_and_no_output(scored, capsys, tmp_path):
    other = tmp_path / "orb.json"
    payload = json.loads(scored["model"].read_text())
    other.write_text(json.dumps({**payload, "method": "orb+icp+yolo+ransac"}))
    out = tmp_path / "x.vpr.mcap"
    capsys.readouterr()
    assert main(["score", str(scored["drives"].annotated), "--model", str(other), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the model scores orb+icp+yolo+ransac (matcher orb)" in err[0] and "sift" in err[0]
    assert not out.exists()


def test_the_rerun_recording_shows_each_decision(scored, capsys, tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from vpr_mcap.view import archetypes

    report, _ = _scored_run(scored, capsys)
    rrd = tmp_path / "scored.rrd"
    capsys.readouterr()
    assert main(["view", str(scored["out"]), "-o", str(rrd)]) == 0
    said = capsys.readouterr().err.strip().splitlines()[-1]  # how to open it, with a display and without one
    assert said.endswith(f"open it with: rerun {rrd} (no display: rerun --serve-web {rrd}, then open the "
                         "http://127.0.0.1:9090 address it prints in a browser)"), said
    levels, texts, labels, anchors = [], [], [], []
    for chunk in RrdReader(rrd).stream().to_chunks():
        batch = chunk.to_record_batch()
        if chunk.entity_path == f"{TOPIC_PAIR_FEATURES}/decisions":
            levels += batch.column("TextLog:level").to_pylist()
            texts += batch.column("TextLog:text").to_pylist()
        if chunk.entity_path.endswith("/matches/text") and "Points2D:labels" in batch.schema.names:
            for row, xy in zip(batch.column("Points2D:labels").to_pylist(),
                               batch.column("Points2D:positions").to_pylist(), strict=True):
                labels += row or []
                anchors += list(zip(row or [], xy or [], strict=True))
    flat = [v[0] if isinstance(v, list) else v for v in levels]
    assert flat.count("ACCEPT") == report["accepted"] and flat.count("REJECT") == report["rejected"]
    assert len(texts) == report["scored"] and all(METHOD in (t[0] if isinstance(t, list) else t) for t in texts)
    assert sum(", accepted, p " in label for label in labels) == report["accepted"]  # over the query image
    # Rerun centres a label on its point: the legend's anchor is half its width right of where the line starts
    # (x = 4 px), so the line is not cut at the image's left edge
    assert anchors and all(abs(x - archetypes.LABEL_CHAR_PX * len(label) / 2 - 4) < 1e-3 for label, (x, _) in anchors)


def test_every_pair_image_of_a_run_has_one_size(scored, tmp_path):
    """Frames with fewer pairs (a --max-pairs subset leaves some frames one, others three) are padded with black
    rows: /vpr/pair_image keeps one size through the drive (Rerun's 2-D view logged an error when it changed)."""
    from vpr_mcap.contract import TOPIC_PAIR_IMAGE
    from vpr_mcap.io.codecs import decode_image

    drives = scored["drives"]
    out = tmp_path / "subset.vpr.mcap"
    assert main(drives.annotate_args(drives.a, drives.b, out, "--max-pairs", "7", "--seed", "3", "-q")) == 0
    per_frame: dict[int, int] = {}
    for _, _, m in iter_messages(out, [TOPIC_PAIR_FEATURES]):
        per_frame[m.query_timestamp] = per_frame.get(m.query_timestamp, 0) + 1
    assert len(set(per_frame.values())) > 1  # the frames have different numbers of pairs
    shapes = {decode_image(m).shape for _, _, m in iter_messages(out, [TOPIC_PAIR_IMAGE])}
    (shape,) = shapes
    frame_height = decode_image(next(m for _, _, m in iter_messages(drives.a, ["/stereo/centre/image"]))).shape[0]
    assert shape[0] == max(per_frame.values()) * frame_height  # room for the most pairs a frame has, no more


@pytest.mark.slow  # writes the tiny drives as ROS 2 bags and annotates them
def test_an_annotated_ros2_bag_is_scored_in_its_own_encoding(scored, tmp_path, capsys):
    """Scoring a ROS 2 bag's annotation: the rescored pair features stay ROS 2 (CDR) messages, every other message
    byte for byte, and each pair's score is the model's on the features annotate wrote."""
    from tests.ros_bags import ros2_bag_from_native
    from vpr_mcap.verifier import assess_pair

    drives = scored["drives"]
    bags = [ros2_bag_from_native(d, tmp_path / n) for d, n in ((drives.a, "a"), (drives.b, "b"))]
    annotated, out = tmp_path / "a.vpr.mcap", tmp_path / "a.scored.vpr.mcap"
    assert main(drives.annotate_args(bags[0], bags[1], annotated, "--topic", "lidar=/lms/points")) == 0
    capsys.readouterr()
    assert main(["score", str(annotated), "--model", str(scored["model"]), "-o", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["scored"] > 5
    encodings = {r.topic: r.message_encoding for r in iter_raw_messages(out)}
    assert encodings[TOPIC_PAIR_FEATURES] == encodings[TOPIC_MATCHES] == "cdr"
    model = load_verifier(scored["model"])
    before = [m for _, _, m in iter_messages(annotated, [TOPIC_PAIR_FEATURES])]
    after = [m for _, _, m in iter_messages(out, [TOPIC_PAIR_FEATURES])]
    assert len(before) == len(after) > 5
    for a, b in zip(before, after, strict=True):
        score, probability, _accepted, decision = assess_pair(model, a)
        assert b.scored_method == METHOD and b.decision == decision and b.score == pytest.approx(score, abs=1e-12)
        assert b.probability == pytest.approx(probability, abs=1e-12)
