"""Viewers for annotated drives: ``vpr-mcap view`` writes a Rerun recording (``rrd.py``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from vpr_mcap.errors import MissingExtra


def rrd_writer() -> Callable[..., Any]:
    """:func:`vpr_mcap.view.rrd.write_rrd`, or a :class:`MissingExtra` naming ``vpr-mcap[rerun]`` when the Rerun
    SDK is not installed (any other failed import, such as a system library, is raised as it is)."""
    try:
        from vpr_mcap.view.rrd import write_rrd
    except ImportError as exc:
        if not (exc.name or "").startswith("rerun"):
            raise
        raise MissingExtra("vpr-mcap view (the Rerun SDK)", "rerun", str(exc)) from None
    return write_rrd
