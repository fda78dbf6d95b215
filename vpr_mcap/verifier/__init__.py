"""The verifier: one small module that scores a pair, used by ``annotate --model`` and by ``learn``.

Load a model JSON (validated), turn a pair's columns into its features, score, calibrated
probability, accept/reject. No scikit-learn at scoring time; training lives in ``vpr_mcap.learn``.

Example: ``score, probability, accepted = assess_pair(load_verifier("model.json"), pair_features_msg)``.
"""

from vpr_mcap.verifier.features import Columns, Feature, columns_of_rows, design_matrix, failure_fill, parse_feature
from vpr_mcap.verifier.model import (
    Assessment,
    Calibration,
    Linear,
    Trees,
    Verifier,
    load_models,
    load_verifier,
    read_json,
)
from vpr_mcap.verifier.rows import assess_pair, pair_rows

__all__ = ["Assessment", "Calibration", "Columns", "Feature", "Linear", "Trees", "Verifier",
           "assess_pair", "columns_of_rows", "design_matrix", "failure_fill", "load_models", "load_verifier",
           "pair_rows", "parse_feature", "read_json"]
