"""SIFT features (the paper's baseline): OpenCV SIFT with its defaults, all keypoints."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vpr_mcap.config import check, setting
from vpr_mcap.matching.extractors.opencv import OpenCvExtractor


@dataclass
class SiftConfig:
    max_keypoints: int = setting(0, ge=0, le=1_000_000)  # 0 = OpenCV's default: keep all
    contrast_threshold: float = setting(0.04, ge=0, le=1)
    edge_threshold: float = setting(10.0, gt=0)

    def __post_init__(self) -> None:
        check(self)  # a value given as an option (matcher_options, ...) is checked here, one line naming it


class SiftExtractor(OpenCvExtractor):
    """OpenCV SIFT keypoints and 128-d float descriptors of the gray image."""

    name = "sift"
    Config = SiftConfig
    descriptor = (128, np.float32)

    def detector(self) -> cv2.SIFT:
        c = self.config
        # cv2's stubs omit the feature factories:
        return cv2.SIFT_create(  # pyright: ignore[reportAttributeAccessIssue]
            nfeatures=c.max_keypoints, contrastThreshold=c.contrast_threshold,
            edgeThreshold=c.edge_threshold)
