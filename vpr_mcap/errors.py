"""Errors that the CLI turns into one line on stderr and a non-zero exit."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass
class InputError(Exception):
    """Bad user input: names the file (and line, when known) and what is wrong with it."""

    path: str | Path
    message: str
    line: int | None = None

    def __str__(self) -> str:
        where = f"{self.path}:{self.line}" if self.line is not None else f"{self.path}"
        return f"{where}: {self.message}"


class OfflineError(RuntimeError):
    """Something (model weights, usually) is missing and cannot be downloaded; says where to put it."""


class WorkerLost(RuntimeError):
    """A worker running annotate's passes died and its work could not be retried (killed, out of memory)."""


class UnusableMessage(ValueError):
    """One message that cannot be used (an image that does not decode, a point cloud whose layout disagrees with
    its fields, a non-finite pose): the run skips it and goes on (:class:`vpr_mcap.io.problems.MessageProblems`),
    or stops with ``--strict``. The text says what is wrong with the message, not where it is."""
