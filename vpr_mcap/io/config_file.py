"""Configuration files: a ``.toml`` or ``.json`` table read once (a pipe works) into a configuration dataclass,
every key and value checked by :mod:`vpr_mcap.config`; a file that does not parse, or a bad value, is one
:class:`~vpr_mcap.errors.InputError` naming the file."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, TypeVar

from vpr_mcap.config import ConfigError, from_dict, parse_json
from vpr_mcap.errors import InputError
from vpr_mcap.io.inputs import MiB, read_input

T = TypeVar("T")
CONFIG_FILE_LIMIT = 4 * MiB  # a configuration is a few hundred lines


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The table in a ``.toml`` or ``.json`` file; a file that does not parse is an :class:`InputError`."""
    path = Path(path)
    kind = path.suffix.lower()[1:]
    if kind not in ("toml", "json"):
        raise InputError(path, "a configuration file is .toml or .json")
    raw = read_input(path, "configuration file", CONFIG_FILE_LIMIT).data  # read once: a pipe works
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(path, f"not UTF-8 text (byte {exc.start} is 0x{exc.object[exc.start]:02x})") from None
    try:
        data = tomllib.loads(text) if kind == "toml" else parse_json(text)
    except ValueError as exc:  # TOMLDecodeError, JSONDecodeError, an integer too long to read, nesting
        raise InputError(path, f"not valid {kind.upper()}: {_first_sentence(exc)}") from None
    except RecursionError:
        raise InputError(path, f"not valid {kind.upper()}: nested too deeply") from None
    if not isinstance(data, dict):
        raise InputError(path, "the configuration must be a table (an object) of keys")
    return data


def _first_sentence(exc: Exception) -> str:
    """The parser's message without its advice to programmers (``...; use sys.set_int_max_str_digits()``)."""
    return str(exc).split("; use sys.", 1)[0].splitlines()[0]


def load_config(cls: type[T], path: str | Path) -> T:
    """``cls`` from the file at ``path``; any bad key or value is one :class:`InputError` naming it."""
    try:
        return from_dict(cls, read_config_file(path))
    except ConfigError as exc:
        raise InputError(path, str(exc)) from None
