"""SIFT features (the paper's baseline): OpenCV SIFT with its defaults, all keypoints."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from vpr_mcap.matching.base import Features, options_key, to_gray_uint8
from vpr_mcap.matching.extractors.opencv import keypoints_to_features


@dataclass
class SiftConfig:
    max_keypoints: int = 0  # 0 = OpenCV's default: keep all
    contrast_threshold: float = 0.04
    edge_threshold: float = 10.0


class SiftExtractor:
    """OpenCV SIFT keypoints and 128-d float descriptors of the gray image."""

    name = "sift"
    version = "1"
    Config = SiftConfig

    def __init__(self, **options: Any) -> None:  # checked by the Config dataclass
        self.config = c = SiftConfig(**options)
        self._sift = cv2.SIFT_create(  # pyright: ignore[reportAttributeAccessIssue]  # cv2's stubs omit the factories
            nfeatures=c.max_keypoints, contrastThreshold=c.contrast_threshold, edgeThreshold=c.edge_threshold
        )

    def config_key(self) -> str:
        return options_key(self.name, self.version, asdict(self.config))

    def extract(self, image_rgb: np.ndarray) -> Features:
        gray = to_gray_uint8(image_rgb)
        kps, desc = self._sift.detectAndCompute(gray, None)
        return keypoints_to_features(kps, desc, 128, np.float32, gray.shape)
