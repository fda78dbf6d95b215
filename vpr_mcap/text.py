"""Words in the lines people read: a count with its noun in the right number ("1 pair", "3 pairs")."""

from __future__ import annotations

__all__ = ["count"]


def count(n: int, noun: str, plural: str | None = None) -> str:
    """``"1 pair"``, ``"0 pairs"``, ``"3 pairs"``; ``plural`` for nouns that do not take an -s (``entity``)."""
    return f"{n} {noun if n == 1 else plural or noun + 's'}"
