"""Dynamic objects: a detector interface, YOLOv8 (optional, ultralytics is AGPL-3.0), and the box filter.

A match is removed when either of its two points lies inside a detection box of its own image.
"""

from __future__ import annotations

import importlib.util
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from vpr_mcap.errors import OfflineError
from vpr_mcap.matching.base import file_fingerprint, options_key, to_rgb_uint8

# COCO class ids (YOLOv8's training classes) of the names users are likely to ask for.
COCO_IDS = {"person": 0, "bicycle": 1, "car": 2, "motorcycle": 3, "bus": 5, "train": 6, "truck": 7}
DEFAULT_YOLO_WEIGHTS = "yolov8n.pt"


@dataclass
class Detections:
    """Boxes (N,4) pixel xyxy, COCO class ids (N,), confidences (N,)."""

    boxes: np.ndarray
    class_ids: np.ndarray
    scores: np.ndarray

    def __post_init__(self) -> None:
        self.boxes = np.asarray(self.boxes, dtype=np.float32).reshape(-1, 4)
        self.class_ids = np.asarray(self.class_ids, dtype=np.int64).reshape(-1)
        self.scores = np.asarray(self.scores, dtype=np.float32).reshape(-1)

    def __len__(self) -> int:
        return len(self.boxes)

    @classmethod
    def empty(cls) -> Detections:
        return cls(np.zeros((0, 4)), np.zeros(0), np.zeros(0))

    def to_arrays(self, prefix: str = "det_") -> dict[str, np.ndarray]:
        return {f"{prefix}boxes": self.boxes, f"{prefix}class_ids": self.class_ids, f"{prefix}scores": self.scores}

    @classmethod
    def from_arrays(cls, arrays: Any, prefix: str = "det_") -> Detections:
        return cls(arrays[f"{prefix}boxes"], arrays[f"{prefix}class_ids"], arrays[f"{prefix}scores"])


@runtime_checkable
class Detector(Protocol):
    """Finds dynamic objects in one RGB image."""

    name: str

    def config_key(self) -> str: ...

    def detect(self, image_rgb: np.ndarray) -> Detections: ...


class NoDetector:
    """Detects nothing: the filter keeps every match (used when YOLO is not installed/available)."""

    name = "none"

    def config_key(self) -> str:
        return "none"

    def detect(self, image_rgb: np.ndarray) -> Detections:
        return Detections.empty()


@dataclass
class YoloConfig:
    weights: str = DEFAULT_YOLO_WEIGHTS  # a path, a model name ultralytics downloads, or a .yaml
    classes: list[str] = field(default_factory=lambda: ["car", "bus", "truck"])  # empty = all classes
    confidence: float = 0.25
    iou: float = 0.7
    image_size: int = 640
    max_detections: int = 300
    device: str = "cpu"


def class_ids(names: list[str]) -> list[int]:
    """COCO names -> ids; an unknown name is an error that lists the known ones."""
    unknown = [n for n in names if n not in COCO_IDS]
    if unknown:
        raise ValueError(f"unknown detector classes {unknown}; known: {', '.join(COCO_IDS)}")
    return [COCO_IDS[n] for n in names]


def ultralytics_available() -> bool:
    return importlib.util.find_spec("ultralytics") is not None


class YoloDetector:
    """YOLOv8 through ultralytics, keeping the configured COCO classes (car, bus, truck by default)."""

    name = "yolo"

    def __init__(self, **options: Any) -> None:
        self.config = YoloConfig(**options)
        self._ids = class_ids(self.config.classes) if self.config.classes else None
        try:
            from ultralytics import YOLO
        except ImportError:
            raise ImportError("the YOLO detector needs the optional extra: pip install 'vpr-mcap[yolo]'") from None
        weights = self.config.weights
        try:
            self.model = YOLO(weights)
        except Exception as exc:  # ultralytics raises assorted errors when a download fails
            if Path(weights).suffix in (".pt", ".yaml") and not Path(weights).exists():
                raise OfflineError(
                    f"YOLO weights {weights} not found and not downloadable ({exc.__class__.__name__}): "
                    f"download {weights} from https://github.com/ultralytics/assets/releases and pass its path"
                ) from None
            raise
        self._weights_id = file_fingerprint(weights)

    def config_key(self) -> str:
        return options_key(self.name, "1", {**asdict(self.config), "weights": self._weights_id})

    def detect(self, image_rgb: np.ndarray) -> Detections:
        image = to_rgb_uint8(image_rgb)
        c = self.config
        result = self.model.predict(
            np.ascontiguousarray(image[:, :, ::-1]),  # ultralytics takes numpy images as BGR
            conf=c.confidence,
            iou=c.iou,
            imgsz=c.image_size,
            max_det=c.max_detections,
            classes=self._ids,
            device=c.device,
            verbose=False,
        )[0]
        boxes = result.boxes
        xyxy = boxes.xyxy.cpu().numpy()
        h, w = image.shape[:2]
        xyxy[:, [0, 2]] = xyxy[:, [0, 2]].clip(0, w)
        xyxy[:, [1, 3]] = xyxy[:, [1, 3]].clip(0, h)
        return Detections(xyxy, boxes.cls.cpu().numpy(), boxes.conf.cpu().numpy())


def find_local_yolo_weights(weights: str = DEFAULT_YOLO_WEIGHTS) -> Path | None:
    """``weights`` as a path, else in ``$VPR_MCAP_WEIGHTS`` / ``~/.cache/vpr-mcap/weights`` (no download)."""
    from vpr_mcap.matching.superpoint_superglue import weights_directory

    for candidate in (Path(weights), weights_directory() / weights):
        if candidate.is_file():
            return candidate
    return None


def get_detector(name: str = "auto", **options: Any) -> Detector:
    """``none``, ``yolo``, or ``auto``: YOLO when ultralytics and local weights exist, else ``none``."""
    if name == "auto":
        local = find_local_yolo_weights(options.get("weights", DEFAULT_YOLO_WEIGHTS))
        if not (ultralytics_available() and local is not None):
            return NoDetector()
        name, options = "yolo", {**options, "weights": str(local)}
    if name == "none":
        return NoDetector()
    if name == "yolo":
        return YoloDetector(**options)
    raise ValueError(f"unknown detector {name!r}; choose auto, yolo or none")


def points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N,) True where a point (x, y) lies inside (borders included) any xyxy box."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if len(boxes) == 0 or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    x, y = points[:, :1], points[:, 1:]
    inside = (x >= boxes[:, 0]) & (x <= boxes[:, 2]) & (y >= boxes[:, 1]) & (y <= boxes[:, 3])
    return inside.any(axis=1)


def matches_outside_boxes(
    kpts_a: np.ndarray, kpts_b: np.ndarray, matches: np.ndarray, boxes_a: np.ndarray, boxes_b: np.ndarray
) -> np.ndarray:
    """(M,) True for matches whose ends are both outside the boxes of their own image."""
    matches = np.asarray(matches, dtype=np.int64).reshape(-1, 2)
    in_a = points_in_boxes(np.asarray(kpts_a)[matches[:, 0]], boxes_a)
    in_b = points_in_boxes(np.asarray(kpts_b)[matches[:, 1]], boxes_b)
    return ~(in_a | in_b)


