"""ORB baseline (the paper's): OpenCV ORB, brute-force Hamming matching with cross-check."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from vpr_mcap.matching.base import Features, Matches, options_key, to_gray_uint8
from vpr_mcap.matching.sift import cv_matches, keypoints_to_features


@dataclass
class OrbConfig:
    max_keypoints: int = 4096  # OpenCV's default is 500; 4096 matches the SuperPoint budget
    scale_factor: float = 1.2
    n_levels: int = 8
    fast_threshold: int = 20


class OrbMatcher:
    """OpenCV ORB features; mutual nearest neighbours under Hamming distance (BFMatcher crossCheck)."""

    name = "orb"
    version = "1"

    def __init__(self, **options: object) -> None:
        self.config = OrbConfig(**options)  # type: ignore[arg-type]
        c = self.config
        self._orb = cv2.ORB_create(
            nfeatures=c.max_keypoints, scaleFactor=c.scale_factor, nlevels=c.n_levels, fastThreshold=c.fast_threshold
        )
        self._bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)

    def config_key(self) -> str:
        return options_key(self.name, self.version, asdict(self.config))

    def extract(self, image_rgb: np.ndarray) -> Features:
        gray = to_gray_uint8(image_rgb)
        kps, desc = self._orb.detectAndCompute(gray, None)
        return keypoints_to_features(kps, desc, 32, np.uint8, gray.shape)

    def match(self, a: Features, b: Features) -> Matches:
        if len(a) == 0 or len(b) == 0:
            return Matches(np.zeros((0, 2)), np.zeros(0))
        found = self._bf.match(a.descriptors, b.descriptors)
        return cv_matches([(m.queryIdx, m.trainIdx, m.distance) for m in found])
