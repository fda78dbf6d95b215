"""Provenance of an output file: tool version, creation time, and what each input was (name, size, content).

An MCAP input (a file or a rosbag2 folder of them) is named by its content id (:func:`vpr_mcap.io.integrity.check_file`:
SHA-256 of its summary section and data-section CRC, the same id the frame cache keys drives by), so a renamed copy
has the same id and a drive with any other byte has another; any other input by the SHA-256 of the bytes
the run read (:mod:`vpr_mcap.io.inputs`: never by opening it a second time, so a pipe works).
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Mapping
from pathlib import Path

from vpr_mcap.environment import environment
from vpr_mcap.io.bag import log_files
from vpr_mcap.io.inputs import input_digest

__all__ = ["file_record", "provenance_record"]


def file_record(path: str | Path, mcap: bool = True) -> dict[str, str]:
    """``{name, size_bytes, content_hash}`` of one input (``mcap-content:<id>`` for an MCAP, else ``sha256:``
    of the bytes this run read)."""
    path = Path(path)
    if mcap:
        files = log_files(path)
        content, size = f"mcap-content:{files.content_id}", files.size
    else:
        content, size = input_digest(path)
    return {"name": path.name, "size_bytes": str(size), "content_hash": content}


def created_utc() -> str:
    """Now in UTC (ISO 8601, seconds), or ``$SOURCE_DATE_EPOCH`` when set (reproducible-builds.org's variable),
    so that two runs with equal inputs can be compared byte for byte."""
    epoch = environment().SOURCE_DATE_EPOCH
    when = _dt.datetime.fromtimestamp(epoch, _dt.UTC) if epoch is not None else _dt.datetime.now(_dt.UTC)
    return when.isoformat(timespec="seconds")


def provenance_record(inputs: Mapping[str, tuple[Path | None, bool]], tool_version: str) -> dict[str, str]:
    """Flat metadata: tool, version, UTC creation time and ``<role>.name/.size_bytes/.content_hash`` per input.

    ``inputs`` maps a role (``query``, ``pairs_file``, ...) to ``(path or None, is_mcap)``; None is left out.
    """
    record = {"tool": "vpr-mcap", "tool_version": tool_version, "created_utc": created_utc()}
    for role, (path, is_mcap) in inputs.items():
        if path is not None:
            record.update({f"{role}.{key}": value for key, value in file_record(path, is_mcap).items()})
    return record
