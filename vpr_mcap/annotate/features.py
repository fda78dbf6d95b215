"""The pair pass's geometry: 3-D points of the matches that survive each stage, matched ICP, pose features.

ICP runs three times per pair, on the matches after each filter (stage ``matches``, ``dynamic``,
``ransac``), so every ablation of the paper can be read from one file. The pair's headline numbers are
those of the last stage. Unknown values are written explicitly (label and accepted -1; score,
probability and distance NaN; the pose features NaN where ICP could not run, with ``icp_status``
saying why): proto3 reads an unset number as 0, which would look like a real answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vpr_mcap.annotate.frames import PreparedFrame
from vpr_mcap.contract import STAGE_DYNAMIC, STAGE_MATCHES, STAGE_RANSAC
from vpr_mcap.geometry.icp import align_matched, pose_features
from vpr_mcap.matching import PairMatchResult
from vpr_mcap.messages import PairFeatures, StageFeatures


def stage_masks(match: PairMatchResult) -> dict[str, np.ndarray]:
    """(M,) bool per stage (:data:`vpr_mcap.contract.STAGES`, in order): which matches survive it."""
    return {STAGE_MATCHES: np.ones(len(match.matches), dtype=bool), STAGE_DYNAMIC: match.keep_dynamic,
            STAGE_RANSAC: match.keep_ransac}


@dataclass
class MatchedPoints:
    """3-D points (M, 3) of each match's two ends, each in its own camera frame, and (M,) whether both exist."""

    query: np.ndarray
    reference: np.ndarray
    depth: np.ndarray


def matched_points(query: PreparedFrame, reference: PreparedFrame, match: PairMatchResult) -> MatchedPoints:
    """The 3-D points of every match, from the frames' per-keypoint points (computed once per pair)."""
    pq = query.points[match.matches[:, 0]].reshape(-1, 3)
    pr = reference.points[match.matches[:, 1]].reshape(-1, 3)
    return MatchedPoints(pq, pr, np.asarray(np.isfinite(pq).all(axis=1) & np.isfinite(pr).all(axis=1)))


def stage_features(name: str, keep: np.ndarray, pq: np.ndarray, pr: np.ndarray, depth: np.ndarray) -> StageFeatures:
    """ICP on the matches of one stage that have depth at both ends: ``p_ref = R p_query + t``."""
    use = keep & depth
    icp = align_matched(pq[use], pr[use])
    sum_euler, norm_t = pose_features(icp)
    return StageFeatures(stage=name, n_matches=int(keep.sum()), n_with_depth=int(use.sum()), icp_ok=icp.ok,
                         icp_status=icp.status, rotation=icp.R.ravel().tolist(), translation=icp.t.tolist(),
                         sum_euler_deg=sum_euler, norm_t_m=norm_t, icp_rmse_m=icp.rmse_m)


def depth_coverage(frame: PreparedFrame) -> float:
    """Fraction of the frame's keypoints that got a LiDAR point (NaN for a frame without keypoints)."""
    has_point = np.isfinite(frame.points).all(axis=1)
    return float(has_point.mean()) if has_point.size else math.nan


def pair_features(query: PreparedFrame, reference: PreparedFrame, match: PairMatchResult, points: MatchedPoints,
                  method: str, label: int, distance_m: float, pair_index: int = 0) -> PairFeatures:
    """One ``vpr.PairFeatures`` message: counts after every stage, per-stage ICP, the final stage's pose."""
    stages = [stage_features(name, keep, points.query, points.reference, points.depth)
              for name, keep in stage_masks(match).items()]
    final = stages[-1]
    return PairFeatures(
        query_drive=query.drive.name, reference_drive=reference.drive.name,
        query_timestamp=query.timestamp_ns, reference_timestamp=reference.timestamp_ns, method=method,
        n_keypoints_query=len(query.result.features), n_keypoints_reference=len(reference.result.features),
        n_matches_raw=len(match.matches), n_matches_dynamic=int(match.keep_dynamic.sum()),
        n_matches_ransac=int(match.keep_ransac.sum()), n_matches=final.n_with_depth,
        rotation=list(final.rotation), translation=list(final.translation), sum_euler_deg=final.sum_euler_deg,
        norm_t_m=final.norm_t_m, icp_ok=final.icp_ok, icp_status=final.icp_status, icp_rmse_m=final.icp_rmse_m,
        label=int(label), score=math.nan, probability=math.nan, accepted=-1,
        distance_m=float(distance_m) if np.isfinite(distance_m) else math.nan, stages=stages, pair_index=pair_index,
        depth_coverage_query=depth_coverage(query), depth_coverage_reference=depth_coverage(reference),
    )

