"""``vpr-mcap view``: a real annotated drive -> .rrd, read back with the Rerun SDK and checked with
``rerun rrd verify``.

The drive is a tiny synthetic pair of traversals annotated with SIFT and a detector that boxes one known
rectangle, so the file holds real match fates, boxes, submaps and pair features; each is compared with the
MCAP message it came from, and the camera pose with the synthetic ground truth.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest

pytest.importorskip("rerun")
pytestmark = pytest.mark.slow  # the tests share one annotated drive and its recording (~15 s to make)
from rerun.chunk import RrdReader

from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig, annotate
from vpr_mcap.cli import main
from vpr_mcap.contract import (
    FATE_COLORS,
    FATE_DYNAMIC,
    FATE_KEPT,
    FATE_NO_DEPTH,
    FRAME_MAP,
    FRAME_WORLD,
    TOPIC_CAMERA_INFO,
    TOPIC_DETECTIONS,
    TOPIC_IMAGE,
    TOPIC_LMS_FRONT,
    TOPIC_MATCHES,
    TOPIC_PAIR_FEATURES,
    TOPIC_PAIR_IMAGE,
    TOPIC_SUBMAP,
    TOPIC_TF,
)
from vpr_mcap.geometry.se3 import invert, rotation_from_quaternion
from vpr_mcap.io.codecs import array_from_pointcloud, intrinsics_from_calibration
from vpr_mcap.io.plugins import convert
from vpr_mcap.io.reader import iter_messages
from vpr_mcap.matching import FrameCache, FrameMatchingStage, MatchingConfig
from vpr_mcap.matching.detectors.base import Detections
from vpr_mcap.matching.detectors.yolo import COCO_IDS
from vpr_mcap.messages import ImageAnnotations, Point2, PointsAnnotation
from vpr_mcap.view import archetypes
from vpr_mcap_converters.synthetic import SynthConfig, read_poses, write_traversal

IMAGE = TOPIC_IMAGE
FATES = list(FATE_COLORS)


class OneBoxDetector:
    """Boxes the lower-left quarter of every (prepared) image as a car: known boxes, real annotate run."""

    name = "one-box"

    def config_key(self) -> str:
        return "one-box-v1"

    def detect(self, image_rgb: np.ndarray) -> Detections:
        h, w = image_rgb.shape[:2]
        return Detections(np.array([[0.05 * w, 0.5 * h, 0.45 * w, 0.95 * h]]), [COCO_IDS["car"]], [0.9])


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    drives, folders = {}, {}
    for name, seed, offset in (("a", 1, 0.0), ("b", 3, 0.5)):
        folders[name] = write_traversal(root / "src", SynthConfig(frames=8, seed=seed, lateral_offset=offset))
        drives[name] = root / f"{name}.mcap"
        convert(folders[name], drives[name])
    matching = MatchingConfig(matcher="sift")
    stage = FrameMatchingStage(matching, FrameCache(None), detector=OneBoxDetector())
    config = AnnotateConfig(matching=matching, pairs=PairSelectionConfig(positive_radius_m=3.0, negative_radius_m=10.0))
    annotated = root / "a.vpr.mcap"
    annotate(drives["a"], annotated, drives["b"], config=config, stage=stage)
    rrd = root / "a.rrd"
    assert main(["view", str(annotated), "-o", str(rrd)]) == 0
    return {"root": root, "annotated": annotated, "rrd": rrd, "folder": folders["a"]}


def _messages(path: Path, topic: str) -> list[tuple[int, object]]:
    return [(t, msg) for _topic, t, msg in iter_messages(path, [topic])]


def _rows(rrd: Path, entity: str, component: str) -> list[tuple[int | None, Any]]:
    """(log_time ns or None when static, value) of one component of one entity, in logging order."""
    out = []
    for chunk in RrdReader(rrd).stream().to_chunks():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names:
            continue
        times = (batch.column("log_time").cast(pa.int64()).to_pylist() if "log_time" in batch.schema.names
                 else [None] * batch.num_rows)
        out += [(t, v) for t, v in zip(times, batch.column(component).to_pylist(), strict=True) if v is not None]
    return out


def _by_time(rows) -> dict[int, list]:
    grouped = defaultdict(list)
    for t, v in rows:
        grouped[t].append(v)
    return grouped


@pytest.mark.slow
def test_rerun_verifies_the_recording(run):
    done = subprocess.run([sys.executable, "-m", "rerun_cli", "rrd", "verify", str(run["rrd"])],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "without error" in done.stdout + done.stderr


def test_entities_carry_the_archetypes_that_draw_them(run):
    schema = RrdReader(run["rrd"]).store().schema()
    found = defaultdict(set)
    for column in schema.component_columns():
        found[column.entity_path].add(column.archetype)
    expected = {
        IMAGE: {"rerun.archetypes.EncodedImage", "rerun.archetypes.Pinhole"},
        f"{IMAGE}/matches": {"rerun.archetypes.Points2D", "rerun.archetypes.AnnotationContext"},
        f"{IMAGE}/matches/text": {"rerun.archetypes.Points2D"},
        f"{IMAGE}/detections": {"rerun.archetypes.Boxes2D"},
        TOPIC_SUBMAP: {"rerun.archetypes.Points3D", "rerun.archetypes.CoordinateFrame"},
        TOPIC_PAIR_IMAGE: {"rerun.archetypes.EncodedImage"},
        "/transforms/vehicle": {"rerun.archetypes.Transform3D"},
        "/transforms/stereo_centre": {"rerun.archetypes.Transform3D"},
        "/ins/fix": {"rerun.archetypes.GeoPoints"},
        **{f"{TOPIC_PAIR_FEATURES}/{name}": {"rerun.archetypes.Scalars"}
           for name in ("n_matches", "n_matches_raw", "sum_euler_deg", "norm_t_m", "distance_m", "label")},
    }
    for entity, archetype_names in expected.items():
        assert archetype_names <= found[entity], (entity, found[entity])


def test_match_points_are_classed_by_fate_as_the_pair_features_count_them(run):
    """Per query frame (all its pairs together): points = raw matches; kept + no_depth = after the filters;
    kept = used by ICP."""
    expected = defaultdict(Counter)
    for _t, msg in _messages(run["annotated"], TOPIC_PAIR_FEATURES):
        expected[msg.query_timestamp] += Counter(raw=msg.n_matches_raw, filtered=msg.n_matches_ransac,
                                                 kept=msg.n_matches)
    got = defaultdict(Counter)
    for t, ids in _rows(run["rrd"], f"{IMAGE}/matches", "Points2D:class_ids"):
        fates = Counter(FATES[i] for i in ids)
        got[t] += Counter(raw=len(ids), filtered=fates[FATE_KEPT] + fates[FATE_NO_DEPTH], kept=fates[FATE_KEPT])
    assert set(got) == set(expected) and len(got) == 8
    assert {t: dict(c) for t, c in got.items()} == {t: dict(c) for t, c in expected.items()}
    assert sum(c["raw"] for c in got.values()) > 50


def test_match_colours_are_the_fate_colours(run):
    ids = [i for _t, v in _rows(run["rrd"], f"{IMAGE}/matches", "Points2D:class_ids") for i in v]
    colors = [c for _t, v in _rows(run["rrd"], f"{IMAGE}/matches", "Points2D:colors") for c in v]
    assert len(ids) == len(colors) > 0
    for i, packed in zip(ids, colors, strict=True):  # Rerun packs RGBA as 0xRRGGBBAA
        rgba = [(packed >> s) & 0xFF for s in (24, 16, 8, 0)]
        assert rgba == [round(255 * c) for c in FATE_COLORS[FATES[i]]]
    assert {FATES[i] for i in ids} >= {FATE_KEPT, FATE_DYNAMIC}


def test_boxes_are_the_detections_and_hold_the_dynamic_matches(run):
    loops = {t: msg.points[0] for t, msg in _messages(run["annotated"], TOPIC_DETECTIONS)}
    centers = dict(_rows(run["rrd"], f"{IMAGE}/detections", "Boxes2D:centers"))
    half = dict(_rows(run["rrd"], f"{IMAGE}/detections", "Boxes2D:half_sizes"))
    labels = dict(_rows(run["rrd"], f"{IMAGE}/detections", "Boxes2D:labels"))
    assert set(centers) == set(loops) and len(loops) == 8
    matches = _by_time(_rows(run["rrd"], f"{IMAGE}/matches", "Points2D:positions"))
    classes = _by_time(_rows(run["rrd"], f"{IMAGE}/matches", "Points2D:class_ids"))
    in_boxes = []
    for t, loop in loops.items():
        xy = np.array([(p.x, p.y) for p in loop.points])
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        assert (np.allclose(centers[t][0], (lo + hi) / 2, atol=1e-3)
                and np.allclose(half[t][0], (hi - lo) / 2, atol=1e-3))
        assert labels[t] == ["car 0.90"]
        for positions, ids in zip(matches.get(t, []), classes.get(t, []), strict=True):
            inside = np.all((np.array(positions) > lo + 1) & (np.array(positions) < hi - 1), axis=1)
            in_boxes += [FATES[i] for i in np.array(ids)[inside]]
    assert len(in_boxes) > 0 and set(in_boxes) == {FATE_DYNAMIC}  # a query point in a box is dropped as dynamic


def test_submap_is_the_annotated_cloud_in_the_camera_frame(run):
    clouds = _messages(run["annotated"], TOPIC_SUBMAP)
    rows = dict(_rows(run["rrd"], TOPIC_SUBMAP, "Points3D:positions"))
    assert len(clouds) == len(rows) == 8
    for t, msg in clouds:
        values, names = array_from_pointcloud(msg)
        assert np.array_equal(np.array(rows[t], dtype=np.float32), values[:, :3])
    frames = [v[0] for _t, v in _rows(run["rrd"], TOPIC_SUBMAP, "CoordinateFrame:frame")]
    assert frames == [clouds[0][1].frame_id] == ["stereo_centre"]


def _frames(rrd: Path) -> dict[str, list[tuple[int | None, str, np.ndarray]]]:
    """child frame -> [(time or None if static, parent, T_parent_child)] of every recorded transform, by time."""
    entities = {c.entity_path for c in RrdReader(rrd).store().schema().component_columns()
                if c.entity_path.startswith("/transforms/")}
    frames = {}
    for entity in entities:
        rows = zip(*(_rows(rrd, entity, f"Transform3D:{c}") for c in ("child_frame", "parent_frame", "translation",
                                                                       "quaternion")), strict=True)
        for (time, (child,)), (_, (parent,)), (_, (t,)), (_, (q,)) in rows:
            T = np.eye(4)
            T[:3, :3] = rotation_from_quaternion(np.array(q))  # Rerun and Foxglove both store x, y, z, w
            T[:3, 3] = t
            frames.setdefault(child, []).append((time, parent, T))
    return {child: sorted(rows, key=lambda r: -1 if r[0] is None else r[0]) for child, rows in frames.items()}


def _pose(frames, frame: str, root: str, t: int) -> np.ndarray:
    """T_root_frame at time t as a viewer resolves it: each frame's latest transform at or before t."""
    T = np.eye(4)
    while frame != root:
        rows = [r for r in frames[frame] if r[0] is None or r[0] <= t]
        _time, frame, T_parent = rows[-1]
        T = T_parent @ T
    return T


def test_camera_pose_from_the_recorded_frames_matches_ground_truth(run):
    frames = _frames(run["rrd"])
    tf = _messages(run["annotated"], TOPIC_TF)
    vehicle = frames[tf[0][1].child_frame_id]
    assert [(t, parent) for t, parent, _T in vehicle] == [(t, m.parent_frame_id) for t, m in tf]
    assert tf[0][1].parent_frame_id == FRAME_MAP  # local frame: float32 keeps sub-millimetre steps
    recorded = np.array([T[:3, 3] for _t, _p, T in vehicle])
    sent = np.array([[m.translation.x, m.translation.y, m.translation.z] for _t, m in tf])
    assert np.abs(recorded - sent).max() < 1e-3
    t_us, truth = read_poses(run["folder"] / "ground_truth" / "camera_poses.csv")
    truth = dict(zip((t_us * 1000).tolist(), truth, strict=True))
    images = [t for t, _m in _messages(run["annotated"], TOPIC_IMAGE)]
    assert len(images) == 8
    for t in images:  # what the viewer shows at an image time: the latest /tf, then the static chain
        error = invert(truth[t]) @ _pose(frames, "stereo_centre", FRAME_WORLD, t)
        # INS noise, and up to one INS interval of lag (latest-at): seen 0.13-0.22 m, 0.01-0.08 deg
        assert np.linalg.norm(error[:3, 3]) < 0.35
        assert np.degrees(np.arccos(np.clip((np.trace(error[:3, :3]) - 1) / 2, -1, 1))) < 0.2
    T_camera_image = _pose(frames, "stereo_centre_image", "stereo_centre", images[0])
    assert np.allclose(T_camera_image[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-6)  # image z (forward) = camera x


def test_pinhole_is_the_calibration(run):
    (t, msg), *_ = _messages(run["annotated"], TOPIC_CAMERA_INFO)
    K, width, height = intrinsics_from_calibration(msg)
    (_, (matrix,)), = _rows(run["rrd"], IMAGE, "Pinhole:image_from_camera")
    (_, (resolution,)), = _rows(run["rrd"], IMAGE, "Pinhole:resolution")
    (_, (parent,)), = _rows(run["rrd"], IMAGE, "Pinhole:parent_frame")
    assert np.allclose(np.array(matrix).reshape(3, 3).T, K)  # Rerun stores the 3x3 column-major
    assert resolution == [width, height] and parent == msg.frame_id


def test_pair_images_and_features_are_the_annotated_messages(run):
    images = _messages(run["annotated"], TOPIC_PAIR_IMAGE)
    blobs = _rows(run["rrd"], TOPIC_PAIR_IMAGE, "EncodedImage:blob")
    assert sorted((t, msg.data) for t, msg in images) == sorted((t, bytes(b[0])) for t, b in blobs)
    for name in ("n_matches", "sum_euler_deg", "distance_m", "label"):
        series = _by_time(_rows(run["rrd"], f"{TOPIC_PAIR_FEATURES}/{name}", "Scalars:scalars"))
        values = [(t, float(getattr(m, name))) for t, m in _messages(run["annotated"], TOPIC_PAIR_FEATURES)]
        expected = _by_time((t, [v]) for t, v in values if not math.isnan(v))  # NaN (ICP failed, no model): no point
        assert {t: sorted(v) for t, v in series.items()} == {t: sorted(v) for t, v in expected.items()}
        if name == "n_matches":  # never NaN: one point per pair
            assert sum(map(len, series.values())) == len(values) > 10


def test_line_annotations_become_line_strips():
    msg = ImageAnnotations()
    loop = msg.points.add(type=PointsAnnotation.LINE_LOOP)
    loop.points.extend([Point2(x=0, y=0), Point2(x=4, y=0), Point2(x=4, y=3)])
    pairs = msg.points.add(type=PointsAnnotation.LINE_LIST)
    pairs.points.extend([Point2(x=1, y=1), Point2(x=2, y=2), Point2(x=5, y=5), Point2(x=6, y=7)])
    msg.points.add(type=PointsAnnotation.POINTS).points.extend([Point2(x=9, y=9)])
    strips = archetypes.line_strips(msg).strips.as_arrow_array().to_pylist()
    assert strips == [[[0, 0], [4, 0], [4, 3], [0, 0]], [[1, 1], [2, 2]], [[5, 5], [6, 7]]]


def test_bad_input_is_one_line_and_no_output(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    out = tmp_path / "bad.rrd"
    assert main(["view", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.mcap" in err[0], err
    assert not out.exists() and not list(tmp_path.glob("*.partial*"))


# ---------------------------------------------------------------- what the viewer opens on (issue 19 item 9)


def _blueprint(rrd: Path) -> dict:
    """The blueprint sent with a recording, read back: the viewport's container tree with each view's class,
    name, origin, contents query and 3-D target frame."""
    reader = RrdReader(rrd)
    (store,) = reader.blueprints()
    parts: dict[str, dict] = defaultdict(dict)
    for chunk in reader.stream(store=store).to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:
                values = [v for v in batch.column(name).to_pylist() if v is not None]
                if values:
                    parts[chunk.entity_path.lstrip("/")][name.split(":", 1)[1]] = values[-1]

    def node(path: str) -> dict:
        p = parts[path]
        if path.startswith("container/"):
            return {"kind": {1: "tabs", 2: "horizontal", 3: "vertical", 4: "grid"}[p["container_kind"][0]],
                    "shares": p.get("row_shares") or p.get("col_shares"), "children": [node(c) for c in p["contents"]]}
        return {"class": p["class_identifier"][0], "name": p["display_name"][0], "origin": p["space_origin"][0],
                "contents": parts[f"{path}/ViewContents"]["query"],
                "target_frame": parts.get(f"{path}/SpatialInformation", {}).get("target_frame", [None])[0]}

    import uuid
    root = uuid.UUID(bytes=bytes(parts["viewport"]["root_container"][0]))
    return node(f"container/{root}")


def test_the_recording_opens_on_the_four_panels_not_rerun_s_automatic_grid(run):
    from vpr_mcap.view.layout import PLOT_FIELDS, TITLES

    root = _blueprint(run["rrd"])
    assert root["kind"] == "vertical" and root["shares"] == [3.0, 2.0]  # the images' row is the larger
    (top, bottom) = root["children"]
    assert top["kind"] == bottom["kind"] == "horizontal" and top["shares"] == [3.0, 2.0]
    image, pair = top["children"]
    assert (image["class"], image["origin"], image["name"]) == ("2D", IMAGE, TITLES["image"])  # large, with overlays
    assert image["contents"] == ["$origin/**"]  # the matches by fate and the boxes under the image entity
    assert (pair["class"], pair["origin"]) == ("2D", TOPIC_PAIR_IMAGE)  # beside it
    space, plots = bottom["children"]
    assert space["class"] == "3D" and space["target_frame"] == "stereo_centre"  # around the camera, as the submap
    assert {f"+ {TOPIC_SUBMAP}/**", f"+ {IMAGE}", "+ /transforms/**"} <= set(space["contents"])  # frustum: the Pinhole
    assert {f"- {IMAGE}/matches/**", f"- {IMAGE}/detections/**"} <= set(space["contents"])  # no legend text over 3-D
    assert plots["kind"] == "vertical"
    plot, angles = plots["children"]
    assert plot["class"] == angles["class"] == "TimeSeries" and plot["origin"] == TOPIC_PAIR_FEATURES
    assert plot["contents"] == [f"{TOPIC_PAIR_FEATURES}/{f}" for f in PLOT_FIELDS]  # one plot, not one per field
    # Sum(Euler), up to hundreds of degrees, on an axis of its own: not flattening metres and scores
    assert angles["contents"] == [f"{TOPIC_PAIR_FEATURES}/sum_euler_deg"] and "sum_euler_deg" not in PLOT_FIELDS
    # every entity the panels name is in the recording
    entities = {c.entity_path for c in RrdReader(run["rrd"]).stream().to_chunks()}
    for path in (IMAGE, f"{IMAGE}/matches", TOPIC_PAIR_IMAGE, TOPIC_SUBMAP, f"{TOPIC_PAIR_FEATURES}/sum_euler_deg",
                 f"{TOPIC_PAIR_FEATURES}/norm_t_m", f"{TOPIC_PAIR_FEATURES}/distance_m"):
        assert path in entities, path


def test_the_foxglove_layout_has_the_same_arrangement():
    import json

    from vpr_mcap.view.layout import FOXGLOVE_LAYOUT_DOC, PLOT_FIELDS, TITLES, layout_text

    assert FOXGLOVE_LAYOUT_DOC.read_text() == layout_text()  # the docs file is the arrangement, regenerated
    layout = json.loads(layout_text())
    tree, panels = layout["layout"], layout["configById"]
    assert tree["direction"] == "column" and tree["splitPercentage"] == 60.0  # 3 : 2, as the blueprint's rows
    plots = tree["second"]["second"]
    assert [tree["first"]["first"], tree["first"]["second"], tree["second"]["first"], plots["first"],
            plots["second"]] == ["Image!vprquery", "Image!vprpair", "3D!vprsubmap", "Plot!vprfeatures",
                                 "Plot!vprangles"]
    assert tree["first"]["splitPercentage"] == tree["second"]["splitPercentage"] == 60.0
    assert plots["direction"] == "column"  # the two plots one above the other, as the blueprint's
    assert [panels[p]["foxglovePanelTitle"] for p in ("Image!vprquery", "Image!vprpair", "3D!vprsubmap",
                                                       "Plot!vprfeatures", "Plot!vprangles")] == list(TITLES.values())
    assert panels["3D!vprsubmap"]["followTf"] == "stereo_centre"
    assert ([p["value"] for p in panels["Plot!vprfeatures"]["paths"]]
            == [f"{TOPIC_PAIR_FEATURES}.{f}" for f in PLOT_FIELDS])
    assert [p["value"] for p in panels["Plot!vprangles"]["paths"]] == [f"{TOPIC_PAIR_FEATURES}.sum_euler_deg"]


@pytest.mark.slow  # converts, writes two ROS 2 bags and annotates them
def test_an_annotated_ros2_bag_is_drawn_from_its_own_topics(run, tmp_path):
    """The view of a robot's log: its raw rgb8 camera as an Image with its CameraInfo's Pinhole, the overlays under
    that camera (the topic annotate recorded), its PointCloud2 scans, its /odom-less /tf tree and the /vpr/*
    messages annotate wrote in ROS 2."""
    from tests.ros_bags import ros2_bag_from_native

    bags = [ros2_bag_from_native(run["root"] / f"{n}.mcap", tmp_path / n, pose="tf") for n in ("a", "b")]
    out, rrd = tmp_path / "a.vpr.mcap", tmp_path / "a.rrd"
    assert main(["annotate", str(bags[0]), "--reference", str(bags[1]), "-o", str(out), "--matcher", "sift",
                 "--topic", "lidar=/lms/points", "--positive-radius", "3", "--negative-radius", "10", "-q"]) == 0
    layout = tmp_path / "layout.json"
    assert main(["view", str(out), "-o", str(rrd), "--foxglove-layout", str(layout), "-q"]) == 0
    panels = json.loads(layout.read_text())["configById"]  # the panels on the bag's own topics and frames
    assert panels["Image!vprquery"]["imageMode"]["imageTopic"] == "/camera/image_raw"
    assert panels["Image!vprquery"]["imageMode"]["calibrationTopic"] == "/camera/camera_info"
    submap_frame = next(m for _, m in _messages(out, TOPIC_SUBMAP)).frame_id
    assert panels["3D!vprsubmap"]["followTf"] == submap_frame == "stereo_centre_optical_frame"
    assert "/lms/points" in panels["3D!vprsubmap"]["topics"] and TOPIC_LMS_FRONT not in panels["3D!vprsubmap"]["topics"]
    found = defaultdict(set)
    for column in RrdReader(rrd).store().schema().component_columns():
        found[column.entity_path].add(column.archetype)
    camera = "/camera/image_raw"
    assert {"rerun.archetypes.Image", "rerun.archetypes.Pinhole"} <= found[camera]
    assert "rerun.archetypes.Points2D" in found[f"{camera}/matches"]
    assert "rerun.archetypes.Points3D" in found["/lms/points"] and "rerun.archetypes.Points3D" in found[TOPIC_SUBMAP]
    assert "rerun.archetypes.Transform3D" in found["/transforms/base_link"]
    assert "rerun.archetypes.Scalars" in found[f"{TOPIC_PAIR_FEATURES}/n_matches"]
    assert IMAGE not in found  # nothing drawn where vpr-mcap's own camera would be
    # the match points drawn are those annotate counted (every fate), frame by frame
    drawn = Counter(t for t, points in _rows(rrd, f"{camera}/matches", "Points2D:positions") for _ in points)
    written = {t: sum(len(a.points) for a in m.points if a.type == PointsAnnotation.POINTS)
               for t, m in _messages(out, TOPIC_MATCHES)}
    assert written and sum(written.values()) > 0 and dict(drawn) == {t: n for t, n in written.items() if n}
