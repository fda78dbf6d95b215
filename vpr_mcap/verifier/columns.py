"""The verifier's vocabulary: which per-pair columns are measurements, which are ICP outputs, which way is "same place".

Shared by the Parquet schema (``vpr_mcap.learn.schema``), training and the scoring in ``annotate``, so a
column means one thing everywhere.
"""

from __future__ import annotations

__all__ = ["ACCEPT", "REJECT", "UNDECIDED", "DECISIONS",
           "ICP_OK", "ICP_FAILED", "ICP_STATUSES", "ICP_COLUMNS", "ICP_FAILED_FEATURE", "FEATURE_COLUMNS",
           "NOT_FEATURES", "DIRECTION"]

# icp_status values: ok, the two reasons matched ICP reports (vpr_mcap.geometry.icp), and "failed" for
# the published EE5346 features, whose sentinels say that ICP failed but not why.
ICP_OK = "ok"
ICP_FAILED = "failed"
ICP_STATUSES = (ICP_OK, "too_few_pairs", "degenerate", ICP_FAILED)

# A verifier's three outcomes for a pair (the ``decision`` column and PairFeatures field; "" / null: no model).
ACCEPT, REJECT, UNDECIDED = "accept", "reject", "undecided"
DECISIONS = (ACCEPT, REJECT, UNDECIDED)

# Columns computed by matched ICP: null exactly where it did not run (icp_status other than "ok").
ICP_COLUMNS = ("sum_euler_deg", "norm_t_m", "icp_rmse_m")

# 1.0 where icp_status is not "ok", 0.0 where it is: derived from icp_status, not a column.
ICP_FAILED_FEATURE = "icp_failed"

# Columns that may be used as features (numeric, per row).
FEATURE_COLUMNS = (
    "n_matches", *ICP_COLUMNS, "n_points_3d", "n_matches_raw", "n_matches_dynamic", "n_matches_ransac",
    "n_keypoints_query", "n_keypoints_reference", "depth_coverage_query", "depth_coverage_reference",
    "published_sum_euler", "published_norm_t", "pair_score",
)

# Columns that are not measurements of a pair: the answer, what defines it, and what the model made.
NOT_FEATURES = {
    "label": "it is the answer the model is trained to give",
    "distance_m": "it is the ground-truth distance that defines the label",
    "score": "it is a verifier's output",
    "probability": "it is a verifier's output",
    "accepted": "it is a verifier's output",
    "decision": "it is a verifier's output",
    "icp_ok": f"use {ICP_FAILED_FEATURE!r}, the 0/1 form of icp_status",
}

# +1: a larger value means "more likely the same place"; -1: less likely; 0: no known direction. The
# monotone gradient-boosted verifier is constrained to these directions. The published rows 2 and 3
# are 0: their sentinels (-3 and 540 in one row) sit at both ends of the scale.
DIRECTION = {
    "n_matches": 1, "n_points_3d": 1, "n_matches_raw": 1, "n_matches_dynamic": 1, "n_matches_ransac": 1,
    "sum_euler_deg": -1, "norm_t_m": -1, "icp_rmse_m": -1, ICP_FAILED_FEATURE: -1,
    "depth_coverage_query": 0, "depth_coverage_reference": 0,
    "n_keypoints_query": 0, "n_keypoints_reference": 0, "published_sum_euler": 0, "published_norm_t": 0,
    "pair_score": 1,
}
