"""The environment variables vpr-mcap reads, each checked like an option (``docs/cli.md``).

A variable is a setting of :class:`Environment` (its limits declared with :func:`vpr_mcap.config.setting`), read
through :func:`environment` wherever it is used, and checked by every command before it starts: a value that
cannot be used (``VPR_MCAP_PROGRESS_SECONDS=abc``, ``0``, ``-1``, ``nan``) is one error line naming the variable,
never a traceback, nor a value that silently means something else. An empty variable is an unset one (as
``VAR= command`` is meant in a shell).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

from vpr_mcap.config import ConfigError, check, setting

__all__ = ["Environment", "environment"]


@dataclass(frozen=True)
class Environment:
    """The variables, by name, with their defaults (None: unset, the reader's own default applies)."""

    VPR_MCAP_PROGRESS_SECONDS: float = setting(10.0, gt=0, le=86_400, help="seconds between two progress lines "
                                               "off a terminal")
    VPR_MCAP_WEIGHTS: str | None = setting(None, help="folder of model weights (default ~/.cache/vpr-mcap/weights)")
    SOURCE_DATE_EPOCH: int | None = setting(None, ge=0, le=253_402_300_799, help="the creation time recorded, in "
                                            "seconds since 1970 (reproducible-builds.org)")
    XDG_CACHE_HOME: str | None = setting(None, help="where caches go (default ~/.cache)")

    def __post_init__(self) -> None:
        check(self)


def _parsed(kind: type, name: str, text: str) -> object:
    """``text`` as a value of ``kind`` (a number as the shell gives it), else a :class:`ConfigError`."""
    try:
        if kind is float:
            return float(text)
        if kind is int:
            if not text.isascii() or not text.lstrip("+-").isdigit():
                raise ValueError
            return int(text)
    except ValueError:
        raise ConfigError(f"${name}", f"expected {'a number' if kind is float else 'an integer'}, not {text!r}") \
            from None
    return text


def environment() -> Environment:
    """The variables as set now, each checked (a :class:`ConfigError` naming the first bad one, as ``$NAME``)."""
    values: dict[str, object] = {}
    for f in dataclasses.fields(Environment):
        text = os.environ.get(f.name, "").strip()
        if text:
            kind = float if "float" in str(f.type) else int if "int" in str(f.type) else str
            values[f.name] = _parsed(kind, f.name, text)
    try:
        return Environment(**values)  # type: ignore[arg-type]  # each value parsed to its field's type above
    except ConfigError as exc:
        raise ConfigError(f"${exc.key}", exc.message) from None
