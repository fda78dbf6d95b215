"""What a table, a legend or a plot calls a result: one place, below the evaluation and its plots."""

from __future__ import annotations

from typing import Protocol

IN_SAMPLE_MARK = " (in-sample)"  # after a column whose model was trained on pairs it scores


class Labelled(Protocol):
    """What a label is made of (``MethodResult`` of :mod:`vpr_mcap.learn.evaluate` has both)."""

    method: str
    in_sample: int  # pairs scored that its model trained on (0: none)


def column_label(result: Labelled) -> str:
    """What a table or a legend calls a result: its method, marked when its model trained on the pairs it scores."""
    return result.method + (IN_SAMPLE_MARK if result.in_sample else "")
