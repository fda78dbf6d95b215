"""The detector interface: dynamic-object boxes of one image, and the detector that finds none."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from vpr_mcap.registry import Configured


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


class NoDetector(Configured):
    """Detects nothing: the filter keeps every match (used when YOLO is not installed/available); no options."""

    name = "none"
    thread_safe = True

    def config_key(self) -> str:
        return "none"

    def detect(self, image_rgb: np.ndarray) -> Detections:
        return Detections.empty()
