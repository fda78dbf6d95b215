"""``annotate --matcher sift,orb``: several matchers in one pass give, method by method, what one run per matcher
gives (the same bytes on each method's topics, the same exported rows), with the drive's own work done once."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.tiny_drives import TinyDrives, drives, messages, model  # noqa: F401 (fixtures)
from vpr_mcap.annotate import AnnotateConfig, annotate
from vpr_mcap.annotate.methods import lane_models
from vpr_mcap.annotate.run import recorded_config
from vpr_mcap.cli import main
from vpr_mcap.errors import InputError
from vpr_mcap.learn.export import export_table
from vpr_mcap.learn.train import TrainConfig, select_rows, table_columns, train
from vpr_mcap.matching import MatchingConfig
from vpr_mcap.verifier import load_verifier

METHODS = ("sift", "orb")
PER_METHOD = ("/vpr/matches", "/vpr/pair_image", "/vpr/pair_features")  # a topic per method in a run of several
ONCE = ("/vpr/detections", "/vpr/submap")  # the drive's own: once, whatever the methods


def _annotate(drives: TinyDrives, matcher: str, out: Path, cache: Path, *extra: str) -> list[str]:
    """The CLI arguments of annotate of drive a against b with ``matcher`` into ``out``, on ``cache``."""
    args = drives.annotate_args(drives.a, drives.b, out, *extra)
    args[args.index("--matcher") + 1] = matcher
    args[args.index("--cache-dir") + 1] = str(cache)
    return args


@pytest.fixture(scope="module")
def runs(drives, tmp_path_factory):
    """sift alone, orb alone (one cache), then both in one run on that warm cache, and both again on a cold one."""
    root = tmp_path_factory.mktemp("methods")
    out = {m: root / f"{m}.vpr.mcap" for m in (*METHODS, "both", "cold")}
    for name, matcher, cache in (("sift", "sift", root / "cache"), ("orb", "orb", root / "cache"),
                                 ("both", "sift,orb", root / "cache"), ("cold", "sift,orb", root / "cold")):
        assert main(_annotate(drives, matcher, out[name], cache, "-q")) == 0
    return {"root": root, "out": out}


def _by_topic(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    found: dict[str, list[tuple[int, bytes]]] = {}
    for topic, t, data in messages(path):
        found.setdefault(topic, []).append((t, data))
    return found


@pytest.mark.parametrize("name", ["both", "cold"])
def test_each_method_topic_holds_the_bytes_of_its_own_run(runs, name):
    """Every message of each method's topics is, byte for byte and at the same log time, the one its own run
    writes on the plain topic; boxes and submaps are written once, as one run writes them; nothing else is new."""
    both = _by_topic(runs["out"][name])
    for method in METHODS:
        alone = _by_topic(runs["out"][method])
        for topic in PER_METHOD:
            assert both[f"{topic}/{method}"] == alone[topic], (method, topic)
            assert topic not in both  # no plain topic beside the methods'
        for topic in ONCE:
            assert both[topic] == alone[topic], topic
        copied = {t for t in alone if not t.startswith("/vpr/")}
        assert {t: both[t] for t in copied} == {t: alone[t] for t in copied}
    assert set(both) == {t for t in _by_topic(runs["out"]["sift"]) if not t.startswith(PER_METHOD)} | {
        f"{t}/{m}" for t in PER_METHOD for m in METHODS}


def test_export_gives_one_row_per_pair_and_method_as_two_runs_do(runs):
    """The one file's rows equal those of the two single-method files exported under one list name, value for
    value (the ``source`` column names the file read); a verifier of both matchers trains from the one file."""
    both = export_table([runs["out"]["both"]]).to_pylist()
    apart = export_table([runs["out"]["sift"], runs["out"]["orb"]]).to_pylist()

    def keyed(rows: list[dict]) -> dict[tuple, dict]:
        return {(r["pair_index"], r["method"]): {k: v for k, v in r.items() if k not in ("source", "pair_list")}
                for r in rows}

    assert len(both) == len(apart) > 0
    assert keyed(both) == keyed(apart)
    assert {r["matcher"] for r in both} == set(METHODS)
    assert {"sift", "sift+icp", "orb", "orb+icp+yolo+ransac"} <= {r["method"] for r in both}
    assert [r["pair_index"] for r in both] == sorted(r["pair_index"] for r in both)  # pair-list order

    table = export_table([runs["out"]["both"]])
    fused = train(table, ("log1p(n_matches)", "log1p(n_matches@orb)"), "sift+icp+yolo+ransac",
                  config=TrainConfig(kind="logistic", folds=2), name="sift+orb+verifier")
    assert fused.inputs == ["sift+icp+yolo+ransac", "orb"]
    orb = table_columns(select_rows(table, "sift+icp+yolo+ransac"), fused.parsed_features, table)["n_matches@orb"]
    orb_alone = sorted((r for r in apart if r["method"] == "orb"), key=lambda r: r["pair_index"])
    assert orb.tolist() == [float(r["n_matches"]) for r in orb_alone]


def test_cli_export_of_one_file(runs, tmp_path):
    """``vpr-mcap export`` of the one file: each method's rows, as the library's table."""
    import pyarrow.parquet as pq

    out = tmp_path / "both.parquet"
    assert main(["export", str(runs["out"]["both"]), "-o", str(out), "-q"]) == 0
    rows = pq.read_table(out).to_pylist()
    assert sorted({r["matcher"] for r in rows}) == sorted(METHODS)
    assert len(rows) == len(export_table([runs["out"]["both"]]))


def test_frame_work_once_per_frame_and_each_method_cached_under_its_own_key(drives, tmp_path):
    """A cold run of two methods extracts each frame once per method and looks its depth up once per method;
    a second run finds every method's features in the cache (own keys: nothing extracted). The record names
    both methods, each one's runtime, and repeats the run (--config-from)."""
    cfg = AnnotateConfig(matching=MatchingConfig(matcher="sift,orb", detector="none"), cache_dir=tmp_path / "cache")
    cfg.pairs.positive_radius_m, cfg.pairs.negative_radius_m = 3.0, 10.0
    steps: list[str] = []
    first = annotate(drives.a, tmp_path / "1.vpr.mcap", drives.b, config=cfg,
                     progress=lambda step, done, total: steps.append(step))
    n_frames = first.n_frames
    assert first.extractions == 2 * n_frames and first.depth_lookups == 2 * n_frames and first.cache_hits == 0
    assert first.method == "sift,orb" and "with sift and orb" in first.summary()
    assert {f"pairs matched ({m})" for m in METHODS} <= set(steps)
    for m in METHODS:  # each drive's frames, per method
        assert len({s for s in steps if s.startswith("frames ") and s.endswith(f" ({m})")}) == 2
    second = annotate(drives.a, tmp_path / "2.vpr.mcap", drives.b, config=cfg)
    assert second.extractions == 0 and second.depth_lookups == 0 and second.cache_hits > 0
    assert _by_topic(tmp_path / "1.vpr.mcap")["/vpr/pair_features/orb"] == \
        _by_topic(tmp_path / "2.vpr.mcap")["/vpr/pair_features/orb"]
    recorded = recorded_config(tmp_path / "1.vpr.mcap")
    assert recorded.matching.matcher == "sift,orb"


@pytest.mark.parametrize("given, error", [
    ("sift,sift", "Invalid value for '--matcher': sift given more than once"),
    ("sift,nope", "Invalid value for '--matcher': unknown matcher 'nope'"),
    ("sift,", None),  # a trailing comma is no name: sift alone
])
def test_matcher_list_checked_as_the_option_is_read(drives, tmp_path, capsys, given, error):
    out = tmp_path / "x.vpr.mcap"
    code = main(_annotate(drives, given, out, tmp_path / "cache", "-q"))
    if error is None:
        assert code == 0 and "/vpr/pair_features" in _by_topic(out)
        return
    assert code == 2 and not out.exists()
    assert error in " ".join(capsys.readouterr().err.split())


def test_matcher_list_of_a_config_file_checked_before_any_work(drives, tmp_path):
    """A configuration (file, recorded run) naming a method twice, or a method unknown, is refused, naming it."""
    for matcher, error in (("orb,sift,orb", "matcher: orb given more than once"), ("orb,nope", "nope")):
        cfg = AnnotateConfig(matching=MatchingConfig(matcher=matcher, detector="none"), cache_dir=tmp_path)
        with pytest.raises(InputError, match=error):
            annotate(drives.a, tmp_path / "x.vpr.mcap", drives.b, config=cfg)
        assert not (tmp_path / "x.vpr.mcap").exists()


@pytest.mark.slow
@pytest.mark.parametrize("workers", [("--workers", "2", "--executor", "local"), ("--workers", "1")])
def test_same_bytes_on_process_workers_and_inline(drives, runs, tmp_path, workers):
    """Two process workers (each with a stage per method; every call names its method) and the inline pass write
    the bytes of the default threads' run."""
    out = tmp_path / "x.vpr.mcap"
    assert main(_annotate(drives, "sift,orb", out, tmp_path / "cache", "-q", *workers)) == 0
    assert messages(out) == messages(runs["out"]["cold"])


def test_model_scores_the_pairs_of_its_own_method(drives, model, runs, tmp_path):
    """A sift+icp verifier scores the sift pairs exactly as a sift run with it does; the orb pairs are unscored."""
    both, alone = tmp_path / "both.vpr.mcap", tmp_path / "sift.vpr.mcap"
    assert main(_annotate(drives, "sift,orb", both, runs["root"] / "cache", "--model", str(model), "-q")) == 0
    assert main(_annotate(drives, "sift", alone, runs["root"] / "cache", "--model", str(model), "-q")) == 0
    assert _by_topic(both)["/vpr/pair_features/sift"] == _by_topic(alone)["/vpr/pair_features"]
    from vpr_mcap.learn.export import iter_pair_features

    scored = {(m.method, m.scored_method) for m in iter_pair_features(both)}
    assert scored == {("sift", "sift+icp"), ("orb", "")}
    verifier = load_verifier(model)
    assert lane_models(verifier, ["orb", "sift"]) == [None, verifier]
    assert lane_models(verifier, ["sift-lightglue", "sift"]) == [None, verifier]  # its method, not a prefix
    with pytest.raises(ValueError, match="model is for method 'sift\\+icp', "
                                         "this run's matcher is 'orb,disk-lightglue'"):
        lane_models(verifier, ["orb", "disk-lightglue"])
    with pytest.raises(ValueError, match="this run's matcher is 'sif'"):  # one method: the same rule, no prefix
        lane_models(verifier, ["sif"])
    assert lane_models(verifier, ["sift"]) == [verifier]


def test_batch_with_several_matchers_writes_what_annotate_writes_and_skips_it_after(drives, tmp_path, monkeypatch):
    """A batch row of ``--matcher sift,orb`` is the bytes of annotate's run; run again, the row is finished (its
    record, with both methods, is what this configuration expects); with one matcher it is stale."""
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    manifest = tmp_path / "jobs.csv"
    manifest.write_text(f"query,reference,pairs,output\n{drives.a},{drives.b},,ab.vpr.mcap\n")
    options = ["--positive-radius", "3", "--negative-radius", "10", "--cache-dir", str(tmp_path / "cache"), "-q"]
    assert main(["batch", str(manifest), "--matcher", "sift,orb", *options]) == 0
    alone = tmp_path / "alone.vpr.mcap"
    assert main(["annotate", str(drives.a), "--reference", str(drives.b), "-o", str(alone), "--matcher", "sift,orb",
                 *options]) == 0
    assert (tmp_path / "ab.vpr.mcap").read_bytes() == alone.read_bytes()
    stamp = (tmp_path / "ab.vpr.mcap").stat().st_mtime_ns
    assert main(["batch", str(manifest), "--matcher", "sift,orb", *options]) == 0
    assert (tmp_path / "ab.vpr.mcap").stat().st_mtime_ns == stamp
    assert main(["batch", str(manifest), "--matcher", "sift", *options]) == 2  # another method: a stale output
