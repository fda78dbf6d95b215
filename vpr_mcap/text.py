"""Words in the lines people read: a count with its noun in the right number ("1 pair", "3 pairs"), and the
log level of the lines every run says about itself."""

from __future__ import annotations

import logging

__all__ = ["NOTICE", "count", "one_line"]

# Between INFO (shown with -v) and WARNING: what a run chose and what will not run, said on every run (not with
# -q) and without "warning:", since nothing is wrong (cli_support routes it).
NOTICE = 25
logging.addLevelName(NOTICE, "NOTICE")


def count(n: int, noun: str, plural: str | None = None) -> str:
    """``"1 pair"``, ``"0 pairs"``, ``"3 pairs"``; ``plural`` for nouns that do not take an -s (``entity``)."""
    return f"{n} {noun if n == 1 else plural or noun + 's'}"


def one_line(exc: BaseException | str) -> str:
    """An exception's text (or any text) on one line: a library's multi-line message inside a one-line error."""
    return " ".join(str(exc).split())
