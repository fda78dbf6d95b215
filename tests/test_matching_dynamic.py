"""Dynamic-object filter with known boxes, and the real YOLOv8 inference path (random weights)."""

from __future__ import annotations

import numpy as np
import pytest

from shared_data import ROBOTCAR_FRAMES
from vpr_mcap.matching.detectors.base import Detections, NoDetector
from vpr_mcap.matching.detectors.yolo import COCO_IDS, YoloDetector
from vpr_mcap.matching.dynamic import get_detector, matches_outside_boxes, points_in_boxes

FRAMES = ROBOTCAR_FRAMES


def test_points_in_boxes_borders_included():
    boxes = np.array([[10, 10, 20, 20], [50, 0, 60, 5]])
    pts = np.array([[10, 10], [20, 20], [15, 25], [55, 5], [9.99, 15], [100, 100]])
    assert points_in_boxes(pts, boxes).tolist() == [True, True, False, True, False, False]
    assert points_in_boxes(pts, np.zeros((0, 4))).tolist() == [False] * 6


def test_match_removed_if_either_end_in_a_box():
    kpts_a = np.array([[5, 5], [50, 50], [100, 100], [150, 150]], dtype=np.float32)
    kpts_b = np.array([[5, 5], [50, 50], [100, 100], [150, 150]], dtype=np.float32)
    matches = np.array([[0, 3], [1, 2], [2, 1], [3, 0]])
    boxes_a = np.array([[40, 40, 60, 60]])  # holds a's keypoint 1
    boxes_b = np.array([[0, 0, 10, 10]])  # holds b's keypoint 0
    keep = matches_outside_boxes(kpts_a, kpts_b, matches, boxes_a, boxes_b)
    assert keep.tolist() == [True, False, True, False]
    # boxes of image a must not be applied to image b's points
    assert matches_outside_boxes(kpts_a, kpts_b, matches, np.zeros((0, 4)), boxes_a).tolist() == [
        True, True, False, True,
    ]


def test_auto_detector_falls_back_to_none_without_local_weights(tmp_path, monkeypatch):
    monkeypatch.setenv("VPR_MCAP_WEIGHTS", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    det = get_detector("auto")
    assert isinstance(det, NoDetector) and len(det.detect(np.zeros((8, 8, 3), np.uint8))) == 0
    with pytest.raises(ValueError):
        get_detector("frcnn")
    with pytest.raises(ValueError):
        YoloDetector(weights="yolov8n.yaml", classes=["spaceship"])


def frame() -> np.ndarray:
    import cv2

    img = cv2.imread(str(FRAMES / "day0.jpg"))
    if img is None:
        pytest.skip("RobotCar frames not present")
    return np.ascontiguousarray(cv2.resize(img, (320, 200), interpolation=cv2.INTER_AREA)[:, :, ::-1])


def check_valid(d: Detections, w: int, h: int, allowed: set[int] | None) -> None:
    assert d.boxes.shape == (len(d), 4) and d.class_ids.shape == (len(d),) and d.scores.shape == (len(d),)
    assert (d.boxes[:, 0] >= 0).all() and (d.boxes[:, 2] <= w).all()
    assert (d.boxes[:, 1] >= 0).all() and (d.boxes[:, 3] <= h).all()
    assert (d.boxes[:, 0] <= d.boxes[:, 2]).all() and (d.boxes[:, 1] <= d.boxes[:, 3]).all()
    if allowed is not None:
        assert set(d.class_ids.tolist()) <= allowed


def test_yolo_real_inference_path_with_random_weights(tmp_path, monkeypatch):
    pytest.importorskip("ultralytics")
    import torch

    monkeypatch.chdir(tmp_path)  # ultralytics may write settings/runs relative to cwd
    torch.manual_seed(0)
    img = frame()
    h, w = img.shape[:2]
    opts = dict(weights="yolov8n.yaml", confidence=1e-5, image_size=320, max_detections=100)
    vehicles = YoloDetector(**opts)
    d = vehicles.detect(img)
    check_valid(d, w, h, {COCO_IDS["car"], COCO_IDS["bus"], COCO_IDS["truck"]})
    anything = YoloDetector(**{**opts, "classes": []})
    anything.model = vehicles.model  # same random network, no class filter
    everything = anything.detect(img)
    check_valid(everything, w, h, None)
    assert len(everything) > 0  # a random network at confidence 1e-5 fires somewhere
    assert len(everything) >= len(d)
    # keeping only the classes the unfiltered run found most often returns exactly those classes
    top = int(np.bincount(everything.class_ids).argmax())
    name = next(n for n, i in COCO_IDS.items() if i == top) if top in COCO_IDS.values() else None
    if name is not None:
        only = YoloDetector(**{**opts, "classes": [name]})
        only.model = vehicles.model
        d2 = only.detect(img)
        check_valid(d2, w, h, {top})
        assert len(d2) > 0
    assert vehicles.config_key() != anything.config_key()
