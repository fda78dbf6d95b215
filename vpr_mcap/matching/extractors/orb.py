"""ORB features (the paper's baseline): OpenCV ORB with 4096 keypoints, 32-byte binary descriptors."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from vpr_mcap.matching.base import Features, options_key, to_gray_uint8
from vpr_mcap.matching.extractors.opencv import keypoints_to_features


@dataclass
class OrbConfig:
    max_keypoints: int = 4096  # OpenCV's default is 500; 4096 matches the SuperPoint budget
    scale_factor: float = 1.2
    n_levels: int = 8
    fast_threshold: int = 20


class OrbExtractor:
    """OpenCV ORB keypoints and binary descriptors of the gray image."""

    name = "orb"
    version = "1"
    Config = OrbConfig

    def __init__(self, **options: Any) -> None:  # checked by the Config dataclass
        self.config = c = OrbConfig(**options)
        self._orb = cv2.ORB_create(  # pyright: ignore[reportAttributeAccessIssue]  # cv2's stubs omit the factories
            nfeatures=c.max_keypoints, scaleFactor=c.scale_factor, nlevels=c.n_levels, fastThreshold=c.fast_threshold
        )

    def config_key(self) -> str:
        return options_key(self.name, self.version, asdict(self.config))

    def extract(self, image_rgb: np.ndarray) -> Features:
        gray = to_gray_uint8(image_rgb)
        kps, desc = self._orb.detectAndCompute(gray, None)
        return keypoints_to_features(kps, desc, 32, np.uint8, gray.shape)
