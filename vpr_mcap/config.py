"""Configuration files: a config dataclass from TOML or JSON, checked key by key, and back to JSON.

Every field of a config dataclass (nested ones included) is a key of the file; a section is a table
(``[matching]``, ``[pairs]``, ``[sync.smoother]``). A key the dataclass does not have, or a value of the
wrong type, is one :class:`ConfigError` naming the key (``matching.max_side: expected an integer or null,
got 'big'``); values the dataclass itself refuses (its ``__post_init__``) name their section. JSON written
by :func:`to_json` loads back to an equal dataclass, which is how an annotated file's recorded configuration
is reused (``--config-from``).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from vpr_mcap.errors import InputError
from vpr_mcap.io.inputs import read_input_text

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value that cannot be used: ``key`` (dotted path) and what is wrong with it."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}" if key else message)
        self.key = key


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The table in a ``.toml`` or ``.json`` file; a file that does not parse is an :class:`InputError`."""
    path = Path(path)
    if path.suffix.lower() not in (".toml", ".json"):
        raise InputError(path, "a configuration file is .toml or .json")
    text = read_input_text(path, "configuration file")  # read once: a pipe works
    try:
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, f"not valid {path.suffix[1:].upper()}: {exc}") from None
    if not isinstance(data, dict):
        raise InputError(path, "the configuration must be a table (an object) of keys")
    return data


def load_config(cls: type[T], path: str | Path) -> T:
    """``cls`` from the file at ``path``; any bad key or value is one :class:`InputError` naming it."""
    try:
        return from_dict(cls, read_config_file(path))
    except ConfigError as exc:
        raise InputError(path, str(exc)) from None


def from_dict(cls: type[T], data: Any, key: str = "") -> T:
    """``cls(**data)`` with every value checked and converted to its field's type (recursively)."""
    if not isinstance(data, dict):
        raise ConfigError(key, f"expected a table, got {_shown(data)}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = [k for k in data if k not in names]
    if unknown:
        raise ConfigError(_join(key, unknown[0]), f"unknown key (known: {', '.join(names)})")
    values = {name: convert(hints[name], value, _join(key, name)) for name, value in data.items()}
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:
        raise ConfigError(key or cls.__name__, str(exc)) from None


def convert(tp: Any, value: Any, key: str) -> Any:
    """``value`` as type ``tp`` (the types config dataclasses use), or a :class:`ConfigError`."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, key)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for option in (a for a in args if a is not type(None)):
            try:
                return convert(option, value, key)
            except ConfigError:
                continue
        raise ConfigError(key, f"expected {_describe(tp)}, got {_shown(value)}")
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"expected {_describe(tp)}, got {_shown(value)}")
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            if len(value) != len(args):
                raise ConfigError(key, f"expected {len(args)} values, got {len(value)}")
            return tuple(convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
        items = [convert(args[0] if args else Any, v, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(key, f"expected {_describe(tp)}, got {_shown(value)}")
        return {str(k): convert(args[1] if args else Any, v, _join(key, str(k))) for k, v in value.items()}
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif tp in (str, Path):
        if isinstance(value, str):
            return tp(value)
    else:
        raise ConfigError(key, f"has a type configuration files cannot hold ({tp})")
    raise ConfigError(key, f"expected {_describe(tp)}, got {_shown(value)}")


def to_dict(config: Any) -> dict[str, Any]:
    """The dataclass as plain JSON values (paths as strings, tuples as lists), loadable by :func:`from_dict`."""
    return json.loads(to_json(config))


def to_json(config: Any) -> str:
    """The dataclass as one JSON object, keys sorted."""
    return json.dumps(dataclasses.asdict(config), sort_keys=True, default=str)


def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def _shown(value: Any) -> str:
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= 40 else text[:37] + '...'}"


def _describe(tp: Any) -> str:
    """``an integer or null``, ``a list of strings``, ... (what a file must hold for ``tp``)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join("null" if a is type(None) else _describe(a) for a in args)
    if origin in (list, tuple):
        return f"a list of {_describe(args[0]).split(' ', 1)[-1]}s" if args else "a list"
    if origin is dict or dataclasses.is_dataclass(tp):
        return "a table"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string",
            Path: "a path (string)"}.get(tp, str(tp))


def override(config: T, values: dict[str, Any]) -> T:
    """A copy of ``config`` with dotted keys set (``{"pairs.seed": 3}``; None values are skipped), checked like
    a file's keys."""
    data = to_dict(config)
    for dotted, value in values.items():
        if value is None:
            continue
        *sections, name = dotted.split(".")
        table = data
        for section in sections:
            table = table[section]
        table[name] = str(value) if isinstance(value, Path) else value
    return from_dict(type(config), data)
