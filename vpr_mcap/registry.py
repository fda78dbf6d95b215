"""One plugin registry: converters, synthesizers, importers, processors, feature extractors, matchers, detectors.

Each kind is an entry-point group (``vpr_mcap.<kind>s``). The project registers its own plugins in its
``pyproject.toml`` like any third party would, so adding one, in this tree or in another distribution, is a
class plus one entry point::

    [project.entry-points."vpr_mcap.extractors"]
    my-extractor = "my_package.features:MyExtractor"

A plugin class takes its options as keyword arguments; when it names a ``Config`` dataclass, those fields
are its options (``vpr-mcap plugins`` lists them, and a wrong name is a one-line error naming it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from pathlib import PurePath
from typing import Any, ClassVar

from vpr_mcap.config import ConfigError, check, from_dict
from vpr_mcap.errors import MissingExtra, PluginError, missing_system_library

KINDS = ("converter", "synthesizer", "importer", "processor", "extractor", "matcher", "detector", "dialect")


def group(kind: str) -> str:
    """The entry-point group of a plugin kind: ``vpr_mcap.<kind>s``."""
    if kind not in KINDS:
        raise ValueError(f"unknown plugin kind {kind!r}; kinds: {', '.join(KINDS)}")
    return f"vpr_mcap.{kind}s"


@dataclass(frozen=True)
class Plugin:
    """One installed plugin: its kind, name, ``module:attribute`` and the distribution that installed it."""

    kind: str
    name: str
    target: str
    distribution: str

    def load(self) -> Any:
        """Import the plugin's class (or factory); any failure is one :class:`PluginError` naming it, except a
        missing extra or system library (the machine's, not the plugin's: :mod:`vpr_mcap.errors` says which)."""
        try:
            return EntryPoint(self.name, self.target, group(self.kind)).load()
        except ImportError as exc:
            if isinstance(exc, MissingExtra) or missing_system_library(exc) is not None:
                raise  # the machine lacks an extra or a system library (libGL): every plugin needing it fails alike
            raise self._unloadable(exc) from exc
        except Exception as exc:  # a broken third-party module may raise anything on import
            raise self._unloadable(exc) from exc

    def _unloadable(self, exc: Exception) -> PluginError:
        return PluginError(f"{self.kind} plugin {self.name!r} of {self.distribution} ({self.target}) cannot be "
                           f"loaded: {type(exc).__name__}: {exc}")


def registrations(kind: str) -> dict[str, list[Plugin]]:
    """Every entry point of ``kind`` by name: one per name, or several when distributions clash."""
    found: dict[str, list[Plugin]] = {}
    for ep in entry_points(group=group(kind)):
        plugin = Plugin(kind, ep.name, ep.value, ep.dist.name if ep.dist is not None else "?")
        same = found.setdefault(ep.name, [])
        if plugin not in same:
            same.append(plugin)
    if not found:  # the project registers its own: none at all means its install metadata is stale
        raise PluginError(f"no {group(kind)} plugins are installed: vpr-mcap's installed metadata predates them; "
                          "reinstall it (pip install -e .)")
    return found


def clash(plugins: list[Plugin]) -> str:
    """Why a name registered more than once cannot be used, naming every distribution and target."""
    first = plugins[0]
    return (f"{first.kind} {first.name!r} is registered by " + " and by ".join(
        f"{p.distribution} ({p.target})" for p in plugins) + "; uninstall one of them or rename its entry point")


def plugins(kind: str) -> dict[str, Plugin]:
    """Every installed plugin of ``kind`` by name (read from the installed metadata on each call); a name two
    distributions register is a :class:`PluginError` naming both, never one silently chosen over the other."""
    found = {}
    for name, registered in registrations(kind).items():
        if len(registered) > 1:
            raise PluginError(clash(registered))
        found[name] = registered[0]
    return found


def names(kind: str) -> list[str]:
    """Names of the installed plugins of ``kind``, sorted."""
    return sorted(registrations(kind))


def load(kind: str, name: str) -> Any:
    """The class (or factory) of plugin ``name``; a ``ValueError`` naming the installed ones if unknown, a
    :class:`PluginError` if it cannot be loaded or its name clashes."""
    found = registrations(kind)
    if name not in found:
        raise ValueError(f"unknown {kind} {name!r}; installed: {', '.join(sorted(found))}")
    if len(found[name]) > 1:
        raise PluginError(clash(found[name]))
    return found[name][0].load()


@dataclass(frozen=True)
class NoOptions:
    """The ``Config`` of a plugin that takes no options (any option given is an error naming it)."""


class Configured:
    """Base of a plugin whose keyword options are the fields of its ``Config`` dataclass (``self.config``, checked
    when made); a subclass with more to set up calls this ``__init__`` first."""

    Config: ClassVar[type] = NoOptions

    def __init__(self, **options: Any) -> None:
        self.config = self.Config(**options)


def options_of(cls: Any) -> dict[str, Any]:
    """The options a plugin class takes (its ``Config`` dataclass's fields with defaults); empty if none."""
    config = getattr(cls, "Config", None)
    if config is None or not dataclasses.is_dataclass(config):
        return {}
    return {f.name: _default(f) for f in dataclasses.fields(config)}


def declared(kind: str, name: str, options: dict[str, Any]) -> dict[str, Any]:
    """The part of ``options`` that plugin ``name`` declares (e.g. ``device`` for the torch plugins only)."""
    known = options_of(load(kind, name))
    return {k: v for k, v in options.items() if k in known}


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def build(kind: str, name: str, options: dict[str, Any] | None = None) -> Any:
    """An instance of plugin ``name`` made with ``options``; an unknown option, or a value its ``Config`` refuses,
    is a ``ValueError`` naming it (:func:`checked_options`)."""
    cls = load(kind, name)
    options = checked_options(kind, name, cls, dict(options or {}))
    try:
        return cls(**options)
    except TypeError as exc:  # a plugin without a Config: its constructor is the only check
        raise ValueError(f"{kind} {name!r}: {exc}") from None


def checked_options(kind: str, name: str, cls: Any, options: dict[str, Any]) -> dict[str, Any]:
    """``options`` of plugin ``cls`` as its ``Config`` dataclass takes them: every name known, every value converted
    to its field's type and checked as any configuration value is (a finite number, a 64-bit integer, the field's
    declared limits: :func:`vpr_mcap.config.check`), whether or not the plugin checks its own; so ``ratio = nan``
    is one line naming the option, not a run that matches nothing. A plugin without a ``Config``: as given."""
    config_cls = getattr(cls, "Config", None)
    if not dataclasses.is_dataclass(config_cls) or not isinstance(config_cls, type):
        return options
    known = options_of(cls)
    unknown = sorted(set(options) - set(known))
    if unknown:
        takes = f"options: {', '.join(known)}" if known else "it takes none"
        raise ValueError(f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} for {kind} {name!r} "
                         f"({takes})")
    given = {k: str(v) if isinstance(v, PurePath) else v for k, v in options.items()}
    try:
        config = from_dict(config_cls, given)
        check(config)  # a Config that does not check itself in __post_init__
    except ConfigError as exc:
        raise ValueError(f"{kind} {name!r}: option {exc}") from None
    return {k: getattr(config, k) for k in given}


def installed() -> list[dict[str, str]]:
    """Every registration of every kind: kind, name, entry point, distribution and its options, or why it cannot
    be used (``(not usable: ...)``: a module that does not load, a name two distributions register), never a crash."""
    rows = []
    for kind in KINDS:
        try:
            registered = registrations(kind)
        except PluginError as exc:
            rows.append({"kind": kind, "name": "", "target": "", "distribution": "", "options": f"(not usable: {exc})"})
            continue
        for name, entries in sorted(registered.items()):
            for plugin in entries:
                try:
                    if len(entries) > 1:
                        raise PluginError(clash(entries))
                    options = ", ".join(options_of(plugin.load()))
                except PluginError as exc:
                    options = f"(not usable: {exc.__cause__ if len(entries) == 1 and exc.__cause__ else exc})"
                except ImportError as exc:  # a missing extra or system library: listed too, in its one line
                    options = f"(not usable: {missing_system_library(exc) or exc})"
                rows.append({"kind": kind, "name": name, "target": plugin.target, "distribution": plugin.distribution,
                             "options": options})
    return rows


def clashes() -> list[str]:
    """One line per plugin name that two distributions register (what ``vpr-mcap plugins`` warns about)."""
    found = []
    for kind in KINDS:
        try:
            registered = registrations(kind)
        except PluginError:
            continue
        found += [clash(entries) for _name, entries in sorted(registered.items()) if len(entries) > 1]
    return found
