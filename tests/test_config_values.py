"""Every configuration value is checked where the configuration is built, and named by its dotted key (issue 18
items 4, 5 and 9): from a --config file, a --config-from recording or a command-line option, a bad value is one
line and exit status 2, before any work; a recording made elsewhere never sets this machine's paths.
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from pathlib import Path

import pytest

from tests.tiny_drives import tiny_drives
from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig
from vpr_mcap.annotate.config import ExecutorConfig
from vpr_mcap.annotate.run import recorded_config
from vpr_mcap.choices import ClassWeight, Condition, Executor, Precision, RansacMethod, Smoothing, VerifierKind, what
from vpr_mcap.cli import main
from vpr_mcap.config import INT64, ConfigError, from_dict, to_json
from vpr_mcap.demo import DemoConfig
from vpr_mcap.geometry.depth import DepthConfig
from vpr_mcap.geometry.smoothing import SmootherConfig
from vpr_mcap.io.plugins import ConvertConfig
from vpr_mcap.io.reader import copy_messages, copy_metadata, list_metadata
from vpr_mcap.io.sync import SyncConfig
from vpr_mcap.io.writer import McapWriter
from vpr_mcap.learn.train import TrainConfig
from vpr_mcap.matching import MatchingConfig
from vpr_mcap_converters.synthetic.config import SynthConfig


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    return tiny_drives(tmp_path_factory)


def one_error_line(capsys, *words: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    assert all(w in err[0] for w in words), (words, err[0])
    assert "Traceback" not in err[0]
    return err[0]


def annotate(drives, out: Path, *extra: str) -> list[str]:
    return drives.annotate_args(drives.a, drives.b, out, *extra)


# ---------------------------------------------------------------- --config: every bad value, one line naming the key

BAD_VALUES = [  # (TOML, the key the message names)
    ("[pairs]\npositives = -1", "pairs.positives"),
    ("[pairs]\nhard_negatives = -2", "pairs.hard_negatives"),
    ("[pairs]\nmax_pairs = 0", "pairs.max_pairs"),
    ("[pairs]\nquery_stride = 0", "pairs.query_stride"),
    ("[pairs]\npositive_radius_m = nan", "pairs.positive_radius_m"),
    ("[pairs]\nnegative_radius_m = inf", "pairs.negative_radius_m"),
    ("[pairs]\nmin_gap_s = -1.0", "pairs.min_gap_s"),
    ("[pairs]\ntimestamp_tolerance_ns = -1", "pairs.timestamp_tolerance_ns"),
    ("[pairs]\nseed = -1", "pairs.seed"),
    ("[pairs]\nseed = 9223372036854775808", "pairs.seed"),  # one more than int64 holds
    ("[matching]\nmax_side = 0", "matching.max_side"),
    ("[matching]\nbonnet_rows = -5", "matching.bonnet_rows"),
    ("[matching]\nransac_confidence = 5", "matching.ransac_confidence"),
    ("[matching]\nransac_threshold_px = 0", "matching.ransac_threshold_px"),
    ("[matching]\nransac_method = 'lmeds'", "matching.ransac_method"),
    ("[matching]\nprecision = 'fp16'", "matching.precision"),
    ("[matching]\nmatcher = ''", "matching.matcher"),
    ("[sync]\nsubmap_radius_m = 0", "sync.submap_radius_m"),
    ("[sync]\narc_step_m = -0.5", "sync.arc_step_m"),
    ("[sync]\nsmoothing = 'kalman'", "sync.smoothing"),
    ("[topics]\nimage = ''", "topics"),
    ("[topics]\ncamera = '/camera/image_raw'", "topics"),
    ("[sync]\nvehicle_frame = 3", "sync.vehicle_frame"),
    ("[sync.smoother]\nlag = 0", "sync.smoother.lag"),
    ("[sync.smoother]\nposition_std_m = -0.1", "sync.smoother.position_std_m"),
    ("[depth]\nmin_side_px = 4", "depth.min_side_px"),
    ("[depth]\nmax_depth_std_m = nan", "depth.max_depth_std_m"),
    ("[depth]\nmin_side_px = 9\nmax_side_px = 5", "depth.max_side_px"),
    ("processors = []", "processors"),
    ("processors = ['submap', 'frames', 'frames']", "processors"),
    ("frame_lru_size = 0", "frame_lru_size"),
    ("submap_max_points = -1", "submap_max_points"),
    ("[matching]\nmatcher_options = { a = " + "[" * 40 + "]" * 40 + " }", "matching.matcher_options.a"),
]


@pytest.mark.parametrize("toml, key", BAD_VALUES, ids=[k for _, k in BAD_VALUES])
def test_a_bad_value_in_a_config_file_is_one_line_naming_the_file_and_key(drives, tmp_path, capsys, toml, key):
    path = tmp_path / "run.toml"
    path.write_text(toml + "\n")
    out = tmp_path / "o.vpr.mcap"
    capsys.readouterr()
    assert main(annotate(drives, out, "--config", str(path))) == 2
    line = one_error_line(capsys, "run.toml", key + ":")
    assert not out.exists(), line


@pytest.mark.parametrize("content, words", [
    (b"[pairs]\nseed = 1 # caf\xe9\n", ["run.toml", "not UTF-8", "byte 22"]),
    (b"seed = " + b"1" * 5001 + b"\n", ["run.toml", "not valid TOML", "4300 digits"]),
    (b"a = " + b"[" * 100_000 + b"]" * 100_000 + b"\n", ["run.toml", "not valid TOML", "nested too deeply"]),
])
def test_a_config_file_that_cannot_be_read_is_one_line(drives, tmp_path, capsys, content, words):
    path = tmp_path / "run.toml"
    path.write_bytes(content)
    assert main(annotate(drives, tmp_path / "o.vpr.mcap", "--config", str(path))) == 2
    one_error_line(capsys, *words)


@pytest.mark.parametrize("content, words", [
    (b'{"pairs": {"seed": 1}, "x": "\xff"}', ["run.json", "not UTF-8"]),
    (b'{"pairs": {"seed": ' + b"1" * 5001 + b"}}", ["run.json", "not valid JSON", "4300 digits"]),
    (b'{"pairs": {"seed": ' + b"1" * 4000 + b"}}", ["run.json", "pairs.seed", "64 bits", "4000 digits"]),
    (b'{"processor_options": ' + b"[" * 100_000 + b"]" * 100_000 + b"}", ["run.json", "nested too deeply"]),
])
def test_a_json_config_file_that_cannot_be_read_is_one_line(drives, tmp_path, capsys, content, words):
    path = tmp_path / "run.json"
    path.write_bytes(content)
    assert main(annotate(drives, tmp_path / "o.vpr.mcap", "--config", str(path))) == 2
    one_error_line(capsys, *words)


# ---------------------------------------------------------------- --config-from: a recording is a received file


def recording(drives, path: Path, config: str | dict) -> Path:
    """A copy of the tiny annotated file whose recorded configuration is ``config`` (JSON text or a table)."""
    record = list_metadata(drives.annotated)["vpr_mcap.annotate"]
    with McapWriter(path) as writer:
        copy_messages(drives.annotated, writer, metadata=False)
        copy_metadata(drives.annotated, writer, skip=["vpr_mcap.annotate"])
        writer.add_metadata("vpr_mcap.annotate", {**record, "config": config if isinstance(config, str)
                                                  else json.dumps(config)})
    return path


@pytest.mark.parametrize("config, words", [
    ({"pairs": {"positives": -1}}, ["recorded configuration", "pairs.positives"]),
    ({"matching": {"ransac_confidence": 5}}, ["recorded configuration", "matching.ransac_confidence"]),
    ({"processors": []}, ["recorded configuration", "processors"]),
    ('{"pairs": {"seed": ' + "1" * 5001 + "}}", ["recorded configuration", "4300 digits"]),
    ('{"pairs": ' + "[" * 100_000 + "]" * 100_000 + "}", ["recorded configuration", "nested too deeply"]),
])
def test_a_bad_recorded_configuration_is_one_line(drives, tmp_path, capsys, config, words):
    source = recording(drives, tmp_path / "sent.vpr.mcap", config)
    out = tmp_path / "o.vpr.mcap"
    capsys.readouterr()
    assert main(annotate(drives, out, "--config-from", str(source))) == 2
    one_error_line(capsys, "sent.vpr.mcap", *words)
    assert not out.exists()


@pytest.mark.slow
def test_a_recording_never_sets_this_machines_paths(drives, tmp_path, monkeypatch):
    """The sender's cache folder and weights folders are not used, not even created: this machine's are."""
    elsewhere = tmp_path / "sender"
    sent = json.loads(list_metadata(drives.annotated)["vpr_mcap.annotate"]["config"])
    sent["cache_dir"] = str(elsewhere / "cache")
    sent["matching"]["matcher_options"] = {"weights_dir": str(elsewhere / "weights"), "ratio": 0.8}
    sent["matching"]["detector_options"] = {"weights": str(elsewhere / "weights" / "yolov8n.pt"), "download": True}
    sent["processor_options"] = {"submap": {"weights_dir": str(elsewhere / "w"), "every": 1}}
    source = recording(drives, tmp_path / "sent.vpr.mcap", sent)
    received = recorded_config(source)
    assert received.cache_dir is None  # this machine's default
    assert received.matching.matcher_options == {"ratio": 0.8}  # the method's parameter is taken
    assert received.matching.detector_options == {"weights": "yolov8n.pt"}  # by name, looked up here
    assert received.processor_options == {"submap": {"every": 1}}
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "here"))
    out = tmp_path / "o.vpr.mcap"
    sent["matching"]["detector_options"] = {}
    sent["matching"]["detector"] = "none"
    source = recording(drives, tmp_path / "sent2.vpr.mcap", sent)
    assert main(["annotate", str(drives.a), "--reference", str(drives.b), "-o", str(out), "--config-from",
                 str(source), "-q"]) == 0
    assert not elsewhere.exists()
    assert any((tmp_path / "here" / "vpr-mcap" / "frames").iterdir())  # the frames went to this machine's cache


# the configuration main (ea4ee8b) recorded for `annotate --matcher sift` with the default detector resolved to none
RECORDED_BEFORE = (
    '{"cache_dir": null, "depth": {"max_depth_std_m": 0.15, "max_side_px": 51, "min_depth_m": 0.1, "min_side_px": 3, '
    '"x_max_m": 0.2, "y_max_m": 0.2}, "frame_lru_size": 64, "matching": {"bonnet_rows": null, "detector": "none", '
    '"detector_options": {}, "device": "auto", "extractor": null, "extractor_options": {}, "matcher": "sift", '
    '"matcher_options": {}, "max_side": null, "precision": "fp32", "ransac_confidence": 0.999, "ransac_method": '
    '"magsac", "ransac_threshold_px": 1.0}, "pairs": {"hard_negatives": 1, "max_pairs": null, "min_gap_s": 30.0, '
    '"negative_radius_m": 10.0, "positive_radius_m": 3.0, "positives": 1, "query_stride": 1, "random_negatives": 1, '
    '"seed": 0, "timestamp_tolerance_ns": 1000000}, "processor_options": {}, "processors": ["submap", "frames", '
    '"detections", "matches", "pair-features", "pair-image"], "submap_max_points": 20000, "sync": {"arc_step_m": 0.5, '
    '"calibration_topic": "/stereo/centre/camera_info", "image_topic": "/stereo/centre/image", "lidar_topic": '
    '"/lms_front/points", "pose_topic": "/ins/pose", "smoother": {"accel_density": 1.0, "angle_std_rad": 0.0007, '
    '"angular_accel_density": 0.05, "lag": 50, "position_std_m": 0.025}, "smoothing": "fixed_lag", '
    '"submap_radius_m": 20.0, "tf_static_topic": "/tf_static", "vehicle_frame": "vehicle"}}')


def test_a_configuration_recorded_before_the_choices_were_enums_loads_and_records_the_same_strings():
    config = from_dict(AnnotateConfig, json.loads(RECORDED_BEFORE), received=True)
    assert config.sync.smoothing == "fixed_lag" and config.matching.ransac_method == "magsac"
    # recorded before the roles: its topic keys were vpr-mcap's own topics, which the role finder takes anyway
    assert config.topics == {} and config.sync.vehicle_frame == ""
    now = json.loads(to_json(config))
    before = json.loads(RECORDED_BEFORE)
    for key in ("calibration_topic", "image_topic", "lidar_topic", "pose_topic", "tf_static_topic", "vehicle_frame"):
        before["sync"].pop(key)
    now["sync"].pop("vehicle_frame")
    assert now.pop("topics") == {} and now.pop("annotation_encoding") == "auto"
    assert now == before  # every other value as recorded, the same strings
    assert to_json(from_dict(AnnotateConfig, json.loads(to_json(config)), received=True)) == to_json(config)


def test_a_configuration_recorded_before_the_roles_keeps_a_topic_it_named():
    before = json.loads(RECORDED_BEFORE)
    before["sync"]["lidar_topic"] = "/ldmrs/points"
    config = from_dict(AnnotateConfig, before, received=True)
    assert config.topics == {"lidar": "/ldmrs/points"}


# ---------------------------------------------------------------- options: the message names the option and the key


@pytest.mark.parametrize("args, words", [
    (["--positive-radius", "nan"], ["'--positive-radius'", "pairs.positive_radius_m", "finite"]),
    (["--seed", "-1"], ["'--seed'", "pairs.seed", "at least 0"]),
    (["--max-side", "0"], ["'--max-side'", "matching.max_side"]),
    (["--negative-radius", "1"], ["'--negative-radius'", "pairs.negative_radius_m", "positive_radius_m"]),
    (["--workers", "0"], ["'--workers'", "workers: must be at least 1"]),
    (["--executor", "ray", "--cpus-per-worker", "0"], ["'--cpus-per-worker'", "cpus_per_worker"]),
    (["--smoothing", "kalman"], ["'--smoothing'", "unknown smoothing 'kalman'; choose one of fixed_lag, rts, none"]),
    (["--ransac", "lmeds"], ["'--ransac'", "unknown ransac method 'lmeds'; choose one of magsac, paper"]),
    (["--seed", "1" * 5001], ["'--seed'", "integer"]),
    (["--seed", "1" * 30], ["'--seed'", "pairs.seed: must fit in 64 bits"]),
])
def test_a_bad_annotate_option_names_its_option_and_key(drives, tmp_path, capsys, args, words):
    out = tmp_path / "o.vpr.mcap"
    assert main(annotate(drives, out, *args)) == 2
    line = one_error_line(capsys, *words)
    assert "--positive-radius/--negative-radius" not in line
    assert not out.exists()


def test_an_option_over_a_config_file_is_reported_as_the_option(drives, tmp_path, capsys):
    path = tmp_path / "run.toml"
    path.write_text("[pairs]\nseed = 3\n")
    assert main(annotate(drives, tmp_path / "o.vpr.mcap", "--config", str(path), "--seed", "-4")) == 2
    one_error_line(capsys, "'--seed'", "pairs.seed: must be at least 0, not -4")


@pytest.mark.parametrize("args, words", [
    (["synth", "--frames", "0"], ["'--frames'", "frames: must be at least 1"]),
    (["synth", "--camera-hz", "0"], ["'--camera-hz'", "camera_hz"]),
    (["synth", "--speed", "inf"], ["'--speed'", "speed: must be a finite number"]),
    (["synth", "--velodyne-hz", "-1"], ["'--velodyne-hz'", "velodyne_hz"]),
    (["synth", "--image-size", "7x5"], ["'--image-size'", "image_size"]),
    (["synth", "--seed", "100001"], ["'--seed'", "seed: must be at most 100000"]),
    (["synth", "--condition", "dusk"], ["'--condition'", "unknown condition 'dusk'; choose one of day, night"]),
    (["demo", "--frames", "3"], ["'--frames'", "frames: must be at least 8"]),
    (["demo", "--workers", "0"], ["'--workers'", "workers"]),
    (["demo", "--precision", "fp16"], ["'--precision'", "unknown precision 'fp16'"]),
    (["demo", "--image-size", "320x241"], ["'--image-size'", "image_size"]),
])
def test_bad_synth_and_demo_options_are_refused_before_anything_is_written(tmp_path, capsys, args, words):
    out = tmp_path / "out"
    assert main([*args, "-o", str(out)]) == 2
    one_error_line(capsys, *words)
    assert not out.exists()


@pytest.mark.parametrize("args, words", [
    (["--target-precision", "2"], ["'--target-precision'", "target_precision: must be at most 1"]),
    (["--learning-rate", "0"], ["'--learning-rate'", "learning_rate"]),
    (["--max-depth", "0"], ["'--max-depth'", "max_depth"]),
    (["--C", "nan"], ["'--C'", "C: must be a finite number"]),
    (["--kind", "tree"], ["'--kind'", "unknown verifier kind 'tree'; choose one of svm, logistic, gbm"]),
])
def test_bad_train_options_name_their_key(drives, tmp_path, capsys, args, words):
    out = tmp_path / "m.json"
    assert main(["train", str(drives.parquet), "-o", str(out), "--method", "sift+icp", *args]) == 2
    one_error_line(capsys, *words)
    assert not out.exists()


@pytest.mark.parametrize("command, words", [
    (["convert", "{src}", "--crop-bottom", "-1"], ["'--crop-bottom'", "crop_bottom"]),
    (["convert", "{src}", "--workers", "-1"], ["'--workers'", "workers"]),
    (["convert", "{src}", "--start", "5", "--end", "2"], ["'--end'", "end_s: must be after start_s"]),
    (["convert", "{src}", "--sensors", ","], ["'--sensors'", "sensors: must not be empty"]),
    (["submap", "{a}", "--radius", "0"], ["'--radius'", "submap_radius_m"]),
    (["submap", "{a}", "--radius", "nan"], ["'--radius'", "submap_radius_m: must be a finite number"]),
    (["export", "{annotated}", "--list-name", ""], ["'--list-name'", "pair_list: must not be empty"]),
    (["reproduce-ee5346", "{root}", "--C", "-1"], ["'--C'", "C: must be > 0"]),
    (["reproduce-ee5346", "{root}", "--protocol", "bogus"], ["'--protocol'", "unknown protocol 'bogus'; choose one of "
                                                                             "paper, cross"]),
])
def test_every_command_names_the_key_of_a_bad_option(drives, tmp_path, capsys, command, words):
    where = {"{src}": str(drives.src_a), "{a}": str(drives.a), "{annotated}": str(drives.annotated),
             "{root}": str(drives.root)}
    out = tmp_path / "out"
    assert main([where.get(c, c) for c in command] + ["-o", str(out)]) == 2
    one_error_line(capsys, *words)
    assert not out.exists()


# ---------------------------------------------------------------- every configuration class refuses what it cannot use

CONFIGS = [AnnotateConfig, MatchingConfig, PairSelectionConfig, SyncConfig, SmootherConfig, DepthConfig, ExecutorConfig,
           TrainConfig, DemoConfig, ConvertConfig, SynthConfig]


def _numbers(cls) -> list[tuple[str, type, dict]]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        tp = next((a for a in typing.get_args(hints[f.name]) if a is not type(None)), hints[f.name])
        if tp in (int, float):
            out.append((f.name, tp, dict(f.metadata)))
    return out


@pytest.mark.parametrize("cls", CONFIGS, ids=[c.__name__ for c in CONFIGS])
def test_every_number_field_refuses_what_no_run_can_use(cls):
    """NaN and infinity for every float, more than 64 bits for every integer, each declared limit crossed."""
    for name, tp, limits in _numbers(cls):
        bad = [math.nan, math.inf, -math.inf] if tp is float else [INT64 + 1, -INT64 - 2]
        bad += [limits[k] - 1 for k in ("ge",) if k in limits] + [limits[k] for k in ("gt", "lt") if k in limits]
        bad += [limits["le"] + 1 for _ in [0] if "le" in limits]
        for value in bad:
            with pytest.raises(ConfigError) as info:
                cls(**{name: tp(value) if tp is float else int(value)})
            assert info.value.key == name, (cls.__name__, name, value, str(info.value))


CHOICES = [(SyncConfig, "smoothing", Smoothing), (MatchingConfig, "precision", Precision),
           (MatchingConfig, "ransac_method", RansacMethod), (ExecutorConfig, "executor", Executor),
           (TrainConfig, "kind", VerifierKind), (TrainConfig, "class_weight", ClassWeight),
           (SynthConfig, "condition", Condition)]


@pytest.mark.parametrize("cls, name, enum", CHOICES, ids=[f"{c.__name__}.{n}" for c, n, _ in CHOICES])
def test_every_choice_field_is_its_enum_and_refuses_an_unknown_value(cls, name, enum):
    """One source of truth: the field's type is the enum the command line lists; strings load as its members and
    are written back as the same strings."""
    assert typing.get_type_hints(cls)[name] in (enum, enum | None)
    default = getattr(cls(), name)
    assert default is None or isinstance(default, enum)
    with pytest.raises(ConfigError, match=f"^{name}: unknown {what(enum)} 'bogus'; choose one of "
                                          + ", ".join(m.value for m in enum) + "$"):
        cls(**{name: "bogus"})
    last = list(enum)[-1]
    made = cls(**{name: last.value})
    assert getattr(made, name) is last and json.loads(to_json(made))[name] == last.value
