"""ORB features (the paper's baseline): OpenCV ORB with 4096 keypoints, 32-byte binary descriptors."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vpr_mcap.config import check, setting
from vpr_mcap.matching.extractors.opencv import OpenCvExtractor


@dataclass
class OrbConfig:
    max_keypoints: int = setting(4096, ge=1, le=1_000_000)  # OpenCV's default is 500; 4096: the SuperPoint budget
    scale_factor: float = setting(1.2, gt=1, le=4)  # the pyramid's scale step (OpenCV needs > 1)
    n_levels: int = setting(8, ge=1, le=32)
    fast_threshold: int = setting(20, ge=1, le=255)  # on 8-bit intensity differences

    def __post_init__(self) -> None:
        check(self)  # a value given as an option (matcher_options, ...) is checked here, one line naming it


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
