"""Nearest-neighbour matching of descriptors (brute force): Lowe's ratio test, or mutual nearest neighbours.

The distance follows the descriptors: Hamming for binary (uint8) ones, L2 for float ones. A match's score is
``1 / (1 + distance)``. These are the paper's SIFT (ratio 0.75) and ORB (cross-check) matchers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from vpr_mcap.config import check, setting
from vpr_mcap.matching.base import Features, Matches, no_matches
from vpr_mcap.registry import Configured


def _norm(f: Features) -> int:
    return cv2.NORM_HAMMING if f.descriptors.dtype == "uint8" else cv2.NORM_L2


def cv_matches(good: list[tuple[int, int, float]]) -> Matches:
    """(query, train, distance) triples -> :class:`Matches`; score = 1 / (1 + distance)."""
    if not good:
        return no_matches()
    arr = np.array(good, dtype=np.float64)
    return Matches(arr[:, :2].astype(np.int64), 1.0 / (1.0 + arr[:, 2]))


@dataclass
class RatioConfig:
    # keep a match if nearest / second-nearest distance < ratio (Lowe): 0 or less keeps none, above 1 all (no test)
    ratio: float = setting(0.75, gt=0, le=1)

    def __post_init__(self) -> None:
        check(self)  # a value given as an option (matcher_options) is checked here, one line naming it


class RatioMatcher:
    """k=2 nearest neighbours of every descriptor of ``a`` in ``b``; kept when the ratio test passes."""

    name = "nn-ratio"
    Config = RatioConfig
    thread_safe = True  # a new OpenCV matcher per call

    def __init__(self, **options: Any) -> None:  # checked by the Config dataclass
        self.config = RatioConfig(**options)

    def match(self, a: Features, b: Features) -> Matches:
        if len(a) < 2 or len(b) < 2:
            return no_matches()
        pairs = cv2.BFMatcher(_norm(a)).knnMatch(a.descriptors, b.descriptors, k=2)
        ratio = self.config.ratio
        return cv_matches([(m.queryIdx, m.trainIdx, m.distance) for m, n in pairs if m.distance < ratio * n.distance])


class MutualMatcher(Configured):
    """Mutual nearest neighbours (OpenCV's cross-check); no options."""

    name = "nn-mutual"
    thread_safe = True

    def match(self, a: Features, b: Features) -> Matches:
        if len(a) == 0 or len(b) == 0:
            return no_matches()
        found = cv2.BFMatcher(_norm(a), crossCheck=True).match(a.descriptors, b.descriptors)
        return cv_matches([(m.queryIdx, m.trainIdx, m.distance) for m in found])
