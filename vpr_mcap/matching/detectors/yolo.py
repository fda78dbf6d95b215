"""YOLOv8 vehicle boxes through ultralytics (optional extra ``vpr-mcap[yolo]``: ultralytics is AGPL-3.0)."""

from __future__ import annotations

import importlib.util
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vpr_mcap.config import check, setting
from vpr_mcap.errors import MissingExtra, OfflineError
from vpr_mcap.matching.base import options_key, to_rgb_uint8
from vpr_mcap.matching.detectors.base import Detections
from vpr_mcap.matching.runtime import check_device, resolve_device
from vpr_mcap.matching.weights import file_fingerprint

# COCO class ids (YOLOv8's training classes) of the names users are likely to ask for.
COCO_IDS = {"person": 0, "bicycle": 1, "car": 2, "motorcycle": 3, "bus": 5, "train": 6, "truck": 7}
DEFAULT_YOLO_WEIGHTS = "yolov8n.pt"


@dataclass
class YoloConfig:
    weights: str = setting(DEFAULT_YOLO_WEIGHTS, non_empty=True)  # a path, a model name ultralytics downloads, a .yaml
    # empty = all classes
    classes: list[str] = setting(default_factory=lambda: ["car", "bus", "truck"], check=lambda v: _known_classes(v))
    confidence: float = setting(0.25, ge=0, le=1)
    iou: float = setting(0.7, gt=0, le=1)
    image_size: int = setting(640, ge=32, le=8192)  # the side YOLO resizes to: its input tensor
    max_detections: int = setting(300, ge=1, le=100_000)
    device: str = setting("auto", check=check_device)  # auto | cpu | cuda; YOLO always runs in float32

    def __post_init__(self) -> None:
        check(self)  # a value given as an option (detector_options) is checked here, one line naming it


def class_ids(names: list[str]) -> list[int]:
    """COCO names -> ids; an unknown name is an error that lists the known ones."""
    unknown = [n for n in names if n not in COCO_IDS]
    if unknown:
        raise ValueError(f"unknown detector classes {unknown}; known: {', '.join(COCO_IDS)}")
    return [COCO_IDS[n] for n in names]


def _known_classes(names: list[str]) -> None:
    class_ids(names)


def ultralytics_available() -> bool:
    """True when ultralytics can be found (a finder refusing it counts as absent)."""
    try:
        return importlib.util.find_spec("ultralytics") is not None
    except (ImportError, ValueError):
        return False


class YoloDetector:
    """YOLOv8 through ultralytics, keeping the configured COCO classes (car, bus, truck by default)."""

    name = "yolo"
    Config = YoloConfig

    def __init__(self, **options: Any) -> None:
        self.config = YoloConfig(**options)
        self.device = resolve_device(self.config.device)
        self._ids = class_ids(self.config.classes) if self.config.classes else None
        try:
            from ultralytics import YOLO
        except ImportError as exc:
            raise MissingExtra("the YOLO detector (ultralytics)", "yolo", str(exc)) from None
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
        options = {k: v for k, v in asdict(self.config).items() if k != "device"}  # boxes do not follow the device
        return options_key(self.name, "1", {**options, "weights": self._weights_id})

    def detect(self, image_rgb: np.ndarray) -> Detections:
        image = to_rgb_uint8(image_rgb)
        c = self.config
        results: Any = self.model.predict(  # ultralytics annotates a stream; without stream=True it is a list
            np.ascontiguousarray(image[:, :, ::-1]),  # ultralytics takes numpy images as BGR
            conf=c.confidence,
            iou=c.iou,
            imgsz=c.image_size,
            max_det=c.max_detections,
            classes=self._ids,
            device=str(self.device),
            verbose=False,
        )
        boxes = results[0].boxes
        xyxy = boxes.xyxy.cpu().numpy()
        h, w = image.shape[:2]
        xyxy[:, [0, 2]] = xyxy[:, [0, 2]].clip(0, w)
        xyxy[:, [1, 3]] = xyxy[:, [1, 3]].clip(0, h)
        return Detections(xyxy, boxes.cls.cpu().numpy(), boxes.conf.cpu().numpy())
