"""Matching stage: feature extractors and matchers behind one interface, dynamic-object filter, RANSAC.

``get_matcher(name)`` builds a matcher; ``FrameMatchingStage`` runs the per-frame work once (cached)
and ``match_frames`` the per-pair work. See ``docs/matching.md``.
"""

from vpr_mcap.matching.base import (
    Features,
    Matcher,
    Matches,
    available_matchers,
    default_matcher_name,
    get_matcher,
)
from vpr_mcap.matching.cache import FrameCache
from vpr_mcap.matching.dynamic import Detections, Detector, NoDetector, get_detector, matches_outside_boxes
from vpr_mcap.matching.pipeline import FrameMatchingStage, FrameResult, MatchingConfig, PairMatchResult, match_frames
from vpr_mcap.matching.preprocess import bonnet_rows_for, crop_bottom, default_bonnet_rows, resize
from vpr_mcap.matching.ransac import essential_inliers

__all__ = [
    "Detections",
    "Detector",
    "Features",
    "FrameCache",
    "FrameMatchingStage",
    "FrameResult",
    "Matcher",
    "Matches",
    "MatchingConfig",
    "NoDetector",
    "PairMatchResult",
    "available_matchers",
    "bonnet_rows_for",
    "crop_bottom",
    "default_bonnet_rows",
    "essential_inliers",
    "get_detector",
    "get_matcher",
    "match_frames",
    "matches_outside_boxes",
    "resize",
]
