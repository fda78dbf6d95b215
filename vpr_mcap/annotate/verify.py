"""The pair pass: everything done per pair, as one pure function of the configuration and the two frames.

Match, drop matches on dynamic objects, essential-matrix RANSAC (the matching stage), take the 3-D points of
the matches once, matched ICP after each filter, the pair's features, the verifier's score, probability and
decision when a model is given (:mod:`vpr_mcap.verifier`),
and each match's fate as drawn. The processors in :mod:`vpr_mcap.annotate.processors` call it for every
pair of a query frame and write what it returns.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vpr_mcap.annotate.candidates import LabelledPair
from vpr_mcap.annotate.features import MatchedPoints, matched_points, pair_features
from vpr_mcap.annotate.frames import PreparedFrame
from vpr_mcap.contract import FATE_KEPT, FATE_NO_DEPTH
from vpr_mcap.errors import InputError
from vpr_mcap.matching import FrameMatchingStage, PairMatchResult
from vpr_mcap.verifier import assess_pair


@dataclass
class VerifiedPair:
    """One pair after the pair pass: its reference frame, matches, 3-D points, fates and features message."""

    pair: LabelledPair
    reference: PreparedFrame
    match: PairMatchResult
    points: MatchedPoints
    fates: np.ndarray  # (M,) per match: dynamic, ransac, kept (used by ICP) or no_depth
    features: Any  # vpr.PairFeatures


@dataclass
class QueryPairs:
    """A query frame and a batch of its verified pairs, in pair-list order (what ``@pairs`` carries): pairs
    ``first`` to ``first + len(pairs) - 1`` of the frame's ``total``. A frame with many pairs comes in several
    batches (so memory holds one batch, not all of them); most come in one (``first`` 0, ``total`` None)."""

    query: PreparedFrame
    pairs: list[VerifiedPair]
    first: int = 0
    total: int | None = None

    @property
    def count(self) -> int:
        """Verified pairs of the query frame, in all its batches."""
        return len(self.pairs) if self.total is None else self.total


def match_fates(match: PairMatchResult, has_depth: np.ndarray) -> np.ndarray:
    """Fate per match: ``dynamic``, ``ransac``, ``kept`` (used by ICP) or ``no_depth``."""
    fates = match.fates.astype("<U8").copy()
    fates[(fates == FATE_KEPT) & ~has_depth] = FATE_NO_DEPTH
    return fates


class ModelMismatch(InputError):
    """The model given cannot score this run's pairs (a feature it reads is not in them)."""


def verify_pair(stage: FrameMatchingStage, query: PreparedFrame, reference: PreparedFrame, pair: LabelledPair,
                index: int = 0, model: Any = None) -> VerifiedPair:
    """The pair pass for pair ``index`` of the pair list; ``model`` (a :class:`~vpr_mcap.verifier.Verifier`)
    scores it. A model that cannot score the features is a :class:`ModelMismatch`; a linear-algebra failure of the
    geometry (a singular camera matrix) an InputError naming the pair, never a model error."""
    try:
        match = stage.match_frames(query.result, reference.result)
        points = matched_points(query, reference, match)
    except np.linalg.LinAlgError as exc:
        raise InputError(f"pair {index}", f"query {pair.query_timestamp} ns, reference {pair.reference_timestamp} ns: "
                                          f"{exc} in its geometry (a camera calibration with a zero focal "
                                          "length?)") from None
    msg = pair_features(query, reference, match, points, stage.method.name, pair.label, pair.distance_m, index)
    if model is not None:
        try:
            msg.score, msg.probability, msg.accepted, msg.decision = assess_pair(model, msg)
        except (KeyError, ValueError, InputError) as exc:
            raise ModelMismatch("model", str(exc)) from None
        msg.scored_method = model.method
    return VerifiedPair(pair, reference, match, points, match_fates(match, points.depth), msg)
