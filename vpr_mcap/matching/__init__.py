"""Matching stage: feature extractors and matchers (one method = one of each), dynamic-object detectors and
filter, RANSAC.

``get_method(name)`` builds a method; ``FrameMatchingStage`` runs the per-frame work once (cached) and
``match_frames`` the per-pair work. Extractors, matchers and detectors are plugins (:mod:`vpr_mcap.registry`).
See ``docs/matching.md``.
"""

from vpr_mcap.matching.base import Extractor, Features, Matcher, Matches
from vpr_mcap.matching.cache import FrameCache
from vpr_mcap.matching.detectors.base import Detections, Detector, NoDetector
from vpr_mcap.matching.dynamic import get_detector, matches_outside_boxes
from vpr_mcap.matching.methods import METHODS, Method, available_methods, default_method_name, get_method
from vpr_mcap.matching.pipeline import FrameMatchingStage, FrameResult, MatchingConfig, PairMatchResult, match_frames
from vpr_mcap.matching.preprocess import bonnet_rows_for, crop_bottom, default_bonnet_rows, resize
from vpr_mcap.matching.ransac import essential_inliers

__all__ = [
    "METHODS",
    "Detections",
    "Detector",
    "Extractor",
    "Features",
    "FrameCache",
    "FrameMatchingStage",
    "FrameResult",
    "Matcher",
    "Matches",
    "MatchingConfig",
    "Method",
    "NoDetector",
    "PairMatchResult",
    "available_methods",
    "bonnet_rows_for",
    "crop_bottom",
    "default_bonnet_rows",
    "default_method_name",
    "essential_inliers",
    "get_detector",
    "get_method",
    "match_frames",
    "matches_outside_boxes",
    "resize",
]
