# One verified image pair: what vpr-mcap annotate writes on /vpr/pair_features (vpr.PairFeatures,
# vpr_mcap/messages.py; docs/channels.md). Times are int64 nanoseconds, the log times of the two images.
string query_drive
string reference_drive
int64 query_timestamp
int64 reference_timestamp
string method                   # matcher, e.g. aliked-lightglue
int32 n_keypoints_query
int32 n_keypoints_reference
int32 n_matches_raw             # matcher output
int32 n_matches_dynamic         # after dropping matches on vehicles
int32 n_matches_ransac          # after essential-matrix RANSAC
int32 n_matches                 # after all stages, with depth
float64[] rotation              # final ICP rotation, row-major 3x3
float64[] translation
float64 sum_euler_deg
float64 norm_t_m
bool icp_ok
int32 label                     # 1 same place, 0 not, -1 unknown
float64 score                   # the verifier's score (log-odds); NaN without a model
float64 distance_m              # ground-truth or INS distance; NaN if unknown
vpr_mcap_msgs/StageFeatures[] stages
string icp_status               # final stage: ok, too_few_pairs, degenerate
int32 pair_index                # position of the pair in the run's pair list (0-based)
string scored_method            # method variant the score is for; empty when unscored
float64 icp_rmse_m              # final stage; NaN when ICP did not run
float64 depth_coverage_query    # fraction of query keypoints with a LiDAR point
float64 depth_coverage_reference
float64 probability             # calibrated P(same place); NaN without such a model
int32 accepted                  # the model's decision: 1 accept, 0 not accepted, -1 none
string decision                 # accept, reject or undecided; empty without a model
