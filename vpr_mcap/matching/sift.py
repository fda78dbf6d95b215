"""SIFT baseline (the paper's): OpenCV SIFT, brute-force L2 k=2 nearest neighbours, Lowe ratio 0.75."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from vpr_mcap.matching.base import Features, Matches, options_key, to_gray_uint8


@dataclass
class SiftConfig:
    max_keypoints: int = 0  # 0 = OpenCV's default: keep all
    contrast_threshold: float = 0.04
    edge_threshold: float = 10.0
    ratio: float = 0.75  # Lowe's ratio test


class SiftMatcher:
    """OpenCV SIFT features; a match is kept if nearest / second-nearest distance < ratio."""

    name = "sift"
    version = "1"

    def __init__(self, **options: object) -> None:
        self.config = SiftConfig(**options)  # type: ignore[arg-type]
        c = self.config
        self._sift = cv2.SIFT_create(
            nfeatures=c.max_keypoints, contrastThreshold=c.contrast_threshold, edgeThreshold=c.edge_threshold
        )
        self._bf = cv2.BFMatcher(cv2.NORM_L2)

    def config_key(self) -> str:
        return options_key(self.name, self.version, asdict(self.config))

    def extract(self, image_rgb: np.ndarray) -> Features:
        gray = to_gray_uint8(image_rgb)
        kps, desc = self._sift.detectAndCompute(gray, None)
        return keypoints_to_features(kps, desc, 128, np.float32, gray.shape)

    def match(self, a: Features, b: Features) -> Matches:
        if len(a) < 2 or len(b) < 2:
            return Matches(np.zeros((0, 2)), np.zeros(0))
        pairs = self._bf.knnMatch(a.descriptors, b.descriptors, k=2)
        good = [(m.queryIdx, m.trainIdx, m.distance) for m, n in pairs if m.distance < self.config.ratio * n.distance]
        return cv_matches(good)


def keypoints_to_features(
    kps: tuple, desc: np.ndarray | None, dim: int, dtype: type, shape: tuple[int, ...]
) -> Features:
    """OpenCV keypoints + descriptors -> :class:`Features` (score = detector response)."""
    xy = np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2)
    scores = np.array([k.response for k in kps], dtype=np.float32)
    if desc is None:
        desc = np.zeros((0, dim), dtype=dtype)
    return Features(xy, desc.astype(dtype), scores, (shape[1], shape[0]))


def cv_matches(good: list[tuple[int, int, float]]) -> Matches:
    """(query, train, distance) triples -> :class:`Matches`; score = 1 / (1 + distance)."""
    if not good:
        return Matches(np.zeros((0, 2)), np.zeros(0))
    arr = np.array(good, dtype=np.float64)
    return Matches(arr[:, :2].astype(np.int64), 1.0 / (1.0 + arr[:, 2]))
