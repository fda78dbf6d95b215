"""A ``vpr.PairFeatures`` message as per-pair rows, one per method variant (the columns of ``docs/learn.md``).

``export`` writes these rows to Parquet and ``annotate --model`` scores the row of the variant its model
was trained for, so both see the same numbers. A message of matcher ``M`` gives up to four rows:

| method | n_matches | geometry (sum_euler_deg, norm_t_m, icp_rmse_m, n_points_3d, icp_status) |
|---|---|---|
| ``M`` | ``n_matches_raw`` (matcher output) | none (null) |
| ``M+icp`` | stage ``matches`` | ICP on all matches |
| ``M+icp+yolo`` | stage ``dynamic`` | ICP after dropping matches on dynamic objects |
| ``M+icp+yolo+ransac`` | stage ``ransac`` | ICP after the essential-matrix RANSAC |

A geometric variant is written only when its stage is present. The per-stage counts and the depth
coverage of both images are copied to every row of the pair. Where ICP did not run the pose features
are null and ``icp_status`` says why (files annotated before NaN replaced the sentinels carry
540 / 173.2 there: they are nulled by status, not by value). ``score``, ``probability`` and
``accepted`` and ``decision`` go on the row of the variant the model scored (``scored_method``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from vpr_mcap.contract import STAGE_METHOD_SUFFIX
from vpr_mcap.errors import UnusableMessage
from vpr_mcap.verifier.columns import ACCEPT, ICP_FAILED, ICP_OK, REJECT, UNDECIDED
from vpr_mcap.verifier.features import columns_of_rows, split_method

if TYPE_CHECKING:
    from vpr_mcap.messages import Decoded
    from vpr_mcap.verifier.model import Verifier

__all__ = ["LABEL_UNKNOWN", "check_pair_features", "pair_rows", "assess_pair", "verdict"]

LABEL_UNKNOWN = -1


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def check_pair_features(msg: Decoded) -> None:
    """An :class:`~vpr_mcap.errors.UnusableMessage` unless ``msg`` is a ``vpr.PairFeatures`` that names its pair: a
    method and both image times (an empty message decodes to all zeros: no pair, never a made-up row)."""
    name = getattr(getattr(msg, "DESCRIPTOR", None), "full_name", type(msg).__name__)
    if name != "vpr.PairFeatures":
        raise UnusableMessage(f"a {name} message, not a vpr.PairFeatures")
    missing = [what for what, given in (("method", msg.method), ("query_timestamp", msg.query_timestamp > 0),
                                        ("reference_timestamp", msg.reference_timestamp > 0)) if not given]
    if missing:
        raise UnusableMessage(f"pair features without {' and '.join(missing)}"
                              + (" (an empty message)" if not msg.ByteSize() else "") + ": no pair to make a row of")


def pair_rows(msg: Decoded, pair_list: str = "", source: str = "") -> list[dict]:
    """The rows (one per method variant) of one PairFeatures message, as dicts of column values."""
    label = msg.label if msg.label in (0, 1) else LABEL_UNKNOWN
    common = {
        "pair_list": pair_list,
        "pair_index": msg.pair_index,
        "query_drive": msg.query_drive or None,
        "reference_drive": msg.reference_drive or None,
        "query_timestamp": msg.query_timestamp,
        "reference_timestamp": msg.reference_timestamp,
        "label": label,
        "matcher": msg.method,
        "n_matches_raw": msg.n_matches_raw,
        "n_matches_dynamic": msg.n_matches_dynamic,
        "n_matches_ransac": msg.n_matches_ransac,
        "n_keypoints_query": msg.n_keypoints_query,
        "n_keypoints_reference": msg.n_keypoints_reference,
        "depth_coverage_query": _finite_or_none(msg.depth_coverage_query) if msg.n_keypoints_query else None,
        "depth_coverage_reference": (_finite_or_none(msg.depth_coverage_reference)
                                     if msg.n_keypoints_reference else None),
        "distance_m": _finite_or_none(msg.distance_m),
        "source": source,
    }
    rows = [{**common, "method": msg.method, "n_matches": msg.n_matches_raw}]
    for stage in msg.stages:
        suffix = STAGE_METHOD_SUFFIX.get(stage.stage)
        if suffix is None:
            continue
        ok = bool(stage.icp_ok)
        rows.append({
            **common,
            "method": msg.method + suffix,
            "n_matches": stage.n_matches,
            "n_points_3d": stage.n_with_depth,
            "sum_euler_deg": _finite_or_none(stage.sum_euler_deg) if ok else None,
            "norm_t_m": _finite_or_none(stage.norm_t_m) if ok else None,
            "icp_rmse_m": _finite_or_none(stage.icp_rmse_m) if ok else None,
            "icp_ok": ok,
            "icp_status": ICP_OK if ok else (stage.icp_status or ICP_FAILED),
        })
    if msg.scored_method:
        for row in rows:
            if row["method"] == msg.scored_method:
                row["score"] = _finite_or_none(msg.score)
                row["probability"] = _finite_or_none(msg.probability)
                row["accepted"] = None if msg.accepted not in (0, 1) else bool(msg.accepted)
                row["decision"] = msg.decision or None
    return rows


def assess_pair(model: Verifier, msg: Decoded) -> tuple[float, float, int, str]:
    """``(score, probability, accepted, decision)`` of one message by ``model``, on the row of its variant.

    ``probability`` is NaN, ``accepted`` -1 and ``decision`` "" where the model has no calibration /
    threshold; ``decision`` is accept / reject (two-way model) or also undecided (three-way). Raises
    ValueError when the message has no row of the model's variant, or the model reads methods of other
    matchers (score those on the exported table: ``evaluate``).
    """
    rows = pair_rows(msg)
    own = [r for r in rows if r["method"] == model.method]
    if not own:
        raise ValueError(f"model is for method {model.method!r}, this run makes {msg.method!r} and its +icp variants")
    others = {r["method"]: r for r in rows}
    missing = [m for m in model.inputs[1:] if m not in others]
    if missing:
        raise ValueError(f"model reads methods {missing} of other matchers, which this run does not make; "
                         "annotate with each, export them under one --list-name and score with 'evaluate'")
    needed = {c for f in model.parsed_features for c in f.columns} | {"icp_status", "method"}
    needed |= {f"icp_status@{m}" for m in model.inputs[1:]}
    columns = columns_of_rows(own, sorted(n for n in needed if "@" not in n))
    for name in (n for n in needed if "@" in n):  # column@method: from that method's row of the pair
        column, method = split_method(name)
        columns[name] = columns_of_rows([{name: others[method[1:]].get(column)}], [name])[name]
    result = model.assess(columns, source=f"pair {msg.pair_index}")
    if result.accepted is None:
        return float(result.score[0]), float(result.probability[0]), -1, ""
    return (float(result.score[0]), float(result.probability[0]), int(result.accepted[0]),
            str(result.decision[0] if result.decision is not None else ""))


def verdict(features) -> str:
    """A scored pair's decision in words, with its probability where the model is calibrated (else its score):
    ``accepted, p 0.93``, ``rejected, score -1.20``, ``undecided, p 0.51``, ``scored 0.42`` (a model without a
    threshold); ``""`` unscored. ``features``: a ``vpr.PairFeatures``."""
    if not features.scored_method:
        return ""
    decision = features.decision or {1: ACCEPT, 0: REJECT}.get(features.accepted, "")
    value = (f"p {features.probability:.2f}" if math.isfinite(features.probability)
             else f"score {features.score:.2f}")
    words = {ACCEPT: "accepted", REJECT: "rejected", UNDECIDED: "undecided"}.get(decision)
    return f"{words}, {value}" if words else f"scored {features.score:.2f}"
