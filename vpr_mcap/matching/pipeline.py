"""The matching stage: per-frame work (crop, extract, detect; cached) and per-pair work (match, filter).

Per frame: bonnet crop -> optional resize -> features + dynamic-object boxes, cached per
(drive, timestamp, configuration). Per pair: match -> drop matches on dynamic objects -> RANSAC on
the essential matrix. Every match keeps its fate, so each stage's survivors can be shown.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from vpr_mcap.choices import Device, Precision, RansacMethod
from vpr_mcap.config import check, setting
from vpr_mcap.contract import FATE_DYNAMIC, FATE_KEPT, FATE_RANSAC
from vpr_mcap.matching.base import Features
from vpr_mcap.matching.cache import FrameCache
from vpr_mcap.matching.detectors.base import Detections, Detector
from vpr_mcap.matching.dynamic import get_detector, matches_outside_boxes, resolve_detector
from vpr_mcap.matching.methods import Method, get_method
from vpr_mcap.matching.preprocess import default_bonnet_rows, prepare
from vpr_mcap.matching.ransac import DEFAULT_RANSAC, essential_inliers
from vpr_mcap.matching.runtime import check_device, precision_line
from vpr_mcap.matching.weights import received_options
from vpr_mcap.text import NOTICE

log = logging.getLogger(__name__)



@dataclass
class MatchingConfig:
    """The method (extractor + matcher), the detector, the frame preparation and the RANSAC filter."""

    # a named method (matching/methods.py; "auto": superpoint-superglue > aliked-lightglue > sift), or with
    # ``extractor`` set, a matcher plugin (the method is then "<extractor>-<matcher>"); annotate takes several,
    # comma-separated ("sift,orb": one pass, a lane per method, annotate/lanes.py)
    matcher: str = setting("auto", non_empty=True, help="the method (auto: the best one available offline; see "
                           "`vpr-mcap plugins`)")
    # a named method's: routed to both by name (a received file's: without this machine's paths)
    matcher_options: dict[str, Any] = setting(default_factory=dict, local=received_options)
    extractor: str | None = setting(None, non_empty=True)  # an extractor plugin, with the matcher plugin ``matcher``
    extractor_options: dict[str, Any] = setting(default_factory=dict, local=received_options)
    bonnet_rows: int | None = setting(None, ge=0)  # None: 160 rows per 960 (RobotCar centre camera), scaled
    # resized after the bonnet is cropped; None: full size
    max_side: int | None = setting(None, ge=1, le=16384, help="resize frames so the longer side is at most this")
    detector: str = setting("auto", non_empty=True)  # "auto": yolo when ultralytics and local weights exist, else none
    detector_options: dict[str, Any] = setting(default_factory=dict, local=received_options)
    # the torch extractor, matcher and detector; cuda:N for one GPU of several
    device: str = setting(Device.AUTO, check=check_device, help="where the networks run (auto: CUDA if present)")
    precision: Precision = setting(Precision.FP32, help="matcher (and SuperPoint) precision (fp32: the reference; "
                                   "auto: bf16 where measured safe)")  # matching/runtime.py
    ransac_method: RansacMethod = setting(DEFAULT_RANSAC, help="essential-matrix estimator (paper: the paper's "
                                          "cv2.RANSAC)")  # docs/matching.md
    ransac_threshold_px: float = setting(1.0, gt=0)
    ransac_confidence: float = setting(0.999, gt=0, lt=1)

    def __post_init__(self) -> None:
        check(self)  # a config file's typo fails here, not after the first frames


@dataclass
class FrameResult:
    """One prepared frame: K and size of the image the matcher saw, its features and detections.

    Keypoints are in that image's pixels; ``to_original`` maps them back to the input frame.
    """

    drive_id: str
    timestamp_ns: int
    K: np.ndarray
    image_size: tuple[int, int]
    bonnet_rows: int
    scale: tuple[float, float]
    features: Features
    detections: Detections

    def to_original(self, points: np.ndarray) -> np.ndarray:
        """Pixel xy in the prepared image -> pixel xy in the frame given to ``process_frame``."""
        s = np.asarray(self.scale, dtype=np.float64)
        return (np.asarray(points, dtype=np.float64) + 0.5) / s - 0.5


@dataclass
class PairMatchResult:
    """All matches of a pair with the mask of each filter and each match's fate.

    ``keep_ransac`` is False for matches removed before RANSAC; survivors = ``keep_ransac``.
    """

    matches: np.ndarray  # (M,2) indices into frame a / frame b features
    scores: np.ndarray  # (M,)
    keep_dynamic: np.ndarray  # (M,) bool: both ends outside dynamic-object boxes
    keep_ransac: np.ndarray  # (M,) bool: survived dynamic filter and is an essential-matrix inlier
    fates: np.ndarray  # (M,) str: "dynamic", "ransac" (removed there) or "kept"
    pts_a: np.ndarray  # (M,2) pixel xy in frame a's prepared image
    pts_b: np.ndarray  # (M,2)

    @property
    def kept(self) -> np.ndarray:
        """(K,2) matches that survived every filter."""
        return self.matches[self.keep_ransac]

    def counts(self) -> dict[str, int]:
        """Matches after each stage: raw, after the dynamic filter, after RANSAC."""
        return {
            "matches": len(self.matches),
            "after_dynamic": int(self.keep_dynamic.sum()),
            "after_ransac": int(self.keep_ransac.sum()),
        }


def match_frames(frame_a: FrameResult, frame_b: FrameResult, method: Method, config: MatchingConfig) -> PairMatchResult:
    """Match two prepared frames, then filter by dynamic objects and by RANSAC."""
    fa, fb = frame_a.features, frame_b.features
    m = method.match(fa, fb)
    pts_a, pts_b = fa.keypoints[m.indices[:, 0]], fb.keypoints[m.indices[:, 1]]
    keep_dynamic = matches_outside_boxes(
        fa.keypoints, fb.keypoints, m.indices, frame_a.detections.boxes, frame_b.detections.boxes
    )
    keep_ransac = np.zeros(len(m), dtype=bool)
    keep_ransac[keep_dynamic] = essential_inliers(
        pts_a[keep_dynamic],
        pts_b[keep_dynamic],
        frame_a.K,
        frame_b.K,
        config.ransac_threshold_px,
        config.ransac_confidence,
        config.ransac_method,
    )
    fates = np.full(len(m), FATE_KEPT, dtype="<U7")
    fates[keep_dynamic & ~keep_ransac] = FATE_RANSAC
    fates[~keep_dynamic] = FATE_DYNAMIC
    return PairMatchResult(m.indices, m.scores, keep_dynamic, keep_ransac, fates, pts_a, pts_b)


def check_frame_arrays(arrays: dict[str, np.ndarray]) -> None:
    """The schema of a frame's cache entry: features and detections that rebuild, with consistent lengths."""
    Features.from_arrays(arrays)
    det = Detections.from_arrays(arrays)
    if not len(det.boxes) == len(det.class_ids) == len(det.scores):
        raise ValueError(f"{len(det.boxes)} boxes, {len(det.class_ids)} class ids, {len(det.scores)} scores")


def choice_lines(config: MatchingConfig, method: Method, detector: Detector, detector_why: str) -> list[str]:
    """What a run says before it starts: the method it resolved (and why, for ``auto``) and the detector, or why
    the detector is off (then the ``+yolo`` variants equal the ones without)."""
    asked = config.matcher if config.extractor is None else f"{config.extractor} + {config.matcher}"
    lines = [f"matcher: auto → {method.name}: {method.chosen_because}" if method.chosen_because
             else f"matcher: {method.name}" + ("" if asked == method.name else f" ({asked})")]
    if detector.name == "none":
        off = detector_why if config.detector == "auto" else "detector none configured"
        lines.append(f"detector: off — {off}; the +yolo variants equal the ones without")
    else:
        lines.append(f"detector: {detector.name}"
                     + (f" ({detector_why})" if detector_why not in ("", "given", "as configured") else ""))
    precision = {precision_line(plugin) for plugin in (method.extractor, method.matcher)}  # one line, said once
    return lines + sorted(line for line in precision if line)


def announce(stage: FrameMatchingStage) -> None:
    """Log the stage's :func:`choice_lines` as notices: every run shows them (not only with -v), before its work."""
    for line in stage.choices:
        log.log(NOTICE, line)


class FrameMatchingStage:
    """Holds one method and detector; prepares frames once (cache) and matches pairs of them."""

    def __init__(
        self,
        config: MatchingConfig | None = None,
        cache: FrameCache | None = None,
        method: Method | None = None,
        detector: Detector | None = None,
    ) -> None:
        self.config = c = config or MatchingConfig()
        self.cache = cache if cache is not None else FrameCache()
        runtime = {"device": c.device, "precision": c.precision}
        self.method = method or get_method(c.matcher, c.matcher_options, c.extractor, c.extractor_options, runtime)
        detector_why = "given"
        if detector is None:
            name, options, detector_why = resolve_detector(c.detector, **c.detector_options)
            detector = get_detector(name, runtime, **options)
        self.detector = detector
        self.choices = choice_lines(c, self.method, detector, detector_why)
        self.extractions = 0  # frames whose features were computed (not read from the cache)

    def frame_key(self, bonnet_rows: int) -> str:
        """Everything that changes a frame's cached result."""
        return "+".join(
            [self.method.config_key(), self.detector.config_key(), f"crop{bonnet_rows}", f"max{self.config.max_side}"]
        )

    def process_frame(
        self, drive_id: str, timestamp_ns: int, image: np.ndarray, K: np.ndarray, bonnet_rows: int | None = None
    ) -> FrameResult:
        """Crop, resize, extract and detect (or read the cache) for one RGB frame with intrinsics K.

        ``bonnet_rows`` overrides the configuration; pass 0 for frames that are already cropped.
        """
        rows = bonnet_rows if bonnet_rows is not None else self.config.bonnet_rows
        if rows is None:
            rows = default_bonnet_rows(image.shape[0])
        prepared, K2, scale = prepare(image, K, rows, self.config.max_side)

        def compute() -> dict[str, np.ndarray]:
            self.extractions += 1
            return {**self.method.extract(prepared).to_arrays(), **self.detector.detect(prepared).to_arrays()}

        arrays = self.cache.get_or_compute(drive_id, timestamp_ns, self.frame_key(rows), compute, check_frame_arrays)
        return FrameResult(
            drive_id=drive_id,
            timestamp_ns=int(timestamp_ns),
            K=K2,
            image_size=(prepared.shape[1], prepared.shape[0]),
            bonnet_rows=rows,
            scale=scale,
            features=Features.from_arrays(arrays),
            detections=Detections.from_arrays(arrays),
        )

    def match_frames(self, frame_a: FrameResult, frame_b: FrameResult) -> PairMatchResult:
        """:func:`match_frames` with this stage's method and configuration."""
        return match_frames(frame_a, frame_b, self.method, self.config)
