"""Dynamic objects: which detector runs (``auto``: YOLO when it can run offline), and the box filter.

A match is removed when either of its two points lies inside a detection box of its own image.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vpr_mcap import registry
from vpr_mcap.matching.detectors.base import Detector
from vpr_mcap.matching.detectors.yolo import DEFAULT_YOLO_WEIGHTS, ultralytics_available
from vpr_mcap.matching.weights import find_weights, weights_directory


def resolve_detector(name: str = "auto", **options: Any) -> tuple[str, dict[str, Any], str]:
    """(detector, its options, why) for ``name``; ``auto`` is YOLO when ultralytics and local weights exist (the
    path, ``$VPR_MCAP_WEIGHTS`` or ``~/.cache/vpr-mcap/weights``), else ``none`` with the reason it is off."""
    if name not in ("auto", "yolo"):
        return name, options, "as configured"
    weights = options.get("weights", DEFAULT_YOLO_WEIGHTS)
    if name == "yolo":  # YOLO's weights are found where local ones are looked for, else given to ultralytics as is
        local = find_weights(weights)
        return "yolo", {**options, "weights": str(local)} if local is not None else options, "as configured"
    if not ultralytics_available():
        return "none", {}, "ultralytics not installed (pip install 'vpr-mcap[yolo]')"
    local = find_weights(weights)
    if local is None:
        return "none", {}, f"{weights} not found in {weights_directory()} (put it there to drop dynamic objects)"
    return "yolo", {**options, "weights": str(local)}, f"weights {local}"


def get_detector(name: str = "auto", runtime: dict[str, Any] | None = None, **options: Any) -> Detector:
    """A detector plugin by name (``none``, ``yolo``, ...), or ``auto`` (:func:`resolve_detector`). ``runtime``
    (``device``) goes to a detector that declares it, under options given explicitly."""
    name, options, _why = resolve_detector(name, **options)
    return registry.build("detector", name, {**registry.declared("detector", name, runtime or {}), **options})


def points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N,) True where a point (x, y) lies inside (borders included) any xyxy box."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if len(boxes) == 0 or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    x, y = points[:, :1], points[:, 1:]
    inside = (x >= boxes[:, 0]) & (x <= boxes[:, 2]) & (y >= boxes[:, 1]) & (y <= boxes[:, 3])
    return np.asarray(inside.any(axis=1))


def matches_outside_boxes(
    kpts_a: np.ndarray, kpts_b: np.ndarray, matches: np.ndarray, boxes_a: np.ndarray, boxes_b: np.ndarray
) -> np.ndarray:
    """(M,) True for matches whose ends are both outside the boxes of their own image."""
    matches = np.asarray(matches, dtype=np.int64).reshape(-1, 2)
    in_a = points_in_boxes(np.asarray(kpts_a)[matches[:, 0]], boxes_a)
    in_b = points_in_boxes(np.asarray(kpts_b)[matches[:, 1]], boxes_b)
    return ~(in_a | in_b)
