# Matched-ICP features of one stage of the pair pass (vpr.StageFeatures, vpr_mcap/messages.py)
string stage                    # matches, dynamic or ransac
int32 n_matches                 # matches surviving this stage
int32 n_with_depth              # of those, with a 3-D point at both ends
bool icp_ok
string icp_status               # ok, too_few_pairs, degenerate
float64[] rotation              # row-major 3x3, reference <- query camera
float64[] translation           # metres
float64 sum_euler_deg           # NaN when ICP did not run (icp_status)
float64 norm_t_m                # NaN when ICP did not run
float64 icp_rmse_m              # residual RMS of the matched points after ICP, m; NaN when not run
