"""Configuration you can load: annotate --config FILE (TOML, JSON), one-line errors, --config-from a recording."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from tests.tiny_drives import messages, tiny_drives
from vpr_mcap.annotate import AnnotateConfig
from vpr_mcap.cli import main
from vpr_mcap.config import ConfigError, from_dict, override, to_dict
from vpr_mcap.io.reader import read_metadata
from vpr_mcap.learn.export import iter_pair_features


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    return tiny_drives(tmp_path_factory)


CONFIG = """
frame_lru_size = 3
submap_max_points = 500
processors = ["submap", "frames", "detections", "matches", "pair-features"]

[matching]
matcher = "orb"
max_side = 120
detector = "none"
ransac_threshold_px = 2.0
matcher_options = { max_keypoints = 300 }

[pairs]
positive_radius_m = 3.0
negative_radius_m = 10.0
hard_negatives = 2
random_negatives = 0
seed = 7

[sync]
submap_radius_m = 15.0

[sync.smoother]
lag = 20

[depth]
max_side_px = 41
"""


def test_every_field_loads_nested_and_typed():
    data = {"matching": {"matcher": "orb", "max_side": 120, "matcher_options": {"max_keypoints": 300}},
            "pairs": {"positive_radius_m": 3, "max_pairs": None}, "sync": {"smoother": {"lag": 20}},
            "cache_dir": "/tmp/c", "processors": ["submap", "frames"], "processor_options": {"submap": {"every": 2}}}
    cfg = from_dict(AnnotateConfig, data)
    assert cfg.matching.max_side == 120 and cfg.matching.matcher_options == {"max_keypoints": 300}
    assert cfg.pairs.positive_radius_m == 3.0 and isinstance(cfg.pairs.positive_radius_m, float)
    assert cfg.sync.smoother.lag == 20 and cfg.sync.submap_radius_m == 20.0  # unset keys keep their defaults
    assert cfg.cache_dir == Path("/tmp/c") and cfg.processor_options == {"submap": {"every": 2}}
    assert from_dict(AnnotateConfig, to_dict(cfg)) == cfg  # JSON round trip
    assert override(cfg, {"pairs.seed": 3, "matching.max_side": None}).pairs.seed == 3


@pytest.mark.parametrize("data, message", [
    ({"matchng": {}},
     "matchng: unknown key (known: matching, pairs, sync, annotation_encoding, topics, depth, cache_dir"),
    ({"matching": {"bogus": 1}}, "matching.bogus: unknown key (known: matcher, matcher_options, extractor"),
    ({"sync": {"smoother": {"lagg": 3}}}, "sync.smoother.lagg: unknown key"),
    ({"pairs": {"max_pairs": "many"}}, "pairs.max_pairs: expected an integer or null, got str 'many'"),
    ({"pairs": {"seed": 1.5}}, "pairs.seed: expected an integer, got float 1.5"),
    ({"matching": {"max_side": True}}, "matching.max_side: expected an integer or null, got bool True"),
    ({"processors": "submap"}, "processors: expected a list of strings, got str 'submap'"),
    ({"processors": ["submap", 3]}, "processors[1]: expected a string, got int 3"),
    ({"pairs": {"positive_radius_m": 30.0}}, "pairs.negative_radius_m: must be at least positive_radius_m (30.0)"),
    ({"sync": {"smoothing": "kalman"}}, "sync.smoothing: unknown smoothing 'kalman'; choose one of fixed_lag, rts"),
    ({"pairs": 3}, "pairs: expected a table, got int 3"),
])
def test_unknown_keys_and_wrong_types_name_the_key(data, message):
    with pytest.raises(ConfigError) as info:
        from_dict(AnnotateConfig, data)
    assert str(info.value).startswith(message), str(info.value)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


@pytest.mark.parametrize("name, text, words", [
    ("bad.toml", "[matching]\nmatcher = 'sift'\nbogus = 1\n", ["bad.toml", "matching.bogus: unknown key"]),
    ("bad.json", '{"pairs": {"max_pairs": "many"}}', ["bad.json", "pairs.max_pairs: expected an integer"]),
    ("options.toml", "[matching]\nmatcher = 'sift'\nmatcher_options = { bogus = 1 }\n",
     ["matching", "unknown option bogus for matcher 'sift'", "ratio"]),  # was a TypeError traceback
    ("chain.toml", "processors = ['submap', 'frames', 'no-such-stage']\n", ["processors", "no-such-stage"]),
    ("broken.toml", "[matching\n", ["broken.toml", "not valid TOML"]),
    ("config.yaml", "matching: {}\n", ["config.yaml", ".toml or .json"]),
])
def test_a_bad_configuration_file_is_one_line_exit_2_and_no_output(drives, tmp_path, capsys, name, text, words):
    path = tmp_path / name
    path.write_text(text)
    out = tmp_path / "o.vpr.mcap"
    args = drives.annotate_args(drives.a, drives.b, out, "--config", str(path))
    capsys.readouterr()
    assert main(args) == 2
    line = _one_error_line(capsys)
    assert all(w in line for w in words), line
    assert not out.exists()


@pytest.mark.slow
def test_config_file_sets_the_run_and_options_override_it(drives, tmp_path):
    path = tmp_path / "run.toml"
    path.write_text(CONFIG)
    out = tmp_path / "o.vpr.mcap"
    args = ["annotate", str(drives.a), "--reference", str(drives.b), "-o", str(out), "--cache-dir",
            str(tmp_path / "cache"), "--config", str(path), "--seed", "8", "-q"]
    assert main(args) == 0
    cfg = from_dict(AnnotateConfig, json.loads(read_metadata(out, "vpr_mcap.annotate")["config"]))  # as recorded
    want = override(from_dict(AnnotateConfig, tomllib.loads(CONFIG)),
                    {"pairs.seed": 8, "cache_dir": tmp_path / "cache"})
    assert cfg == want  # every field as the file (orb is a named method; 'none' a detector: nothing to resolve)
    pairs = list(iter_pair_features(out))
    assert {p.method for p in pairs} == {"orb"} and max(p.n_keypoints_query for p in pairs) <= 300
    assert {t for t, *_ in messages(out) if t.startswith("/vpr/")} == {  # pair-image left out of the chain
        "/vpr/submap", "/vpr/detections", "/vpr/matches", "/vpr/pair_features"}


@pytest.mark.slow
def test_config_from_an_annotated_file_repeats_its_vpr_messages_byte_for_byte(drives, tmp_path, capsys):
    first = tmp_path / "first.vpr.mcap"
    toml = tmp_path / "run.toml"
    toml.write_text(CONFIG.replace('processors = ["submap", "frames", "detections", "matches", "pair-features"]\n', "")
                    .replace('matcher = "orb"', 'matcher = "auto"').replace('detector = "none"', 'detector = "auto"'))
    base = ["annotate", str(drives.a), "--reference", str(drives.b), "--cache-dir", str(tmp_path / "cache"), "-q"]
    assert main([*base, "-o", str(first), "--config", str(toml), "--matcher", "sift", "--max-pairs", "5"]) == 0
    again = tmp_path / "again.vpr.mcap"
    assert main([*base, "-o", str(again), "--config-from", str(first)]) == 0
    vpr = [m for m in messages(first) if m[0].startswith("/vpr/")]
    assert len({t for t, *_ in vpr}) == 5 and len([m for m in vpr if m[0] == "/vpr/pair_features"]) == 5
    assert [m for m in messages(again) if m[0].startswith("/vpr/")] == vpr  # topic, log time and bytes
    recorded = json.loads(read_metadata(first, "vpr_mcap.annotate")["config"])
    assert recorded["matching"]["matcher"] == "sift" and recorded["matching"]["detector"] in ("none", "yolo")
    # a drive has no record
    assert main([*base, "-o", str(tmp_path / "x.vpr.mcap"), "--config-from", str(drives.a)]) == 2
    assert "vpr_mcap.annotate" in _one_error_line(capsys)
