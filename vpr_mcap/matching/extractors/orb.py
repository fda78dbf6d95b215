"""ORB features (the paper's baseline): OpenCV ORB with 4096 keypoints, 32-byte binary descriptors."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vpr_mcap.matching.extractors.opencv import OpenCvExtractor


@dataclass
class OrbConfig:
    max_keypoints: int = 4096  # OpenCV's default is 500; 4096 matches the SuperPoint budget
    scale_factor: float = 1.2
    n_levels: int = 8
    fast_threshold: int = 20


class OrbExtractor(OpenCvExtractor):
    """OpenCV ORB keypoints and binary descriptors of the gray image."""

    name = "orb"
    Config = OrbConfig
    descriptor = (32, np.uint8)  # 256 bits

    def detector(self) -> cv2.ORB:
        c = self.config
        # cv2's stubs omit the feature factories:
        return cv2.ORB_create(  # pyright: ignore[reportAttributeAccessIssue]
            nfeatures=c.max_keypoints, scaleFactor=c.scale_factor, nlevels=c.n_levels,
            fastThreshold=c.fast_threshold)
