"""Messages that cannot be used (issue 18 class 3) and results that would be silently wrong (class 4), through
the real commands on real MCAP files written with the project's own writer: each bad message is skipped with
a warning naming its file, topic and log time, counted in the summary line and the output's
``vpr_mcap.problems`` record (``--strict``: exit 2 with that line, no output); a pose track that repeats a
stamp or steps back is made strictly increasing and split; a calibration that does not fit its image is
refused; a drive without LiDAR is said to be one before the work. Inputs are byte-identical afterwards."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.tiny_drives import tiny_drives
from vpr_mcap import messages
from vpr_mcap.annotate.executors import PassExecutor
from vpr_mcap.cli import main
from vpr_mcap.contract import TOPIC_PAIR_FEATURES
from vpr_mcap.io.reader import RawMessage, copy_metadata, iter_messages, iter_raw_messages, read_metadata
from vpr_mcap.io.writer import McapWriter

IMAGE, CALIBRATION, LIDAR, POSE, TF_STATIC = ("/stereo/centre/image", "/stereo/centre/camera_info",
                                              "/lms_front/points", "/ins/pose", "/tf_static")
Change = Callable[[int, RawMessage, object], list[RawMessage] | None]  # (index on its topic, raw, decoded)


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    return tiny_drives(tmp_path_factory)


def decoded(raw: RawMessage):
    message = getattr(messages, raw.schema.name.rsplit(".", 1)[-1])()
    message.ParseFromString(raw.data)
    return message


def with_data(raw: RawMessage, message=None, data: bytes | None = None, log_time_ns: int | None = None) -> RawMessage:
    t = raw.log_time_ns if log_time_ns is None else log_time_ns
    return dataclasses.replace(raw, data=message.SerializeToString() if data is None else data, log_time_ns=t,
                               publish_time_ns=t)


def tampered(src: Path, dst: Path, changes: dict[str, Change]) -> Path:
    """A copy of ``src`` (a valid MCAP, every record kept) where ``changes[topic](i, raw, msg)`` replaces the
    i-th message of a topic by the messages it returns (None: unchanged)."""
    seen: dict[str, int] = {}
    with McapWriter(dst) as writer:
        copy_metadata(src, writer)
        for raw in iter_raw_messages(src):
            i = seen[raw.topic] = seen.get(raw.topic, -1) + 1
            out = changes[raw.topic](i, raw, decoded(raw)) if raw.topic in changes else None
            for r in [raw] if out is None else out:
                writer.write_raw(r)
    return dst


def the_error(err: str) -> str:
    """The one ``error:`` line of a failed run, which ends it (before it only the lines saying what the run chose,
    ``matcher: ...``, ``detector: ...``: no warning, no traceback)."""
    lines = err.strip().splitlines()
    assert [x for x in lines if x.startswith("error:")] == lines[-1:], lines
    assert not [x for x in lines if x.startswith(("warning:", "Traceback"))], lines
    return lines[-1]


def digest(*paths: Path) -> list[str]:
    return [hashlib.sha256(p.read_bytes()).hexdigest() for p in paths]


def features(path: Path) -> list:
    return [m for _, _, m in iter_messages(path, [TOPIC_PAIR_FEATURES])]


def vpr_messages(path: Path) -> list[tuple[str, int, bytes]]:
    return [(r.topic, r.log_time_ns, r.data) for r in iter_raw_messages(path) if r.topic.startswith("/vpr/")]


def problems_record(path: Path) -> dict:
    record = read_metadata(path, "vpr_mcap.problems")
    return {k: (json.loads(v) if k.endswith(("_by_topic", "_why", "_indexes", "stages_off", "first_problem")) else v)
            for k, v in record.items()}


def annotate_args(drives, query: Path, reference: Path, out: Path, *extra: str) -> list[str]:
    """The tiny drives' annotate command with a frame cache of the test's own (beside ``out``): the session's
    cache stays as the clean runs left it, for the tests that damage its entries."""
    args = drives.annotate_args(query, reference, out, *extra)
    args[args.index("--cache-dir") + 1] = str(out.parent / "cache")
    return args


def annotate(drives, query: Path, out: Path, *extra: str, reference: Path | None = None) -> int:
    return main(annotate_args(drives, query, reference or drives.b, out, *extra))


def image_index_with_pairs(drives) -> tuple[int, int, int]:
    """(index on the image topic, log time, pairs) of a query frame of the clean run that has pairs."""
    times = [r.log_time_ns for r in iter_raw_messages(drives.a, [IMAGE])]
    counts: dict[int, int] = {}
    for f in features(drives.annotated):
        counts[f.query_timestamp] = counts.get(f.query_timestamp, 0) + 1
    t = max(counts, key=lambda k: (counts[k], k))
    return times.index(t), t, counts[t]


def tiny_jpeg() -> bytes:
    ok, buf = cv2.imencode(".jpg", np.full((1, 1, 3), 128, np.uint8))
    return buf.tobytes()


BAD_IMAGES = {  # name -> (what the message holds, the reason said)
    "empty": (lambda m: setattr(m, "data", b"") or m, "empty 'jpeg' image (0 bytes)"),
    "undecodable": (lambda m: setattr(m, "data", b"\xff\xd8\xff\xe0 not a jpeg at all") or m,
                    "cannot decode 'jpeg' image of 22 bytes"),
    "1x1": (lambda m: setattr(m, "data", tiny_jpeg()) or m,
            "image is 1x1 px, smaller than the 32 px a side the extractors need"),
    "protobuf": (None, "its foxglove.CompressedImage bytes do not parse"),
}


@pytest.mark.parametrize("kind", list(BAD_IMAGES))
@pytest.mark.slow
def test_a_bad_query_image_is_skipped_with_its_pairs_and_with_strict_is_an_error(drives, tmp_path, capsys, kind):
    index, t, n_pairs = image_index_with_pairs(drives)
    make, reason = BAD_IMAGES[kind]
    change = (lambda i, raw, m: [with_data(raw, data=b"\xff\xff\xff\xff\x0f")] if i == index else None) \
        if make is None else (lambda i, raw, m: [with_data(raw, make(m))] if i == index else None)
    drive = tampered(drives.a, tmp_path / "a.mcap", {IMAGE: change})
    before = digest(drive, drives.b)
    out = tmp_path / "a.vpr.mcap"
    capsys.readouterr()
    assert annotate(drives, drive, out) == 0
    err = capsys.readouterr().err
    warning = f"warning: {drive}: {IMAGE} at {t} ns: {reason}"
    assert [line for line in err.splitlines() if line.startswith("warning:")] == [
        next(line for line in err.splitlines() if line.startswith(warning))]
    assert err.splitlines()[-1].endswith(f"; 1 message skipped (a.mcap {IMAGE} 1), {n_pairs} pair"
                                         f"{'s' * (n_pairs > 1)} dropped ({n_pairs} query frame skipped)")
    got, clean = features(out), features(drives.annotated)
    assert len(got) == len(clean) - n_pairs and t not in {f.query_timestamp for f in got}
    # the other pairs are the clean run's, pair for pair
    assert [f.SerializeToString() for f in got] == [f.SerializeToString() for f in clean if f.query_timestamp != t]
    record = problems_record(out)
    assert record["messages_skipped"] == "1" and record["skipped_by_topic"] == {str(drive): {IMAGE: 1}}
    assert record["pairs_dropped"] == str(n_pairs) and record["pairs_dropped_why"] == {"query frame skipped": n_pairs}
    assert sorted(record["pairs_dropped_indexes"]) == sorted(f.pair_index for f in clean if f.query_timestamp == t)
    assert digest(drive, drives.b) == before
    # --strict: the same line as an error, exit 2, nothing written
    strict = tmp_path / "strict.vpr.mcap"
    assert annotate(drives, drive, strict, "--strict") == 2
    assert the_error(capsys.readouterr().err).startswith(f"error: {drive}: {IMAGE} at {t} ns: {reason}")
    assert not strict.exists() and not list(tmp_path.glob(".strict*")) and digest(drive, drives.b) == before


@pytest.mark.slow
def test_a_bad_reference_image_drops_the_pairs_that_need_it(drives, tmp_path, capsys):
    clean = features(drives.annotated)
    t = max({f.reference_timestamp for f in clean}, key=lambda r: sum(f.reference_timestamp == r for f in clean))
    n = sum(f.reference_timestamp == t for f in clean)
    index = [r.log_time_ns for r in iter_raw_messages(drives.b, [IMAGE])].index(t)
    reference = tampered(drives.b, tmp_path / "b.mcap",
                         {IMAGE: lambda i, raw, m: ([with_data(raw, data=b"\xff\xff\xff\xff\x0f")]
                                                    if i == index else None)})
    out = tmp_path / "a.vpr.mcap"
    capsys.readouterr()
    assert annotate(drives, drives.a, out, reference=reference) == 0
    err = capsys.readouterr().err
    assert f"warning: {reference}: {IMAGE} at {t} ns: its foxglove.CompressedImage bytes do not parse" in err
    assert f"{n} pair{'s' * (n > 1)} dropped ({n} reference frame skipped)" in err.splitlines()[-1]
    assert [f.SerializeToString() for f in features(out)] == [f.SerializeToString() for f in clean
                                                              if f.reference_timestamp != t]


def _cloud(change: Callable[[object], object]) -> Change:
    return lambda i, raw, m: [with_data(raw, change(m))] if i == 40 else None


def _stride(m):
    m.point_stride = 7
    return m


def _field_type(m):
    m.fields[0].type = 99
    return m


def _no_xyz(m):
    for f in m.fields:
        f.name = f.name.upper()
    return m


def _cloud_pose(m):
    m.pose.position.x = float("inf")
    return m


def _all_nan(m):
    m.data = np.full(len(m.data) // 4, np.nan, "<f4").tobytes()
    return m


def _some_nan(m):
    values = np.frombuffer(m.data, "<f4").copy()
    values[[0, 4 * 5 + 1]] = [np.nan, np.inf]  # x of point 0, y of point 5 (fields x, y, z, reflectance)
    m.data = values.tobytes()
    return m


BAD_CLOUDS = {
    "stride": (_stride, "point_stride 7 is shorter than its fields, which end at byte 16", "skipped"),
    "field-type": (_field_type, "point cloud field of unknown numeric type: x (type 99)", "skipped"),
    "no-xyz": (_no_xyz, "lacks x/y/z fields", "skipped"),
    "non-finite-pose": (_cloud_pose, "non-finite position (inf, 0, 0)", "skipped"),
    "all-nan": (_all_nan, "none of its", "skipped"),
    "some-nan": (_some_nan, "2 of its", "repaired"),
}


@pytest.mark.parametrize("kind", list(BAD_CLOUDS))
@pytest.mark.slow
def test_a_bad_point_cloud_is_skipped_or_repaired_through_annotate_submap_and_view(drives, tmp_path, capsys, kind):
    change, reason, outcome = BAD_CLOUDS[kind]
    drive = tampered(drives.a, tmp_path / "a.mcap", {LIDAR: _cloud(change)})
    t = [r.log_time_ns for r in iter_raw_messages(drive, [LIDAR])][40]
    before = digest(drive)
    counted = f"1 message skipped (a.mcap {LIDAR} 1)" if outcome == "skipped" else \
        f"0 messages skipped, 1 repaired (a.mcap {LIDAR} 1)"
    for args, out in ((annotate_args(drives, drive, drives.b, tmp_path / "a.vpr.mcap"), tmp_path / "a.vpr.mcap"),
                      (["submap", str(drive), "-o", str(tmp_path / "s.mcap")], tmp_path / "s.mcap")):
        capsys.readouterr()
        assert main(args) == 0, args[0]
        err = capsys.readouterr().err
        warnings = [line for line in err.splitlines() if line.startswith("warning:")]
        assert len(warnings) == 1 and warnings[0].startswith(f"warning: {drive}: {LIDAR} at {t} ns: ") and \
            reason in warnings[0] and warnings[0].endswith("skipped" if outcome == "skipped" else "the rest used")
        assert counted in err.splitlines()[-1]
        record = problems_record(out)
        key = "skipped_by_topic" if outcome == "skipped" else "repaired_by_topic"
        assert record[key] == {str(drive): {LIDAR: 1}}
        assert main([*args, "--strict", "-o", str(tmp_path / "strict.mcap")]) == 2
        line = the_error(capsys.readouterr().err)
        assert line.startswith(f"error: {drive}: {LIDAR} at {t} ns: ") and reason in line
        assert not (tmp_path / "strict.mcap").exists()
    pytest.importorskip("rerun")
    if kind in ("stride", "field-type", "no-xyz", "non-finite-pose"):  # the viewer cannot read these; NaNs it draws not
        assert main(["view", str(drive), "-o", str(tmp_path / "v.rrd")]) == 0
        err = capsys.readouterr().err
        assert f"warning: {drive}: {LIDAR} at {t} ns: " in err and f"1 message skipped (a.mcap {LIDAR} 1)" in err
        assert main(["view", str(drive), "-o", str(tmp_path / "strict.rrd"), "--strict"]) == 2
        assert not (tmp_path / "strict.rrd").exists()
    assert digest(drive) == before


def _pose(change: Callable[[object], None]) -> Change:
    def apply(i, raw, m):
        if i != 80:
            return None
        change(m.pose)
        return [with_data(raw, m)]
    return apply


@pytest.mark.parametrize("kind, change, reason", [
    ("nan-position", lambda p: setattr(p.position, "x", float("nan")), "non-finite position (nan, "),
    ("inf-quaternion", lambda p: setattr(p.orientation, "w", float("inf")), "non-finite orientation (quaternion"),
    ("zero-quaternion", lambda p: [setattr(p.orientation, k, 0.0) for k in "xyzw"],
     "orientation is no rotation (quaternion of length 0)"),
])
@pytest.mark.slow
def test_a_non_finite_pose_is_skipped(drives, tmp_path, capsys, kind, change, reason):
    drive = tampered(drives.a, tmp_path / "a.mcap", {POSE: _pose(change)})
    t = [r.log_time_ns for r in iter_raw_messages(drive, [POSE])][80]
    capsys.readouterr()
    out = tmp_path / "a.vpr.mcap"
    assert annotate(drives, drive, out) == 0
    err = capsys.readouterr().err
    assert f"warning: {drive}: {POSE} at {t} ns: {reason}" in err and err.count("warning:") == 1
    assert f"1 message skipped (a.mcap {POSE} 1)" in err.splitlines()[-1]
    assert len(features(out)) == len(features(drives.annotated))
    assert problems_record(out)["skipped_by_topic"] == {str(drive): {POSE: 1}}


@pytest.mark.slow
def test_a_pose_in_another_frame_is_skipped_not_the_drive(drives, tmp_path, capsys):
    def other_frame(i, raw, m):
        if i != 80:
            return None
        m.frame_id = "world"
        return [with_data(raw, m)]

    drive = tampered(drives.a, tmp_path / "a.mcap", {POSE: other_frame})
    t = [r.log_time_ns for r in iter_raw_messages(drive, [POSE])][80]
    capsys.readouterr()
    assert annotate(drives, drive, tmp_path / "a.vpr.mcap") == 0
    assert (f"warning: {drive}: {POSE} at {t} ns: pose in frame 'world', the track's samples are in 'map'; skipped"
            in capsys.readouterr().err)


@pytest.mark.slow
def test_a_repeated_pose_stamp_is_dropped_and_changes_nothing(drives, tmp_path, capsys):
    """The same INS sample recorded twice: the second is dropped, so the output is the clean run's."""
    drive = tampered(drives.a, tmp_path / "a.mcap", {POSE: lambda i, raw, m: [raw, raw] if i == 80 else None})
    t = [r.log_time_ns for r in iter_raw_messages(drives.a, [POSE])][80]
    out = tmp_path / "a.vpr.mcap"
    capsys.readouterr()
    assert annotate(drives, drive, out) == 0
    err = capsys.readouterr().err
    assert f"warning: {drive}: {POSE} at {t} ns: repeats the time of the sample before it; skipped" in err
    assert vpr_messages(out) == vpr_messages(drives.annotated)
    assert annotate(drives, drive, tmp_path / "strict.vpr.mcap", "--strict") == 2
    assert the_error(capsys.readouterr().err) == (f"error: {drive}: {POSE} at {t} ns: repeats the time of the sample "
                                               "before it")


@pytest.mark.slow
def test_a_backward_step_of_the_ins_clock_splits_the_track(drives, tmp_path, capsys):
    """Samples 80-89 stamped and recorded 0.3 s early (in file order, after sample 79): they are dropped, the track
    is split between sample 79 and sample 90, and the image and scans in between have no pose and are skipped. (The
    track is ordered by the samples' own stamps, as a robot's clock gives them; a log time alone that steps back
    is the recorder's, and changes nothing.)"""
    poses = [r.log_time_ns for r in iter_raw_messages(drives.a, [POSE])]

    def early(i, raw, m):
        if not 80 <= i < 90:
            return None
        m.timestamp.FromNanoseconds(m.timestamp.ToNanoseconds() - 300_000_000)
        return [with_data(raw, m, log_time_ns=raw.log_time_ns - 300_000_000)]

    drive = tampered(drives.a, tmp_path / "a.mcap", {POSE: early})
    gap = (poses[79], poses[90])
    images = [t for t in (r.log_time_ns for r in iter_raw_messages(drive, [IMAGE])) if gap[0] < t < gap[1]]
    scans = [t for t in (r.log_time_ns for r in iter_raw_messages(drive, [LIDAR])) if gap[0] < t < gap[1]]
    assert images and scans
    out = tmp_path / "a.vpr.mcap"
    capsys.readouterr()
    assert annotate(drives, drive, out) == 0
    err = capsys.readouterr().err
    assert (f"warning: {drive}: {POSE} at {poses[80] - 300_000_000} ns: time steps back 0.280 s (the sample before is "
            f"at {gap[0]} ns): the track is split there, the samples up to {gap[0]} ns are dropped, no pose between "
            f"{gap[0]} and {gap[1]} ns; 10 skipped") in err
    for t in images:
        assert (f"warning: {drive}: {IMAGE} at {t} ns: no pose: it lies between {POSE} samples at {gap[0]} and "
                f"{gap[1]} ns, where the track is split (its clock stepped back); skipped") in err
    record = problems_record(out)
    assert record["skipped_by_topic"][str(drive)] == {POSE: 10, IMAGE: len(images), LIDAR: len(scans)}
    assert not {f.query_timestamp for f in features(out)} & set(images)
    assert annotate(drives, drive, tmp_path / "strict.vpr.mcap", "--strict") == 2
    assert "time steps back 0.280 s" in capsys.readouterr().err


# ---------------------------------------------------------------- class 4: silently wrong results, refused


def _calibration(change: Callable[[object], None], only: int | None = None) -> Change:
    def apply(i, raw, m):
        if only is not None and i != only:
            return None
        change(m)
        return [with_data(raw, m)]
    return apply


def _set_k(m, index: int, value: float) -> None:
    K = list(m.K)
    K[index] = value
    del m.K[:]
    m.K.extend(K)


@pytest.mark.parametrize("kind, change, only, words", [
    ("size", lambda m: (setattr(m, "width", 320), setattr(m, "height", 240)), None,
     f"{CALIBRATION} is for a 320x240 image, but the {IMAGE} image at {{t}} ns is 160x120: a calibration must "
     "describe the image as stored"),
    ("size-of-one", lambda m: (setattr(m, "width", 320), setattr(m, "height", 240)), 3,
     f"{CALIBRATION} is for a 320x240 image, but the {IMAGE} image at {{t}} ns is 160x120"),
    ("negative-focal", lambda m: _set_k(m, 0, -120.0), 3, f"{CALIBRATION} at {{t}} ns: focal length fx=-120"),
    ("zero-focal", lambda m: _set_k(m, 4, 0.0), None, f"{CALIBRATION} at {{t}} ns: focal length fx="),
    ("nan-principal-point", lambda m: _set_k(m, 2, float("nan")), None,
     f"{CALIBRATION} at {{t}} ns: K has a non-finite"),
    ("negative-principal-point", lambda m: _set_k(m, 5, -3.0), None,
     f"{CALIBRATION} at {{t}} ns: principal point (") ,
    ("no-size", lambda m: (setattr(m, "width", 0), setattr(m, "height", 0)), None,
     f"{CALIBRATION} at {{t}} ns: calibration size is 0x0"),
])
@pytest.mark.slow
def test_a_calibration_that_cannot_be_right_is_refused(drives, tmp_path, capsys, kind, change, only, words):
    drive = tampered(drives.a, tmp_path / "a.mcap", {CALIBRATION: _calibration(change, only)})
    t = [r.log_time_ns for r in iter_raw_messages(drive, [CALIBRATION])][only or 0]
    before = digest(drive)
    out = tmp_path / "a.vpr.mcap"
    capsys.readouterr()
    assert annotate(drives, drive, out) == 2
    assert the_error(capsys.readouterr().err).startswith(f"error: {drive}: {words.format(t=t)}")
    assert not out.exists() and not list(tmp_path.glob(".a.vpr*")) and digest(drive) == before


@pytest.mark.slow
def test_a_drive_without_lidar_is_said_once_before_the_work_and_recorded(drives, tmp_path, capsys):
    # both LiDARs gone (without the LMS the LD-MRS is the drive's LiDAR: the role takes any point-cloud topic)
    drive = tampered(drives.a, tmp_path / "a.mcap", {LIDAR: lambda i, raw, m: [], "/ldmrs/points": lambda i, r, m: []})
    out = tmp_path / "a.vpr.mcap"
    capsys.readouterr()
    assert main(annotate_args(drives, drive, drives.b, out, "--verbose")) == 0
    lines = capsys.readouterr().err.splitlines()
    said = (f"warning: {drive}: no LiDAR topic: no frame gets 3-D points, so matched ICP cannot run (norm_t_m "
            "and sum_euler_deg empty, icp_status too_few_pairs on every pair)")
    assert lines.count(said) == 1 and lines.index(said) < next(i for i, x in enumerate(lines) if x.startswith("wrote "))
    assert problems_record(out)["stages_off"] == [said.removeprefix("warning: ")]
    assert {s.icp_status for f in features(out) for s in f.stages} == {"too_few_pairs"}


# ---------------------------------------------------------------- class 7: bounded whatever the pairs of a frame


class CountingExecutor(PassExecutor):
    """The inline executor, counting the pair jobs that exist and have not been collected yet."""

    def __init__(self) -> None:
        super().__init__()
        self.outstanding = self.most = 0

    def verify(self, *args):
        job = super().verify(*args)
        self.outstanding += 1
        self.most = max(self.most, self.outstanding)
        compute = job.result

        def result():
            self.outstanding -= 1
            return compute()

        job.result = result
        return job


@pytest.mark.slow
def test_a_query_frame_with_many_pairs_is_matched_a_window_at_a_time_and_drawn_capped(drives, tmp_path_factory):
    from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig
    from vpr_mcap.annotate import annotate as annotate_drive
    from vpr_mcap.annotate.draw import DRAWN_PAIRS
    from vpr_mcap.io.codecs import decode_image
    from vpr_mcap.io.plugins import convert
    from vpr_mcap.matching import MatchingConfig
    from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

    root = tmp_path_factory.mktemp("many_pairs")
    folder = write_traversal(root / "src", SynthConfig(frames=40, seed=3, lateral_offset=0.5, margin_m=10.0,
                                                       image_size=(160, 120), camera_hz=16.0))
    reference = root / "long.mcap"
    convert(folder, reference)
    q = [r.log_time_ns for r in iter_raw_messages(drives.a, [IMAGE])]
    refs = [r.log_time_ns for r in iter_raw_messages(reference, [IMAGE])]
    lines = [(q[2], r) for r in refs] + [(q[4], r) for r in refs[:3]]
    pairs = root / "pairs.csv"
    pairs.write_text("query_timestamp,reference_timestamp\n" + "".join(f"{a},{b}\n" for a, b in lines))
    executor = CountingExecutor()
    cfg = AnnotateConfig(matching=MatchingConfig(matcher="sift", detector="none"), cache_dir=root / "cache",
                         pairs=PairSelectionConfig(positive_radius_m=3, negative_radius_m=10))
    out = root / "a.vpr.mcap"
    report = annotate_drive(drives.a, out, reference, pairs, config=cfg, executor=executor)
    assert report.n_pairs == len(lines) == len(features(out)) == 43
    assert [f.pair_index for f in sorted(features(out), key=lambda f: f.pair_index)] == list(range(43))
    assert 0 < executor.most <= 16  # MatchesProcessor's window: never all 40 pairs of the frame at once
    images = {t: decode_image(m) for _, t, m in iter_messages(out, ["/vpr/pair_image"])}
    texts = {t: [x.text for x in m.texts] for _, t, m in iter_messages(out, ["/vpr/matches"])}
    # one size a run (a viewer keeps one image): the frame of 3 pairs has black rows for the other drawn ones
    assert images[q[2]].shape[0] == images[q[4]].shape[0] == DRAWN_PAIRS * 120 + 28
    assert images[q[4]][3 * 120:DRAWN_PAIRS * 120].max() < 40  # black, to JPEG rounding
    assert len(texts[q[2]]) == DRAWN_PAIRS + 1 and texts[q[2]][0].startswith("pair 1/40:")
    assert texts[q[2]][-1] == f"pairs 1-{DRAWN_PAIRS} of 40 drawn; every pair is on /vpr/pair_features"
    assert len(texts[q[4]]) == 3 and texts[q[4]][2].startswith("pair 3/3:")
    # the frame's pair features are spread over its time to the next image, in pair-list order
    times = sorted(t for t, f in ((t, f) for _, t, f in iter_messages(out, [TOPIC_PAIR_FEATURES]))
                   if f.query_timestamp == q[2])
    assert times[0] == q[2] and times[-1] < q[3] and len(set(times)) == 40


@pytest.mark.slow
def test_export_skips_pair_features_that_do_not_parse_and_says_which_pairs_annotate_dropped(drives, tmp_path, capsys):
    import pyarrow.parquet as pq

    from vpr_mcap.learn.schema import SCHEMA

    index, t, n_pairs = image_index_with_pairs(drives)
    drive = tampered(drives.a, tmp_path / "a.mcap",
                     {IMAGE: lambda i, raw, m: [with_data(raw, data=b"\xff\xff\xff\xff\x0f")] if i == index else None})
    annotated = tmp_path / "a.vpr.mcap"
    assert annotate(drives, drive, annotated) == 0
    first = features(annotated)[0]
    garbled = tampered(annotated, tmp_path / "garbled.vpr.mcap", {
        TOPIC_PAIR_FEATURES: lambda i, raw, m: [with_data(raw, data=b"\xff\xff\xff\xff\x0f")] if i == 0 else None})
    t_garbled = next(r.log_time_ns for r in iter_raw_messages(garbled, [TOPIC_PAIR_FEATURES]))
    out = tmp_path / "f.parquet"
    capsys.readouterr()
    assert main(["export", str(garbled), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert (f"warning: {garbled}: {TOPIC_PAIR_FEATURES} at {t_garbled} ns: its vpr.PairFeatures bytes do not "
            "parse") in err
    assert (f"warning: {garbled}: annotate dropped {n_pairs} pair{'s' * (n_pairs > 1)} ({n_pairs} query frame "
            "skipped): they have no row (vpr_mcap.problems lists their pair_index)") in err
    table = pq.read_table(out)
    assert first.pair_index not in set(table.column("pair_index").to_pylist())
    assert set(table.column("pair_index").to_pylist()) == {f.pair_index for f in features(annotated)[1:]}
    record = json.loads(table.schema.metadata[b"vpr_mcap.problems"])
    assert (record["messages_skipped"] == "1"
            and json.loads(record["pairs_dropped_by_annotate"]) == {str(garbled): n_pairs})
    assert table.schema.metadata[b"vpr_mcap.schema"] == SCHEMA.metadata[b"vpr_mcap.schema"]
    assert main(["export", str(garbled), "-o", str(tmp_path / "strict.parquet"), "--strict"]) == 2
    assert not (tmp_path / "strict.parquet").exists()
