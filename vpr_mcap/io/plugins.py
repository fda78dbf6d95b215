"""Dataset converters as plugins: a ``Converter`` protocol, its options, and entry-point discovery.

A third-party package adds a dataset by exposing a class in the ``vpr_mcap.converters`` entry-point
group (:mod:`vpr_mcap.registry`); ``vpr-mcap convert`` then finds it with no change to the core.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from vpr_mcap import registry
from vpr_mcap.config import ConfigError, check, setting
from vpr_mcap.errors import InputError
from vpr_mcap.io.writer import McapWriter
from vpr_mcap.text import NOTICE, count

log = logging.getLogger(__name__)

log = logging.getLogger(__name__)

# progress(done, total): called after each source record; total is known before the first call
Progress = Callable[[int, int], None]


def names(values: tuple[str, ...]) -> None:
    """Sensor names: none empty."""
    if any(not v for v in values):
        raise ValueError("a sensor name must not be empty")


@dataclass
class ConvertConfig:
    """Options of ``vpr-mcap convert``; a converter ignores those its format has no use for."""

    sensors: tuple[str, ...] | None = setting(None, non_empty=True, check=names, help="comma-separated sensors "
                                              "(default: all present), e.g. stereo_centre,lms_front,ins")
    start_s: float | None = setting(None, ge=0, help="window start, seconds after the first record")
    end_s: float | None = setting(None, ge=0, help="window end (exclusive), seconds after the first record")
    undistort: bool = setting(False, help="undistort images with the models' LUT")
    crop_bottom: int = setting(0, ge=0, help="image rows to remove at the bottom (the bonnet: 160 for RobotCar's "
                                                       "1280x960 stereo images, GV-Bench's value)")
    lossless: bool = setting(False, help="store png instead of jpeg images")
    skip_bad: bool = setting(False, help="skip bad records, list them at the end")  # else stop at the first
    workers: int = setting(0, ge=0, le=1024, help="threads decoding images ahead of the writer (0: one per CPU, 2 to "
                                                  "4; 1: none)")  # and encoding them: worker_count()

    def __post_init__(self) -> None:
        check(self)
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ConfigError("end_s", f"must be after start_s ({self.start_s}), not {self.end_s}")

    def worker_count(self) -> int:
        """``workers``, or for 0 one per CPU, 2 to 4: OpenCV's decode/encode releases the GIL, and on an idle
        2-core machine 2 workers convert at 87 % of decode-only speed against 46 % inline (bench/convert.py)."""
        return self.workers if self.workers > 0 else max(2, min(4, os.cpu_count() or 2))


@dataclass
class ConvertReport:
    """What a conversion wrote and what it skipped (``path[:line]: reason`` per skipped record)."""

    messages: dict[str, int] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    start_ns: int | None = None
    end_ns: int | None = None

    def count(self, topic: str, log_time_ns: int) -> None:
        """Record one written message."""
        self.messages[topic] = self.messages.get(topic, 0) + 1
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = log_time_ns if self.end_ns is None else max(self.end_ns, log_time_ns)

    @property
    def span_s(self) -> float:
        """Log time from the first message to the last, seconds."""
        return (self.end_ns - self.start_ns) / 1e9 if self.start_ns is not None and self.end_ns is not None else 0.0

    def summary(self, output: Path, seconds: float) -> str:
        """What was written, in a line (``seconds``: the conversion's wall time), and each skipped record on a line
        of its own."""
        lines = [f"wrote {output}: {count(sum(self.messages.values()), 'message')} on "
                 f"{count(len(self.messages), 'topic')}, {self.span_s:.1f} s of drive, converted in {seconds:.1f} s"]
        if self.skipped:
            lines += [f"skipped {count(len(self.skipped), 'bad record')}:", *(f"  {line}" for line in self.skipped)]
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        """The report as JSON values, with the time span."""
        return {"messages": self.messages, "start_ns": self.start_ns, "end_ns": self.end_ns, "duration_s": self.span_s,
                "skipped": self.skipped}


@runtime_checkable
class Converter(Protocol):
    """A source format: recognises its folders and streams them into an :class:`McapWriter`."""

    name: str

    def can_open(self, path: Path) -> bool:
        """True when ``path`` looks like this converter's source format."""
        ...

    def convert(
        self, src: Path, writer: McapWriter, config: ConvertConfig, progress: Progress | None = None
    ) -> ConvertReport:
        """Write ``src`` into ``writer``; raise :class:`InputError` on bad input unless skipping."""
        ...


def _loadable(registered: dict[str, list[registry.Plugin]]) -> Iterator[tuple[str, Converter, int]]:
    """``(name, converter, registrations of that name)`` for every converter that loads and can be made; one that
    cannot is skipped with a warning naming it and why, so that a broken third-party plugin stops no other."""
    for name, plugins in registered.items():
        for plugin in plugins:
            try:
                yield name, _instance(plugin), len(plugins)
            except registry.PluginError as exc:
                log.warning("skipped: %s", exc)


def available_converters() -> dict[str, Converter]:
    """Every installed converter plugin that loads, by name (instantiated; broken ones skipped with a warning)."""
    found: dict[str, Converter] = {}
    for name, converter, _ in _loadable(registry.registrations("converter")):
        found.setdefault(getattr(converter, "name", name), converter)
    return found


def _instance(plugin: registry.Plugin) -> Converter:
    cls = plugin.load()
    try:
        return cls()
    except Exception as exc:  # a third party's constructor may raise anything
        raise registry.PluginError(f"converter plugin {plugin.name!r} of {plugin.distribution} ({plugin.target}) "
                                   f"cannot be created: {type(exc).__name__}: {exc}") from exc


def find_converter(src: str | Path, name: str | None = None) -> Converter:
    """The converter called ``name``, or the first that can open ``src``. A name two distributions register, or
    a named converter that cannot be loaded, is an :class:`InputError` that says so; others that cannot be
    loaded are skipped with a warning."""
    registered = registry.registrations("converter")
    if name is not None:
        if name not in registered:
            raise InputError(src, f"no converter named {name!r} (installed: {', '.join(sorted(registered))})")
        if len(registered[name]) > 1:
            raise InputError(src, registry.clash(registered[name]))
        try:
            return _instance(registered[name][0])
        except registry.PluginError as exc:
            raise InputError(src, str(exc)) from None
    for found, converter, registrations in _loadable(registered):
        if converter.can_open(Path(src)):
            if registrations > 1:
                raise InputError(src, registry.clash(registered[found]))
            return converter
    raise InputError(src, f"no installed converter recognises this source (installed: {', '.join(sorted(registered))})")


LISTED_SOURCES = 8  # a folder holding more traversals than this lists the first ones and how many more


def resolve_source(src: str | Path, name: str | None = None) -> tuple[Path, Converter]:
    """(folder to convert, converter): ``src`` itself, or, when no converter recognises ``src`` but exactly one
    folder inside it is a source (the folder above a traversal), that folder, said as a notice. Several such
    folders are an InputError listing them: converting all of them into one file is never what was meant."""
    src = Path(src)
    try:
        return src, find_converter(src, name)
    except InputError:
        if name is not None or not src.is_dir():
            raise
    converters = list(available_converters().values())
    inside = [d for d in sorted(src.iterdir()) if d.is_dir() and any(c.can_open(d) for c in converters)]
    if len(inside) == 1:
        log.log(NOTICE, f"{src} is the folder above a traversal: converting the one it holds, {inside[0]}")
        return inside[0], find_converter(inside[0])
    if inside:
        shown = ", ".join(d.name for d in inside[:LISTED_SOURCES])
        more = f" and {len(inside) - LISTED_SOURCES} more" if len(inside) > LISTED_SOURCES else ""
        raise InputError(src, f"holds {len(inside)} traversals, not one: {shown}{more}; convert each into its own "
                              f"file (vpr-mcap convert {inside[0]} -o {inside[0].name}.mcap)")
    return src, find_converter(src)  # the error that names the installed converters


def convert(
    src: str | Path,
    out: str | Path,
    config: ConvertConfig | None = None,
    converter: str | None = None,
    progress: Progress | None = None,
) -> ConvertReport:
    """Convert ``src`` into the MCAP file ``out`` (written atomically: nothing there on failure); ``src`` may be the
    folder above a single traversal (:func:`resolve_source`)."""
    src = Path(src)
    if not src.exists():
        raise InputError(src, "no such file or folder")
    src, plugin = resolve_source(src, converter)
    with McapWriter(out) as writer:
        report = plugin.convert(src, writer, config or ConvertConfig(), progress)
    return report
