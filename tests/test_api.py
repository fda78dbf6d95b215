"""The public API (issue 30, docs/api.md): Frame, Verifier.verify / verify_many, Verdict, `vpr-mcap verify`.

Real drives (a synthetic day and night traversal of one street, converted), real models trained by `train` on
what `annotate` wrote for them, real SIFT and ALIKED+LightGlue, real threads. The verdicts are compared with what
`annotate` wrote for the same frames, and the relative pose with the synthetic world's ground truth.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
import threading
import tracemalloc
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.ros_bags import ros2_bag_from_native
from vpr_mcap import Frame, FrameError, InputError, Verdict, Verifier, VerifyConfig
from vpr_mcap.choices import Condition
from vpr_mcap.cli import main
from vpr_mcap.contract import TOPIC_PAIR_FEATURES
from vpr_mcap.geometry.depth import DepthConfig
from vpr_mcap.geometry.projection import G_CAMERA_OPTICAL, backproject_depth, project_to_pixels
from vpr_mcap.geometry.se3 import invert, pose_from_xyzrpy, rpy_from_rotation, transform_points
from vpr_mcap.io.reader import iter_messages
from vpr_mcap_converters.synthetic import STREET_ORIGIN, SynthConfig, SyntheticWorld, camera_matrix, write_traversal
from vpr_mcap_converters.synthetic.camera import pixel_rays

ROOT = Path(__file__).resolve().parents[1]
RADII = ["--positive-radius", "3", "--negative-radius", "10"]


@dataclass(frozen=True)
class Street:
    root: Path
    day: Path
    night: Path


@pytest.fixture(scope="module")
def street(tmp_path_factory) -> Street:
    """A day and a night traversal of one street (8 frames, 320x240, the night 0.5 m to the side), converted with
    the bonnet cut off (as the README converts RobotCar: a frame's arrays are then the frame the matcher sees)."""
    root = tmp_path_factory.mktemp("street")
    drives = {}
    for name, seed, offset in (("day", 1, 0.0), ("night", 2, 0.5)):
        config = SynthConfig(frames=8, seed=seed, condition=Condition(name), lateral_offset=offset,
                             image_size=(320, 240), margin_m=22.0)
        folder = write_traversal(root / "src", config)
        drives[name] = root / f"{name}.mcap"
        assert main(["convert", str(folder), "-o", str(drives[name]), "--crop-bottom", "40", "-q"]) == 0
    return Street(root, drives["day"], drives["night"])


def annotate_and_train(street: Street, matcher: str, *extra: str) -> tuple[Path, Path, Path]:
    """night against day with ``matcher``, exported, a model per variant trained (``models/``), then annotated again
    with the full variant's model: (models folder, the scored annotated file, its frame cache)."""
    out = street.root / matcher
    out.mkdir()
    cache = out / "cache"
    common = ["--matcher", matcher, "--cache-dir", str(cache), *RADII, "-q", *extra]
    assert main(["annotate", str(street.night), "--reference", str(street.day), "-o", str(out / "n.vpr.mcap"),
                 *common]) == 0
    assert main(["export", str(out / "n.vpr.mcap"), "-o", str(out / "n.parquet"), "--list-name", "street",
                 "-q"]) == 0
    assert main(["train", str(out / "n.parquet"), "-o", str(out / "models"), "-q"]) == 0
    scored = out / "scored.vpr.mcap"
    assert main(["annotate", str(street.night), "--reference", str(street.day), "-o", str(scored), "--model",
                 str(out / "models" / f"{matcher}+icp+yolo+ransac.json"), *common]) == 0
    return out / "models", scored, cache


@pytest.fixture(scope="module")
def sift(street):
    return annotate_and_train(street, "sift")


@pytest.fixture(scope="module")
def aliked(street):
    # inline (--workers 1): torch at this process's thread count, as the API's own calls run
    return annotate_and_train(street, "aliked-lightglue", "--workers", "1")


def written_pairs(path: Path) -> list:
    return [msg for _, _, msg in iter_messages(path, [TOPIC_PAIR_FEATURES])]


def frames_of(street: Street, pairs: list) -> tuple[dict[int, Frame], dict[int, Frame]]:
    """The query (night) and reference (day) frames of ``pairs``, each drive read once."""
    q = sorted({p.query_timestamp for p in pairs})
    r = sorted({p.reference_timestamp for p in pairs})
    return (dict(zip(q, Frame.from_mcap_times(street.night, q), strict=True)),
            dict(zip(r, Frame.from_mcap_times(street.day, r), strict=True)))


# ---------------------------------------------------------------- the same numbers as annotate

EXACT = ("query_drive", "reference_drive", "query_timestamp", "reference_timestamp", "method", "n_keypoints_query",
         "n_keypoints_reference", "n_matches_raw", "n_matches_dynamic", "n_matches_ransac", "n_matches", "icp_ok",
         "icp_status", "accepted", "decision", "scored_method")
FLOATS = ("sum_euler_deg", "norm_t_m", "icp_rmse_m", "score", "probability", "depth_coverage_query",
          "depth_coverage_reference", "rotation", "translation")
STAGE_EXACT = ("stage", "n_matches", "n_with_depth", "icp_ok", "icp_status")
STAGE_FLOATS = ("sum_euler_deg", "norm_t_m", "icp_rmse_m", "rotation", "translation")


def assert_same_numbers(api, written) -> None:
    """``api`` (a verdict's vpr.PairFeatures) holds what annotate wrote: counts, statuses and the decision exactly;
    floats to 1e-9 relative. Why a tolerance at all: the same functions ran on the same points, but annotate ran its
    frame and pair jobs on its pool's threads at one OpenCV thread each and this test at the process's default, and
    another machine's BLAS may order a float64 sum differently (AVX2 against AVX-512); that moves the last few bits
    (about 1e-13 relative for these sums of a few hundred terms), while one match or 3-D point more or less moves
    the ICP pose and the score by more than 1e-4."""
    for name in EXACT:
        assert getattr(api, name) == getattr(written, name), name
    for name in FLOATS:
        np.testing.assert_allclose(np.asarray(getattr(api, name), float), np.asarray(getattr(written, name), float),
                                   rtol=1e-9, atol=1e-12, err_msg=name)
    assert len(api.stages) == len(written.stages) == 3
    for a, w in zip(api.stages, written.stages, strict=True):
        for name in STAGE_EXACT:
            assert getattr(a, name) == getattr(w, name), (a.stage, name)
        for name in STAGE_FLOATS:
            np.testing.assert_allclose(np.asarray(getattr(a, name), float), np.asarray(getattr(w, name), float),
                                       rtol=1e-9, atol=1e-12, err_msg=f"{a.stage} {name}")


def test_verify_gives_the_numbers_annotate_wrote_for_the_same_frames(street, sift):
    models, scored, _ = sift
    pairs = written_pairs(scored)
    assert len(pairs) >= 8 and sum(p.icp_ok for p in pairs) >= 3  # ICP ran on some: its floats are compared
    assert {p.decision for p in pairs} <= {"accept", "reject", "undecided"} and pairs[0].scored_method
    verifier = Verifier.load(models, method="sift+icp+yolo+ransac")
    queries, references = frames_of(street, pairs)
    for written in pairs:
        verdict = verifier.verify(queries[written.query_timestamp], references[written.reference_timestamp])
        assert_same_numbers(verdict.pair_features, written)
        assert verdict.decision == written.decision and verdict.score == pytest.approx(written.score, rel=1e-9)
        row = verdict.features  # the row the model read: its variant's, after RANSAC
        assert verdict.method == "sift+icp+yolo+ransac" and row["n_matches"] == written.stages[2].n_matches
        assert (verdict.T_reference_query is None) == (not written.icp_ok)


@pytest.mark.slow
def test_verify_gives_the_numbers_annotate_wrote_with_aliked_lightglue(street, aliked):
    models, scored, _ = aliked
    pairs = written_pairs(scored)
    assert sum(p.icp_ok for p in pairs) >= 3
    verifier = Verifier.load(models, method="aliked-lightglue+icp+yolo+ransac")
    queries, references = frames_of(street, pairs)
    for written in pairs:
        assert_same_numbers(verifier.verify(queries[written.query_timestamp],
                                            references[written.reference_timestamp]).pair_features, written)


def test_a_frame_annotate_cached_is_read_from_its_cache(street, sift):
    models, scored, cache = sift
    written = written_pairs(scored)[0]
    verifier = Verifier.load(models, method="sift+icp+yolo+ransac", config=VerifyConfig(cache_dir=cache))
    q, r = frames_of(street, [written])
    verdict = verifier.verify(q[written.query_timestamp], r[written.reference_timestamp])
    assert verifier.stage.extractions == 0 and verifier.frames.depth_lookups == 0  # both from annotate's entries
    assert_same_numbers(verdict.pair_features, written)


# ---------------------------------------------------------------- the pose, against the synthetic world


def rendered_frame(world: SyntheticWorld, T_world_camera: np.ndarray, K: np.ndarray, size: tuple[int, int],
                   as_depth: bool) -> Frame:
    """The world seen from ``T_world_camera``, with the true 3-D point of every pixel in the optical frame (as
    points, or as the depth image)."""
    rgb = world.render(T_world_camera, K, size, "day", noise_seed=None, bonnet=False)
    origins, directions = pixel_rays(T_world_camera, K, size)
    _, hits, _ = world.raycast(origins, directions)
    optical = transform_points(invert(G_CAMERA_OPTICAL) @ invert(T_world_camera), hits)  # NaN where sky
    if as_depth:
        z = optical[:, 2].reshape(size[1], size[0])
        return Frame(rgb, K, depth=np.where(np.isfinite(z), z, 0.0))
    return Frame(rgb, K, points=optical[np.isfinite(optical).all(axis=1)])


def test_the_pose_is_the_true_relative_pose_in_the_optical_frames(sift):
    models, _, _ = sift
    world, size = SyntheticWorld(world_seed=0, seed=1), (640, 480)
    K = camera_matrix(size)

    def camera(x: float, y: float, yaw_deg: float) -> np.ndarray:  # on the street, 1.5 m above the road
        north, east, down = np.asarray(STREET_ORIGIN, dtype=float) + [x, y, -1.5]
        return pose_from_xyzrpy(north, east, down, 0.0, 0.0, math.radians(yaw_deg))

    T_q, T_r = camera(40.0, -1.75, 0.0), camera(41.5, -1.0, 4.0)  # the reference 1.5 m on, 0.75 m right, turned 4 deg
    query, reference = rendered_frame(world, T_q, K, size, False), rendered_frame(world, T_r, K, size, True)
    # dense true depth: a 1-pixel box finds each keypoint's own point (the default 3 px is wider than 0.2 m
    # beyond 32 m at this focal length, and the box search refuses it)
    config = VerifyConfig(depth=DepthConfig(min_side_px=1))
    verdict = Verifier.load(models, method="sift+icp+yolo+ransac", config=config).verify(query, reference)
    assert verdict.icp_status == "ok" and verdict.counts["with_depth"] >= 50
    T = verdict.T_reference_query
    assert T is not None
    truth = invert(G_CAMERA_OPTICAL) @ invert(T_r) @ T_q @ G_CAMERA_OPTICAL
    # in the optical frame the reference is 1.5 m ahead (z) and right (x) of the query: p_ref = T p_query moves
    # a point back and left
    assert truth[2, 3] < -1.4 and truth[0, 3] < -0.5
    error = invert(truth) @ T
    # Matched ICP is the paper's closed form on every match that has a point at both ends, no robust loss: with
    # exact depth its error is that of the matches themselves (keypoints a pixel or two apart on far facades,
    # a few on depth edges), 0.18 m and 0.4 deg here. Any other convention is metres off: the camera frame puts
    # the 1.5 m into x (1.6 m off), the inverse pose points the other way (3.3 m), and the 4 deg turn about
    # the wrong axis is a 5.6 deg error.
    assert np.linalg.norm(error[:3, 3]) < 0.3
    assert math.degrees(np.abs(rpy_from_rotation(error[:3, :3])).sum()) < 1.0
    # the pose in the message (camera frame, as annotate writes it) is the same pose
    stage = verdict.pair_features.stages[2]
    T_camera = np.eye(4)
    T_camera[:3, :3], T_camera[:3, 3] = np.reshape(stage.rotation, (3, 3)), stage.translation
    np.testing.assert_allclose(G_CAMERA_OPTICAL @ T @ invert(G_CAMERA_OPTICAL), T_camera, atol=1e-12)


def test_a_depth_image_gives_the_points_it_was_made_of():
    K = camera_matrix((64, 48))
    depth = np.zeros((48, 64))
    depth[10:40:3, 5:60:7] = np.linspace(2.0, 30.0, 10)[:, None]
    points = backproject_depth(depth, K)
    assert len(points) == np.count_nonzero(depth)
    v, u = np.nonzero(depth)
    np.testing.assert_allclose(project_to_pixels(points, K), np.stack([u, v], axis=1), atol=1e-9)
    np.testing.assert_allclose(points[:, 2], depth[v, u])


# ---------------------------------------------------------------- the cache, threads, memory, no loads


def test_a_reference_seen_before_is_not_extracted_again(street, sift):
    models, scored, _ = sift
    pairs = written_pairs(scored)
    verifier = Verifier.load(models, method="sift+icp+yolo+ransac")
    queries, references = frames_of(street, pairs)
    reference = references[pairs[0].reference_timestamp]
    for q in list(queries.values())[:3]:
        verifier.verify(q, reference)
    assert verifier.stage.extractions == 4  # three queries, the reference once
    assert verifier.cache_info() == {"hits": 2, "misses": 4, "frames": 4, "size": 64}
    again = Frame(reference.image, reference.K, points=reference.points, id="my-keyframe")  # a new id: new work
    verifier.verify(list(queries.values())[0], again)
    assert verifier.stage.extractions == 5


def serial_and_threaded(verifier: Verifier, pairs: list[tuple[Frame, Frame]], threads: int = 4):
    serial = [verifier.verify(q, r) for q, r in pairs]
    verifier.forget()
    results: dict[tuple[int, int], Verdict] = {}
    start = threading.Barrier(threads)

    def work(k: int) -> None:
        start.wait()
        for i in range(len(pairs)):  # each thread every pair, each from another one on
            j = (i + 5 * k) % len(pairs)
            results[(k, j)] = verifier.verify(*pairs[j])

    workers = [threading.Thread(target=work, args=(k,)) for k in range(threads)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    return serial, results


def same_verdict(a: Verdict, b: Verdict) -> None:
    assert a.features == b.features and a.decision == b.decision and a.score == b.score
    assert (a.T_reference_query is None) == (b.T_reference_query is None)
    if a.T_reference_query is not None:
        np.testing.assert_array_equal(a.T_reference_query, b.T_reference_query)
    np.testing.assert_array_equal(a.query_px, b.query_px)
    np.testing.assert_array_equal(a.fates, b.fates)


@pytest.mark.parametrize("matcher", ["sift", pytest.param("aliked-lightglue", marks=pytest.mark.slow)])
def test_one_verifier_called_from_several_threads_gives_the_serial_results(street, sift, request, matcher):
    models = sift[0] if matcher == "sift" else request.getfixturevalue("aliked")[0]
    pairs = written_pairs(sift[1])
    verifier = Verifier.load(models, method=f"{matcher}+icp+yolo+ransac")
    queries, references = frames_of(street, pairs)
    candidates = [(queries[p.query_timestamp], references[p.reference_timestamp]) for p in pairs]
    serial, threaded = serial_and_threaded(verifier, candidates)
    assert len(threaded) == 4 * len(candidates)
    for (_, j), verdict in threaded.items():
        same_verdict(verdict, serial[j])
    # every thread asked for each frame; each was prepared once per round (the threads shared their work)
    distinct = len({q.id for q, _ in candidates} | {r.id for _, r in candidates})
    assert verifier.cache.misses == 2 * distinct


def test_verify_many_gives_the_serial_verdicts_in_order(street, sift):
    models, scored, _ = sift
    pairs = written_pairs(scored)
    verifier = Verifier.load(models, method="sift+icp+yolo+ransac")
    queries, references = frames_of(street, pairs)
    candidates = [(queries[p.query_timestamp], references[p.reference_timestamp]) for p in pairs] * 2
    serial = [verifier.verify(q, r) for q, r in candidates]
    verifier.forget()
    import torch

    before = (torch.get_num_threads(), cv2.getNumThreads())
    many = list(verifier.verify_many(candidates, workers=2))
    assert (torch.get_num_threads(), cv2.getNumThreads()) == before  # restored when it ends
    assert len(many) == len(serial)
    for a, b in zip(many, serial, strict=True):
        same_verdict(a, b)


def test_after_the_first_call_nothing_is_imported_or_loaded(street, sift):
    models, scored, _ = sift
    pairs = written_pairs(scored)
    verifier = Verifier.load(models, method="sift+icp+yolo+ransac")
    queries, references = frames_of(street, pairs)
    candidates = [(queries[p.query_timestamp], references[p.reference_timestamp]) for p in pairs]
    verifier.verify(*candidates[0])
    modules, method = set(sys.modules), verifier.stage.method
    for q, r in candidates[1:]:
        verifier.verify(q, r)
    list(verifier.verify_many(candidates, workers=2))
    assert set(sys.modules) - modules == set()
    assert verifier.stage.method is method


@pytest.mark.slow  # tracemalloc traces every allocation: several times slower
def test_memory_stays_flat_over_many_candidates(street, sift):
    """60 candidates, each of two frames never seen before, with room for 4: the cache holds 4 and the stage holds
    nothing, and what numpy holds after the 60th candidate is what it held after the 20th (a cache that kept every
    frame would hold 40 frames more, about 10 MB; the run's memory over 10,000 candidates, by RSS:
    ``python -m bench.api --memory 10000``)."""
    models, _, _ = sift
    times_q, times_r = Frame.log_times(street.night), Frame.log_times(street.day)
    queries, references = Frame.from_mcap_times(street.night, times_q), Frame.from_mcap_times(street.day, times_r)
    verifier = Verifier.load(models, method="sift+icp+yolo+ransac", config=VerifyConfig(frame_cache_size=4))
    tracemalloc.start()
    try:
        held = []
        for i in range(60):
            q, r = queries[i % len(queries)], references[(i * 3) % len(references)]
            verdict = verifier.verify(Frame(q.image, q.K, points=q.points, id=f"q{i}"),
                                      Frame(r.image, r.K, points=r.points, id=f"r{i}"))
            assert verdict.decision in ("accept", "reject", "undecided")
            if i in (19, 59):
                held.append(tracemalloc.get_traced_memory()[0])
        assert held[1] - held[0] < 2 << 20
    finally:
        tracemalloc.stop()
    assert len(verifier.cache) == 4 and verifier.cache.misses == 120
    assert verifier.stage.cache.get("any", 0, "key") is None  # nothing is kept beside the LRU


# ---------------------------------------------------------------- the documented example


def python_block(markdown: Path) -> str:
    blocks = re.findall(r"```python\n(.*?)```", markdown.read_text(), flags=re.S)
    assert blocks, f"no python block in {markdown}"
    return blocks[0]


@pytest.mark.slow
def test_the_example_of_docs_api_runs_as_written(street, aliked, tmp_path, monkeypatch, capsys):
    models, _, _ = aliked
    code = python_block(ROOT / "docs" / "api.md")
    assert len(code.strip().splitlines()) <= 17
    for name, path in (("models", models), ("night.mcap", street.night), ("day.mcap", street.day)):
        os.symlink(path, tmp_path / name)
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(code, "docs/api.md", "exec"), namespace)
    printed = capsys.readouterr().out.splitlines()
    verdict, again = namespace["verdict"], namespace["again"]
    assert printed[0] == verdict.line() and printed[0].split()[0] in ("accept", "reject", "undecided")
    # the keyframe made of the night frame's own arrays is the same frame: the same numbers
    named = {"query_drive": None, "query_timestamp": None}  # what names the frame, not what was measured
    assert verdict.features | named == again.features | named
    assert verdict.decision == again.decision and verdict.score == again.score
    if again.decision == "accept" and again.T_reference_query is not None:
        assert printed[1].startswith("constraint:")


# ---------------------------------------------------------------- bad input: one error, one line


GOOD_IMAGE = np.zeros((48, 64, 3), np.uint8)
GOOD_K = camera_matrix((64, 48))


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"image": np.zeros((48, 64), np.uint8)}, "image must be (H, W, 3) uint8 RGB, not (48, 64) uint8"),
    ({"image": np.zeros((48, 64, 3), np.float32)}, "image must be (H, W, 3) uint8 RGB, not (48, 64, 3) float32"),
    ({"image": np.zeros((20, 64, 3), np.uint8)}, "image is 64x20 px, smaller than the 32 px a side"),
    ({"image": "a.png"}, "image must hold numbers, not <U5"),
    ({"K": np.eye(3)[:, :2]}, "K must be 3x3, not (3, 2)"),
    ({"K": GOOD_K * [[-1], [1], [1]]}, "focal length fx=-48.2414, fy=48.2414 px: both must be positive"),
    ({"K": np.where(np.eye(3) > 0, np.nan, GOOD_K)}, "K has a non-finite value"),
    ({"points": np.zeros((5, 2))}, "points must be (N, 3) metres in the optical frame, not (5, 2)"),
    ({"points": np.array([[1.0, 2.0, 3.0], [np.nan, 0.0, 1.0]])}, "points has 1 of 2 rows that are not finite (the "
                                                                   "first: row 1)"),
    ({"depth": np.ones((47, 64))}, "depth must be (H, W) = (48, 64) as the image, not (47, 64)"),
    ({"depth": -np.ones((48, 64))}, "depth has infinite or negative values"),
    ({"points": np.zeros((1, 3)), "depth": np.ones((48, 64))}, "give points or depth, not both"),
    ({"bonnet_rows": 20}, "bonnet_rows 20 leaves 28 of the image's 48 rows, fewer than the 32"),
    ({"bonnet_rows": -1}, "bonnet_rows must be a whole number of rows >= 0, not -1"),
    ({"id": ""}, "id must be a non-empty string, not ''"),
])
def test_a_bad_frame_is_one_frame_error_naming_what_is_wrong(kwargs, message):
    arguments = {"image": GOOD_IMAGE, "K": GOOD_K, **kwargs}
    with pytest.raises(FrameError) as caught:
        Frame(**arguments)
    assert message in str(caught.value) and "\n" not in str(caught.value)
    assert isinstance(caught.value, InputError)


def test_a_model_folder_needs_a_method_and_it_must_be_there(sift):
    models, _, _ = sift
    with pytest.raises(InputError, match="several models: give method=sift\\+icp, sift\\+icp\\+yolo, "
                                         "sift\\+icp\\+yolo\\+ransac"):
        Verifier.load(models)
    with pytest.raises(InputError, match="no model of method 'orb\\+icp': one of sift\\+icp"):
        Verifier.load(models, method="orb+icp")


def test_a_drive_time_without_an_image_names_the_nearest(street):
    times = Frame.log_times(street.day)
    with pytest.raises(FrameError, match=f"no /stereo/centre/image image at this log time \\(the nearest: "
                                         f"{times[2]}, {times[3]} ns\\)"):
        Frame.from_mcap(street.day, int(times[2]) + 1000)


def test_a_frame_of_a_ros2_bag_is_the_frame_of_the_same_drive_in_native_channels(street, sift, tmp_path):
    """The day drive as a ROS 2 bag (rosbags; map ENU, base_link FLU, the camera's optical frame): its frame by log
    time has the native pixels and K, the submap's points to float64 rounding of the other frame order, and so the
    same verdict against a native frame."""
    bag = ros2_bag_from_native(street.day, tmp_path / "day_bag", image="compressed")
    times = Frame.log_times(street.day)
    assert np.array_equal(Frame.log_times(bag), times)
    t = int(times[3])
    native = Frame.from_mcap(street.day, t)
    ros = Frame.from_mcap(bag, t, topics={"lidar": "/lms/points"}, bonnet_rows=native.bonnet_rows or 0)
    assert np.array_equal(ros.image, native.image) and np.allclose(ros.K, native.K, rtol=0, atol=1e-12)
    assert len(native.points_camera) > 1000 and ros.points_camera.shape == native.points_camera.shape
    assert np.abs(ros.points_camera - native.points_camera).max() < 1e-6  # metres
    night = Frame.from_mcap(street.night, int(Frame.log_times(street.night)[3]))
    verifier = Verifier.load(sift[0], method="sift+icp")
    a, b = verifier.verify(night, native), verifier.verify(night, ros)
    assert a.features["n_matches"] == b.features["n_matches"] > 0
    assert math.isclose(a.probability, b.probability, rel_tol=0, abs_tol=1e-6)


# ---------------------------------------------------------------- the command line


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    status = main(args)
    out = capsys.readouterr()
    return status, out.out, out.err


def test_cli_verifies_two_drive_frames_as_the_api(street, sift, capsys):
    models, scored, _ = sift
    written = written_pairs(scored)[0]
    query, reference = f"{street.night}@{written.query_timestamp}", f"{street.day}@{written.reference_timestamp}"
    status, out, _ = run_cli(["verify", query, reference, "--model", str(models), "--method",
                              "sift+icp+yolo+ransac", "--json", "-q"], capsys)
    assert status == 0
    got = json.loads(out)
    assert got["command"] == "verify" and got["decision"] == written.decision
    assert got["features"]["n_matches_ransac"] == written.n_matches_ransac
    assert got["score"] == pytest.approx(written.score, rel=1e-9)
    status, out, _ = run_cli(["verify", query, reference, "--model", str(models), "--method",
                              "sift+icp+yolo+ransac", "-q"], capsys)
    assert status == 0 and out.startswith(f"{written.decision} p=") and len(out.splitlines()) == 1


def test_cli_verifies_a_ros2_bag_frame_naming_its_lidar_topic(street, sift, tmp_path, capsys):
    """Both drives as ROS 2 bag folders (two LiDAR topics: refused in one line, then chosen with --topic, which
    names the topic of every drive the command reads)."""
    models, scored, _ = sift
    written = written_pairs(scored)[0]
    day, night = (ros2_bag_from_native(drive, tmp_path / name) for drive, name in ((street.day, "day"),
                                                                                    (street.night, "night")))
    query, reference = f"{night}@{written.query_timestamp}", f"{day}@{written.reference_timestamp}"
    args = ["verify", query, reference, "--model", str(models), "--method", "sift+icp+yolo+ransac", "--json", "-q"]
    status, _, err = run_cli(args, capsys)
    assert status == 2 and "2 topics fit the lidar role" in err and len(err.strip().splitlines()) == 1
    status, out, _ = run_cli([*args, "--topic", "lidar=/lms/points"], capsys)
    got = json.loads(out)
    assert status == 0 and got["decision"] == written.decision
    assert got["features"]["n_matches_ransac"] == written.n_matches_ransac


def test_cli_verifies_image_files_with_their_points_as_the_api(street, sift, tmp_path, capsys):
    models, scored, _ = sift
    written = written_pairs(scored)[0]
    frames = frames_of(street, [written])
    q, r = frames[0][written.query_timestamp], frames[1][written.reference_timestamp]
    files = []
    for name, frame in (("q", q), ("r", r)):
        cv2.imwrite(str(tmp_path / f"{name}.png"), cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
        np.save(tmp_path / f"{name}.npy", frame.points)
        files.append(tmp_path / f"{name}.png")
    np.savetxt(tmp_path / "K.txt", q.K)
    model = models / "sift+icp+yolo+ransac.json"
    verifier = Verifier.load(model)
    for rows in (0, 8):
        status, out, _ = run_cli(["verify", str(files[0]), str(files[1]), "--model", str(model), "--K",
                                  str(tmp_path / "K.txt"), "--points-q", str(tmp_path / "q.npy"), "--points-r",
                                  str(tmp_path / "r.npy"), "--bonnet-rows", str(rows), "--json", "-q"], capsys)
        assert status == 0
        # the same frames made in code (a PNG keeps the pixels, .npy the points)
        api = verifier.verify(Frame(q.image, q.K, points=q.points, bonnet_rows=rows),
                              Frame(r.image, r.K, points=r.points, bonnet_rows=rows))
        got = json.loads(out)
        assert got["decision"] == api.decision and got["score"] == pytest.approx(api.score, rel=1e-12)
        assert {k: v for k, v in got["features"].items() if not k.endswith("drive")} == \
               {k: v for k, v in api.features.items() if not k.endswith("drive")}
        if rows == 0:  # the drive's frames (their bonnet cut at convert): annotate's numbers
            assert api.score == pytest.approx(written.score, rel=1e-9)
        else:  # 8 rows fewer: another result
            assert api.features["n_keypoints_query"] != written.n_keypoints_query


def test_cli_bad_inputs_are_one_line_and_exit_2(street, sift, tmp_path, capsys):
    models, _, _ = sift
    model = str(models / "sift+icp.json")
    image = tmp_path / "q.png"
    cv2.imwrite(str(image), np.zeros((48, 64, 3), np.uint8))
    (tmp_path / "text.png").write_text("not an image")
    cv2.imwrite(str(tmp_path / "depth8.png"), np.zeros((48, 64), np.uint8))
    np.save(tmp_path / "flat.npy", np.zeros((4, 2)))
    (tmp_path / "pts.csv").write_text("1,2,3\n")
    day = f"{street.day}@{Frame.log_times(street.day)[0]}"
    cases = [
        ([str(tmp_path / "text.png"), day, "--K", "1,1,1,1"],
         f"{tmp_path / 'text.png'}: not an image OpenCV can decode (12 bytes)"),
        ([str(image), day], f"{image}: an image file needs its intrinsics: --K fx,fy,cx,cy"),
        ([str(image), day, "--K", "1,2,3"], "--K: K needs 4 numbers (fx, fy, cx, cy) or 9 (3x3), not 3"),
        ([str(image), day, "--K", "a,b,c,d"], "--K: expected fx,fy,cx,cy or a file holding K, not 'a,b,c,d'"),
        ([str(image), day, "--K", "100,100,-3,24"], f"{image}: principal point (-3, 24) px: both coordinates must be "
                                                    "positive"),
        ([str(image), day, "--K", "100,100,32,24", "--points-q", str(tmp_path / "flat.npy")],
         f"{image}: points must be (N, 3) metres in the optical frame, not (4, 2)"),
        ([str(image), day, "--K", "100,100,32,24", "--points-q", str(tmp_path / "pts.csv")],
         f"{tmp_path / 'pts.csv'}: points must be a numpy .npy file"),
        ([str(image), day, "--K", "100,100,32,24", "--depth-q", str(tmp_path / "depth8.png")],
         f"{tmp_path / 'depth8.png'}: a depth PNG must be one 16-bit channel of millimetres, not (48, 64) uint8"),
        ([day, day, "--K", "100,100,32,24"], f"{day}: a drive's frame has its own calibration and LiDAR; --K apply"),
        ([f"{street.day}@5", day], f"{street.day}@5: no /stereo/centre/image image at this log time"),
        ([str(tmp_path / "missing.png"), day, "--K", "1,1,1,1"], "missing.png"),
    ]
    for args, message in cases:
        status, out, err = run_cli(["verify", *args, "--model", model, "-q"], capsys)
        assert status == 2 and out == "", args
        assert err.startswith("error: ") and message in err and len(err.strip().splitlines()) == 1, (args, err)
