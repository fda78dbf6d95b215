"""Configuration dataclasses: their limits, loading them from TOML or JSON key by key, and back to JSON.

Every field of a config dataclass (nested ones included) is a key of the file; a section is a table
(``[matching]``, ``[pairs]``, ``[sync.smoother]``). A field's limits are declared beside it with
:func:`setting` (``max_pairs: int | None = setting(None, ge=1)``) and checked by :func:`check`, which every
config dataclass calls in its ``__post_init__``: so a value is refused where the configuration is built,
whether it comes from a file, a recorded run or a command-line option. On top of what a field declares, a
float must be finite, an integer fit in 64 bits, and a ``StrEnum`` field (:mod:`vpr_mcap.choices`) hold one
of its members. Every refusal is one :class:`ConfigError` naming the dotted key (``pairs.max_pairs: must be
at least 1, not 0``).

JSON written by :func:`to_json` loads back to an equal dataclass, which is how an annotated file's recorded
configuration is reused (``--config-from``). Such a file comes from elsewhere, so it is read with
``received=True``: the fields declared ``local`` (paths and other things that describe this machine, not the
method) keep this machine's values.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import types
import typing
from collections.abc import Callable, Iterable
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from vpr_mcap.choices import what

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T")
E = TypeVar("E", bound=Enum)
D = TypeVar("D", bound="DataclassInstance")
log = logging.getLogger(__name__)

INT64 = 2**63 - 1  # an integer field holds what numpy, protobuf and MCAP hold, unless it declares less
MAX_NESTING = 32  # levels of lists and tables in a free-form value (a plugin's options)


class ConfigError(ValueError):
    """A configuration value that cannot be used: ``key`` (dotted path) and what is wrong with it."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}" if key else message)
        self.key, self.message = key, message


def setting(default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING,
            ge: float | None = None, gt: float | None = None, le: float | None = None, lt: float | None = None,
            non_empty: bool = False, check: Callable[[Any], None] | None = None,
            local: bool | Callable[[Any], Any] = False, help: str | None = None) -> Any:
    """A dataclass field with its limits: ``ge``/``gt``/``le``/``lt`` bound a number (each number of a tuple),
    ``non_empty`` refuses an empty string or list, ``check(value)`` raises a ValueError for anything else.
    ``local``: the value describes this machine (a path, a download policy), so a received file never sets it
    (True), or only the part of it that ``local(value)`` returns. ``help``: what the field is, in a line: the
    ``--help`` text of the command-line option that sets it (:mod:`vpr_mcap.cli_options`)."""
    limits = {"ge": ge, "gt": gt, "le": le, "lt": lt, "non_empty": non_empty, "check": check, "local": local,
              "help": help}
    return dataclasses.field(default=default, default_factory=default_factory,
                             metadata={k: v for k, v in limits.items() if v is not None and v is not False})


def part_of(config: Any, cls: type[D]) -> D:
    """The ``cls`` dataclass of the fields ``config`` inherits from it (a plugin's network options out of its
    ``Config``, which adds weights and device)."""
    return cls(**{f.name: getattr(config, f.name) for f in dataclasses.fields(cls)})


def check(config: Any) -> None:
    """Check (and for a ``StrEnum`` field, convert) every field of ``config``; the first bad one is a
    :class:`ConfigError` naming it. Call it first in a config dataclass's ``__post_init__``."""
    hints = _hints(type(config))
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        try:
            checked = _checked(hints[f.name], value, f.metadata)
        except ConfigError as exc:
            raise ConfigError(_join(f.name, exc.key), exc.message) from None
        except ValueError as exc:
            raise ConfigError(f.name, str(exc)) from None
        if checked is not value:
            object.__setattr__(config, f.name, checked)  # frozen dataclasses too


def choose(enum: type[E], value: object) -> E:
    """``value`` as a member of ``enum``, else a ValueError naming the choices: the one message for a choice,
    from a file or from the command line."""
    if isinstance(value, str):
        try:
            return enum(value)
        except ValueError:
            pass
    raise not_one_of(what(enum), value, [m.value for m in enum])


def not_one_of(what: str, value: object, names: Iterable[str]) -> ValueError:
    """The error for a ``value`` that is none of ``names``: ``unknown smoothing 'x'; choose one of a, b``."""
    return ValueError(f"unknown {what} {shown(value)}; choose one of {', '.join(names)}")


def shown(value: Any) -> str:
    """``value`` for a message, at most 40 characters (an integer of 5,000 digits included)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 128:
        return f"an integer of about {int(value.bit_length() * math.log10(2)) + 1} digits"
    text = repr(value.value if isinstance(value, Enum) else value)
    return text if len(text) <= 40 else text[:37] + "..."


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _checked(tp: Any, value: Any, limits: typing.Mapping[str, Any]) -> Any:
    """``value`` checked against its field's type and limits (an enum's string converted to the member)."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        tp = next((a for a in args if a is not type(None)), tp) if len(args) == 2 else tp
    if isinstance(tp, type) and issubclass(tp, Enum):
        return choose(tp, value)
    if limits.get("non_empty") and isinstance(value, (str, list, tuple, dict)) and not value:
        raise ValueError("must not be empty")
    for number in (value if isinstance(value, (list, tuple)) else [value]):
        if isinstance(number, (int, float)) and not isinstance(number, bool):
            _in_limits(number, limits)
    if "check" in limits:
        limits["check"](value)
    return value


def _in_limits(value: float, limits: typing.Mapping[str, Any]) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"must be a finite number, not {value}")
    if isinstance(value, int) and not -INT64 - 1 <= value <= INT64:
        raise ValueError(f"must fit in 64 bits, not {shown(value)}")
    for name, fails, words in (("ge", value.__lt__, "at least"), ("gt", value.__le__, ">"),
                               ("le", value.__gt__, "at most"), ("lt", value.__ge__, "<")):
        if name in limits and fails(limits[name]):
            raise ValueError(f"must be {words} {limits[name]}, not {shown(value)}")


def parse_json(text: str, **options: Any) -> Any:
    """``json.loads`` (``options`` passed on); JSON nested too deeply for the parser, or an object naming a key twice
    (which JSON parsers settle differently, so the value meant is unknown), is a ValueError like any other bad JSON."""
    try:
        return json.loads(text, object_pairs_hook=unique_keys, **options)
    except RecursionError:
        raise ValueError("nested too deeply") from None


def unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object's pairs as a dict; a key given twice is a ValueError naming it."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"the key {key!r} is given twice in one object (which one is meant?)")
        out[key] = value
    return out


def from_dict(cls: type[T], data: Any, key: str = "", received: bool = False) -> T:
    """``cls(**data)`` with every value checked and converted to its field's type (recursively).

    ``received``: the data come from a file made elsewhere; fields declared ``local`` keep their defaults."""
    if not isinstance(data, dict):
        raise ConfigError(key, f"expected a table, got {_shown(data)}")
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    upgraded = getattr(cls, "upgraded", None)  # a table an earlier version wrote, in this version's keys
    if callable(upgraded):
        data = upgraded(dict(data))
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ConfigError(_join(key, unknown[0]), f"unknown key (known: {', '.join(fields)})")
    values = {}
    for name, value in data.items():
        local = fields[name].metadata.get("local", False) if received else False
        if local is True:
            log.info("%s: this machine's, not taken from the received file", _join(key, name))
            continue
        values[name] = convert(hints[name], value, _join(key, name), received)
        if local:
            values[name] = local(values[name])
    try:
        return cls(**values)
    except ConfigError as exc:
        raise ConfigError(_join(key, exc.key), exc.message) from None
    except (ValueError, TypeError) as exc:
        raise ConfigError(key or cls.__name__, str(exc)) from None


def convert(tp: Any, value: Any, key: str, received: bool = False) -> Any:
    """``value`` as type ``tp`` (the types config dataclasses use), or a :class:`ConfigError`."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        if _nesting(value) > MAX_NESTING:
            raise ConfigError(key, f"nested deeper than {MAX_NESTING} levels")
        return value
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return from_dict(tp, value, key, received)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for option in (a for a in args if a is not type(None)):
            try:
                return convert(option, value, key, received)
            except ConfigError:
                continue
        raise ConfigError(key, f"expected {_describe(tp)}, got {_shown(value)}")
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"expected {_describe(tp)}, got {_shown(value)}")
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            if len(value) != len(args):
                raise ConfigError(key, f"expected {len(args)} values, got {len(value)}")
            return tuple(convert(a, v, f"{key}[{i}]", received)
                         for i, (a, v) in enumerate(zip(args, value, strict=True)))
        items = [convert(args[0] if args else Any, v, f"{key}[{i}]", received) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(key, f"expected {_describe(tp)}, got {_shown(value)}")
        return {str(k): convert(args[1] if args else Any, v, _join(key, str(k)), received) for k, v in value.items()}
    if isinstance(tp, type) and issubclass(tp, Enum):
        try:
            return choose(tp, value)
        except ValueError as exc:
            raise ConfigError(key, str(exc)) from None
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


def _nesting(value: Any) -> int:
    """Levels of lists and tables in ``value`` (0 for a scalar; at most MAX_NESTING + 1), without recursion."""
    depth, level = 0, [value]
    while depth <= MAX_NESTING and any(isinstance(v, (list, tuple, dict)) for v in level):
        depth += 1
        level = [child for v in level if isinstance(v, (list, tuple, dict))
                 for child in (v.values() if isinstance(v, dict) else v)]
    return depth


def to_dict(config: Any) -> dict[str, Any]:
    """The dataclass as plain JSON values (paths as strings, tuples as lists), loadable by :func:`from_dict`."""
    return json.loads(to_json(config))


def to_json(config: Any) -> str:
    """The dataclass as one JSON object, keys sorted."""
    return json.dumps(dataclasses.asdict(config), sort_keys=True, default=str)


def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def _shown(value: Any) -> str:
    return f"{type(value).__name__} {shown(value)}"


def _describe(tp: Any) -> str:
    """``an integer or null``, ``a list of strings``, ... (what a file must hold for ``tp``)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join("null" if a is type(None) else _describe(a) for a in args)
    if origin in (list, tuple):
        return f"a list of {_describe(args[0]).split(' ', 1)[-1]}s" if args else "a list"
    if origin is dict or dataclasses.is_dataclass(tp):
        return "a table"
    if isinstance(tp, type) and issubclass(tp, Enum):
        return "one of " + ", ".join(m.value for m in tp)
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
