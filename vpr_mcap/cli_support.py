"""The conventions every ``vpr-mcap`` command follows, in one place (``docs/cli.md``).

* Exit status: 0 done; 2 bad input, options or environment (one ``error:`` line on stderr, no output
  left behind); 130 interrupted by Ctrl-C (128 + the signal number for SIGTERM and SIGHUP); 1 only
  for a bug, with its traceback.
* Options on every command: ``-q/--quiet`` (only warnings and errors), ``-v/--verbose`` (library
  details: file checks, cache decisions, per-step times), ``--json`` (one JSON object on stdout: what was
  written and measured, or what a command that writes nothing found); on every command that writes something
  ``--overwrite`` (an existing output is refused without it, before any work); on commands that read MCAP files
  ``--no-verify`` (skip the CRC checks, :mod:`vpr_mcap.io.integrity`); on commands that decode messages
  ``--strict`` (a message that cannot be used is an error, not skipped: :mod:`vpr_mcap.io.problems`).
* Human output goes to stderr, stdout carries only results (tables, JSON). On a terminal progress is a
  transient bar; elsewhere (a pipe, a log file, CI) it is a plain line every
  ``$VPR_MCAP_PROGRESS_SECONDS`` (default 10) and nothing is wrapped.
"""

from __future__ import annotations

import _thread
import contextlib
import contextvars
import dataclasses
import functools
import importlib
import inspect
import json
import logging
import os
import signal
import sys
import threading
import time
import typing
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, ClassVar

import typer
from rich.console import Console
from rich.text import Text
from typer.core import TyperCommand

from vpr_mcap.choices import what
from vpr_mcap.config import ConfigError, choose, not_one_of, override
from vpr_mcap.environment import environment
from vpr_mcap.errors import InputError, MissingExtra, OfflineError, PluginError, WorkerLost, missing_system_library
from vpr_mcap.io.outputs import OutputRun, check_output, command_outputs, current_run, declare
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.text import NOTICE

EXIT_OK, EXIT_BUG, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
PROGRESS_SECONDS_ENV = "VPR_MCAP_PROGRESS_SECONDS"
_HANDLED_SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP")) if s)


class Interrupted(BaseException):
    """A signal asked the command to stop: unwinds like KeyboardInterrupt, so partial outputs are removed."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


@contextlib.contextmanager
def signals_interrupt() -> Iterator[None]:
    """Within the block SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` (each signal that is not
    ignored: a run under ``nohup`` keeps ignoring SIGHUP). The main thread only; handlers restored after.

    Python runs the handler between two bytecodes of whatever code the main thread runs, and some places swallow
    what it raises: a destructor (``__del__``), a callback from C (ctypes, a library's hook), each reported
    through ``sys.unraisablehook`` with a traceback and the run going on. There the interrupt is taken back
    quietly and raised again a moment later, from another thread (:func:`_thread.interrupt_main`), at the next
    bytecode outside the hook, so it always ends the run. While a command's outputs are being settled (kept or
    undone, :func:`vpr_mcap.io.outputs.command_outputs`) a signal waits until that is done."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}

    def interrupt(signum, _frame):
        run = current_run()
        if run is not None and run.holding is not None:  # outputs being settled: the signal ends the run after
            run.holding.append(signum)
            return
        raise Interrupted(signum)

    for sig in _HANDLED_SIGNALS:
        if signal.getsignal(sig) is not signal.SIG_IGN:
            previous[sig] = signal.signal(sig, interrupt)
    hook = sys.unraisablehook

    def swallowed(unraisable: Any) -> None:
        if isinstance(unraisable.exc_value, Interrupted):  # raised again from another thread once the hook has
            again = threading.Timer(0.01, _thread.interrupt_main, (unraisable.exc_value.signum,))  # returned (in
            again.daemon = True  # the hook it would be swallowed again), where it can end the run
            again.start()
            return
        hook(unraisable)

    sys.unraisablehook = swallowed
    try:
        yield
    finally:
        sys.unraisablehook = hook
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def interruption(exc: BaseException) -> Interrupted | None:
    """The :class:`Interrupted` that ``exc`` is, or that it was raised while handling (a library that turns
    whatever stops it into its own error, a cleanup failing because the interrupt came in the middle): a signal
    ends the run with its own status and line whatever the interrupted code made of it."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        if isinstance(current, Interrupted):
            return current
        seen.add(id(current))
        current = current.__cause__ or current.__context__
    return None


def _console(stderr: bool) -> Console:
    """A rich console; off a terminal it never wraps (a long path stays on its line)."""
    console = Console(stderr=stderr)
    if console.is_terminal:
        return console
    return Console(stderr=stderr, width=100_000, soft_wrap=True, no_color=True)


def time_left(elapsed: float, done: int, total: int | None) -> str:
    """``, about 40 s left`` of a step ``done`` of ``total`` into it after ``elapsed`` seconds, at its rate so far
    (nothing before its first item is done, or where the total is unknown)."""
    if not total or done <= 0 or done >= total:
        return ""
    left = elapsed / done * (total - done)
    return f", about {left:.0f} s left" if left < 90 else f", about {left / 60:.0f} min left"


class _PlainProgress:
    """Progress for logs and pipes: a plain line at most every ``interval`` seconds, and when a step ends; the
    time the step has left at its rate so far."""

    def __init__(self, say: Callable[[str], None], label: str, interval: float) -> None:
        self.say, self.label, self.interval = say, label, interval
        self.start = time.monotonic()
        self.last: dict[str, float] = {}
        self.began: dict[str, float] = {}  # when each step was first called
        self.finished: set[str] = set()

    def __call__(self, step: str, done: int, total: int | None) -> None:
        now = time.monotonic()
        self.began.setdefault(step, now)
        ended = total is not None and done >= total
        if step in self.finished or (not ended and now - self.last.get(step, self.start) < self.interval):
            return
        if ended and step not in self.last:  # a step that was over before its first line: say nothing
            self.finished.add(step)
            return
        self.last[step] = now
        if ended:
            self.finished.add(step)
        amount = f"{done}/{total} ({100 * done / max(total, 1):.0f} %)" if total else f"{done}"
        name = f"{self.label} {step}".strip() if step != self.label else self.label
        self.say(f"{name}: {amount}, {now - self.start:.0f} s{time_left(now - self.began[step], done, total)}")


class _StepBars:
    """A rich Progress with one bar per named step; called as ``progress(step, done, total)``."""

    def __init__(self, bar) -> None:
        self.bar, self.tasks = bar, {}

    def __call__(self, step: str, done: int, total: int | None) -> None:
        if step not in self.tasks:
            self.tasks[step] = self.bar.add_task(step, total=total)
        self.bar.update(self.tasks[step], completed=done, total=total)


def table(columns: Sequence[str], rows: Iterable[Sequence[object]]) -> Any:
    """A rich table of plain cells, one row per item of ``rows``."""
    from rich.table import Table

    out = Table(*columns)
    for row in rows:
        out.add_row(*map(str, row))
    return out


def topic_table(columns: Sequence[str], rows: Iterable[Sequence[object]]) -> Any:
    """A table whose first column (a topic name) is never cut, its second folds on a narrow terminal and the rest
    are right-aligned numbers."""
    from rich.table import Table

    cells = [list(map(str, row)) for row in rows]
    out = Table(box=None, pad_edge=False)
    out.add_column(columns[0], no_wrap=True, min_width=max([len(r[0]) for r in cells], default=len(columns[0])))
    out.add_column(columns[1], overflow="fold")
    for heading in columns[2:]:
        out.add_column(heading, justify="right", no_wrap=True)
    for row in cells:
        out.add_row(*row)
    return out


class _LogToUi(logging.Handler):
    """Library log records as ``warning: ...`` lines (and, with -v, ``info`` lines) on stderr."""

    def __init__(self, ui: Ui) -> None:
        super().__init__()
        self.ui = ui

    def emit(self, record: logging.LogRecord) -> None:
        prefix = "warning: " if record.levelno >= logging.WARNING else ""
        self.ui.err.print(prefix + record.getMessage(), highlight=False, soft_wrap=True, markup=False)


@dataclass
class Ui:
    """How a command talks: human lines on stderr (unless quiet), results on stdout, the output policy."""

    quiet: bool = False
    verbose: bool = False
    json: bool = False
    overwrite: bool = False
    strict: bool = False  # --strict: a message that cannot be used is an error, not skipped (io/problems.py)
    err: Console = field(default_factory=lambda: _console(stderr=True))
    out: Console = field(default_factory=lambda: _console(stderr=False))

    def problems(self) -> MessageProblems:
        """The run's recorder of messages it cannot use: each skipped with a warning, or with --strict an error."""
        return MessageProblems(strict=self.strict)

    def say(self, text: str) -> None:
        """A line for people (stderr), unless --quiet."""
        if not self.quiet:
            self.err.print(text, highlight=False, soft_wrap=True, markup=False)

    def detail(self, text: str) -> None:
        """A line shown with --verbose only."""
        if self.verbose and not self.quiet:
            self.err.print(text, highlight=False, soft_wrap=True, markup=False)

    def show(self, *renderables: Any) -> None:
        """Results for people on stdout (tables), unless --json or --quiet."""
        if not self.json and not self.quiet:
            for renderable in renderables:
                self.out.print(renderable)

    def result(self, *parts: Any) -> None:
        """Results on stdout (lines, tables) whatever ``-q`` says: what a command that writes nothing is run for."""
        for part in parts:
            self.out.print(part, highlight=False, soft_wrap=True, markup=False)

    def output(self, path: Path, *, inputs: Iterable[Path | None], folder: bool = False,
               container: bool = False) -> Path:
        """Check an output before any work: never one of the command's ``inputs`` (files or folders: the same
        file, a link to one, inside an input folder, or a folder holding one), writable, and not already there
        unless --overwrite; then declare it, so that what the command wrote there is removed if it fails. A
        ``container`` is a folder the outputs go into, whose files stay (batch, download-ee5346)."""
        check_output(path, self.overwrite, folder, inputs, container)
        declare(path, container)
        return path

    @contextlib.contextmanager
    def progress(self, label: str) -> Iterator[Callable[[str, int, int | None], None]]:
        """Yield ``progress(step, done, total)``: bars on a terminal, plain lines elsewhere, none if quiet."""
        if self.quiet:
            yield lambda *_: None
        elif self.err.is_terminal:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            columns = (TextColumn("{task.description:<24}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                       TextColumn("left"), TimeRemainingColumn())
            with Progress(*columns, console=self.err, transient=True) as bar:
                yield _StepBars(bar)
        else:
            yield _PlainProgress(self.say, label, environment().VPR_MCAP_PROGRESS_SECONDS)

    @contextlib.contextmanager
    def bar(self, label: str) -> Iterator[Callable[[int, int | None], None]]:
        """Yield ``update(done, total)`` for a library's single-step progress callback."""
        with self.progress(label) as step:
            yield lambda done, total=None: step(label, done, total)

    @contextlib.contextmanager
    def logging(self) -> Iterator[None]:
        """Route the library's log records (``vpr_mcap.*``) to stderr: warnings always, notices (what a run chose,
        :data:`vpr_mcap.text.NOTICE`) unless -q, info with -v."""
        logger = logging.getLogger("vpr_mcap")
        handler = _LogToUi(self)
        level = logging.WARNING if self.quiet else logging.INFO if self.verbose else NOTICE
        handler.setLevel(level)
        old_level = logger.level
        logger.addHandler(handler)
        logger.setLevel(min(level, old_level) if old_level else level)
        try:
            yield
        finally:
            logger.removeHandler(handler)
            logger.setLevel(old_level)


# ---------------------------------------------------------------- options that set a configuration


Choices = type[StrEnum] | Callable[[], Sequence[str]]  # an enum of vpr_mcap.choices, or a function listing names


@dataclass(eq=False)
class Setting:
    """An option of an option group that sets one field of its configuration: ``key``, the field's dotted path
    (default: the group field's own name), by the option ``flag`` (default: ``--`` and that name, ``_`` as ``-``).

    The value is None unless given, so a configuration file keeps its own; ``--help`` shows the configuration
    field's help, default and limits (looked up then: importing a configuration can cost seconds), or ``help``
    where the command words it its own way; a value the configuration refuses is reported against this option
    (``Invalid value for '--max-pairs': pairs.max_pairs: must be at least 1, not 0``). ``choices`` (an enum of
    :mod:`vpr_mcap.choices`, or a function listing names) are checked as the option is read."""

    help: str = ""  # the command's own words for the field (default: the field's ``help``, vpr_mcap.config.setting)
    key: str = ""
    flag: str = ""
    choices: Choices | None = None
    parser: Callable[[str], Any] | None = None  # the option's text to the field's value (``320x240`` -> (320, 240))
    shown: Callable[[Any], str] = str  # the field's default as ``--help`` shows it
    metavar: str | None = None  # what ``--help`` calls the value (default: its type, or the choices)
    check: Callable[[Any], None] | None = None  # more than the configuration checks (a ValueError refuses the value)
    many: bool = False  # comma-separated choices (``sift,orb``), each checked, none twice

    def __set_name__(self, owner: type, name: str) -> None:  # the group field this is the default of
        self.key, self.flag = self.key or name, self.flag or "--" + name.replace("_", "-")

    def option(self) -> Any:
        """The typer option."""
        choices = self.choices
        return typer.Option(
            None, self.flag, help=self.help or None, parser=self.parser,
            callback=one_of(choices, self.flag.lstrip("-"), self.check, self.many) if choices else None,
            metavar="<" + "|".join(_names(choices)) + ">" if isinstance(choices, type) else self.metavar,
            autocompletion=(lambda incomplete: [n for n in _names(choices) if n.startswith(incomplete)])
            if choices else None)


def setting(help: str = "", *, key: str = "", flag: str = "", choices: Choices | None = None,
            parser: Callable[[str], Any] | None = None, shown: Callable[[Any], str] = str, metavar: str | None = None,
            check: Callable[[Any], None] | None = None, many: bool = False) -> Any:
    """An option group field's default: the option that sets a configuration field (:class:`Setting`)."""
    return Setting(help, key, flag, choices, parser, shown, metavar, check, many)


def _names(choices: Choices) -> list[str]:
    if isinstance(choices, type) and issubclass(choices, StrEnum):
        return [m.value for m in choices]
    return list(choices())


def one_of(choices: Choices, what: str, then: Callable[[Any], None] | None = None,
           many: bool = False) -> Callable[[Any], Any]:
    """An option callback refusing a value that is not one of ``choices`` (an enum's member is passed on), with
    the message a configuration file gets for it; ``then(value)`` may refuse more (a ValueError). ``many``: a
    comma-separated list of choices (of names), each checked and none given twice."""

    def check(value: Any) -> Any:
        if value is None:
            return None
        try:
            if isinstance(choices, type):
                value = choose(choices, value)
            elif many:
                given, names = split_names(value) or [""], _names(choices)
                for name in given:
                    if name not in names:
                        raise not_one_of(what, name, names)
                if twice := sorted({n for n in given if given.count(n) > 1}):
                    raise ValueError(f"{', '.join(twice)} given more than once")
                value = ",".join(given)
            elif value not in (names := _names(choices)):
                raise not_one_of(what, value, names)
            if then is not None:
                then(value)
            return value
        except ValueError as exc:
            raise typer.BadParameter(str(exc)) from None

    return check


def choice(choices: type[StrEnum], default: StrEnum, *flags: str, help: str) -> Any:
    """An option that is one of an enum's members (not a configuration field: those are :func:`setting` s)."""
    return typer.Option(default, *flags, help=help, callback=one_of(choices, what(choices)),
                        metavar="<" + "|".join(choices) + ">")


def split_names(value: str | None) -> list[str] | None:
    """``a, b,`` -> ``["a", "b"]``; None for None."""
    return [v.strip() for v in value.split(",") if v.strip()] if value else None


def names_option(default: str | None, help: str) -> Any:
    """An option holding comma-separated names; given, it must name at least one."""

    def check(value: str | None) -> str | None:
        if value is not None and not split_names(value):
            raise typer.BadParameter("give at least one name (comma-separated)")
        return value

    return typer.Option(default, callback=check, help=help)


def image_size(value: str) -> tuple[int, int]:
    """``WxH`` (``320x240``) as ``(320, 240)``."""
    try:
        w, h = (int(p) for p in value.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"expected WxH, e.g. 320x240, not {value!r}") from None
    return w, h


def shown_size(size: tuple[int, int]) -> str:
    return f"{size[0]}x{size[1]}"


class OptionGroup:
    """Base of an option group: a dataclass of options, its settings for the configuration ``CONFIG`` names
    (``"module:Class"``); a command takes it as one parameter (:func:`command`)."""

    CONFIG: ClassVar[str | None] = None

    def given(self) -> dict[str, Any]:
        """The values given for the group's settings, by dotted key (for :func:`vpr_mcap.config.override`)."""
        # a group (cli_options.py) is a dataclass, this base is not:
        return {f.default.key: getattr(self, f.name) for f in dataclasses.fields(self)  # type: ignore[arg-type]
                if isinstance(f.default, Setting) and getattr(self, f.name) is not None}

    def config(self) -> Any:
        """The configuration with the options given over its defaults (checked: a value it refuses is an
        error naming its option)."""
        module, _, name = str(self.CONFIG).partition(":")
        return override(getattr(importlib.import_module(module), name)(), self.given())


def _field_of(config: str, key: str, made: dict[str, Any]) -> tuple[Any, dataclasses.Field]:
    """The default and the field of ``key`` in configuration ``config`` (``"module:Class"``, imported now)."""
    if config not in made:
        module, _, name = config.partition(":")
        made[config] = getattr(importlib.import_module(module), name)()
    owner, *path = [made[config], *key.split(".")]
    for part in path[:-1]:
        owner = getattr(owner, part)
    return getattr(owner, path[-1]), next(f for f in dataclasses.fields(owner) if f.name == path[-1])


def _limits(field: dataclasses.Field) -> str:
    """A field's declared bounds for ``--help``: ``>= 1``, ``> 0, <= 1``."""
    words = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}
    return ", ".join(f"{words[k]} {field.metadata[k]}" for k in words if k in field.metadata)


def _command_class(settings: dict[str, tuple[Setting, str]]) -> type[TyperCommand]:
    """A command whose ``--help`` shows each setting's default, limits and choices, looked up only then."""

    class Command(TyperCommand):
        def format_help(self, ctx: Any, formatter: Any) -> None:
            made: dict[str, Any] = {}
            params: list[Any] = self.params  # options of typer's own click copy: help, show_default are theirs
            for param in params:
                if param.name not in settings:
                    continue
                s, config = settings[param.name]
                if s.choices is not None and not isinstance(s.choices, type):
                    param.metavar = "<" + "|".join(s.choices()) + ">"
                try:
                    value, field = _field_of(config, s.key, made)
                except ImportError:  # an optional extra (view: the Rerun SDK): no defaults to show
                    continue
                text, limits = s.help or field.metadata.get("help", ""), _limits(field)
                param.help = f"{text} ({limits})" if limits else text
                if value is not None and not isinstance(value, bool):  # a flag's default is its absence
                    param.default, param.show_default = s.shown(value), True
            super().format_help(ctx, formatter)

    return Command


def _option_error(exc: ConfigError, given: dict[str, Setting]) -> Exception:
    """A refused configuration value as a usage error of the option that gave it (else as it is)."""
    if exc.key in given:
        return typer.BadParameter(str(exc), param_hint=[given[exc.key].flag])  # quoted, as click quotes them
    return exc


def refuse_undecodable_names(value: Any) -> None:
    """An :class:`InputError` for a path among ``value`` (a path, a list of them, an option group) whose name holds
    bytes that are not UTF-8: the name goes into MCAP metadata, Parquet columns and messages, which are UTF-8."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            refuse_undecodable_names(getattr(value, f.name))
        return
    for path in value if isinstance(value, (list, tuple)) else [value]:
        if isinstance(path, Path):
            try:
                str(path).encode("utf-8")
            except UnicodeEncodeError:
                bad = next((b for b in os.fsencode(path) if b >= 0x80), 0)
                raise InputError(path, f"the name holds bytes that are not UTF-8 text (0x{bad:02x}); file names are "
                                       "recorded as UTF-8 text: rename it") from None


def _param(name: str, default: Any, *decls: str, help: str) -> inspect.Parameter:
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=type(default),
                             default=typer.Option(default, *decls, help=help))


def command(app: typer.Typer, name: str, *, writes: bool = True, reads_mcap: bool = False,
            overwrite: bool | None = None, reads_messages: bool = False) -> Callable:
    """Register ``fn(ui, ...)`` as command ``name`` with the common options (module docstring);
    ``reads_messages``: the command decodes messages, and ``--strict`` makes one it cannot use an error.

    ``fn`` returns the JSON-ready dict of what it wrote and measured (``--json`` prints it with the
    command's name and ``written`` list first), or None. ``overwrite`` (default: ``writes``) adds
    ``--overwrite``; an idempotent command (one that keeps what is already right) goes without it.

    A parameter annotated with an option group (an :class:`OptionGroup` dataclass: options and
    :func:`setting` s) becomes one option per field and arrives as that dataclass; ``--help`` shows each
    setting's default and limits from the group's ``CONFIG``.
    """
    overwrite = writes if overwrite is None else overwrite

    def register(fn: Callable[..., dict | None]) -> Callable:
        hints = typing.get_type_hints(fn)
        params, groups, settings = [], {}, {}  # settings: option name -> (Setting, its group's CONFIG)
        for p in inspect.signature(fn).parameters.values():
            group = hints.get(p.name)
            if p.name == "ui":
                continue
            if p.name == "as_json":  # --json is common: a command reads it as ``ui.json``
                raise TypeError(f"command {name!r} declares its own --json; it gets ui.json")
            if not (isinstance(group, type) and issubclass(group, OptionGroup)):
                params.append(p.replace(kind=inspect.Parameter.KEYWORD_ONLY, annotation=group))
                continue
            groups[p.name], types = group, typing.get_type_hints(group)
            if not dataclasses.is_dataclass(group):
                raise TypeError(f"option group {group.__name__} is not a dataclass")
            for f in dataclasses.fields(group):
                default = f.default
                if isinstance(default, Setting):
                    settings[f.name], default = (default, group.CONFIG), default.option()
                params.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, annotation=types[f.name],
                                                default=default))
        params += [_param("quiet", False, "-q", "--quiet", help="print only warnings and errors"),
                   _param("verbose", False, "-v", "--verbose", help="print details: file checks, cache, timings")]
        params.append(_param("as_json", False, "--json", help="print one JSON object on stdout: what was written "
                                                              "and measured" if writes
                             else "print one JSON object on stdout instead of the table"))
        if overwrite:
            params.append(_param("overwrite", False, "--overwrite", help="replace an existing output"))
        if reads_mcap:
            params.append(_param("no_verify", False, "--no-verify", help="skip the CRC checks of input MCAP files"))
        if reads_messages:
            params.append(_param("strict", False, "--strict", help="a message that cannot be used (an image that "
                                                                   "does not decode, a bad point cloud, a non-finite "
                                                                   "pose) is an error, not skipped with a warning"))

        @functools.wraps(fn)
        def run(**kwargs: Any) -> None:
            from vpr_mcap.io.inputs import reading_once
            from vpr_mcap.io.integrity import verification

            ui = Ui(quiet=kwargs.pop("quiet"), verbose=kwargs.pop("verbose"), json=kwargs.pop("as_json"),
                    overwrite=kwargs.pop("overwrite", False), strict=kwargs.pop("strict", False))
            verify = not kwargs.pop("no_verify", False)
            given = {s.key: s for member, (s, _) in settings.items() if kwargs.get(member) is not None}
            for group_name, group in groups.items():
                kwargs[group_name] = group(**{f.name: kwargs.pop(f.name) for f in dataclasses.fields(group)})
            environment()  # every variable the tool reads checked like an option, before any work
            for value in kwargs.values():
                refuse_undecodable_names(value)
            # every input read once; what the command wrote undone if it fails (vpr_mcap.io.outputs)
            with ui.logging(), verification(verify), reading_once(), command_outputs(ui.overwrite) as outputs:
                _note_outputs(outputs)
                try:
                    result = fn(ui, **kwargs)
                except ConfigError as exc:
                    raise _option_error(exc, given) from None
            if ui.json and result is not None:
                typer.echo(json.dumps({"command": name, **result}, indent=2, default=str))

        typing.cast(Any, run).__signature__ = inspect.Signature(params)  # what typer reads the options from
        run.__annotations__ = {p.name: p.annotation for p in params}
        return app.command(name, cls=_command_class(settings))(run)

    return register


# ---------------------------------------------------------------- exit status


def _error(text: str) -> None:
    """The one stderr line of a failed command (a name's bytes that are not UTF-8 shown as ``\\xff``)."""
    text = text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    _console(stderr=True).print(Text.assemble(("error:", "bold red"), " ", text), soft_wrap=True, highlight=False)


def os_error_line(exc: OSError) -> str:
    """What the system refused, in a line: the path (and the second one of a rename or link) and the reason."""
    names = " -> ".join(str(n) for n in (exc.filename, exc.filename2) if n is not None)
    reason = exc.strerror or str(exc) or type(exc).__name__
    return f"{names}: {reason}" if names else reason


# the outputs of the command run_app is running: a signal that comes once they are kept is not said to remove them
_runs: contextvars.ContextVar[list[OutputRun] | None] = contextvars.ContextVar("vpr_mcap_command_runs", default=None)


def _note_outputs(outputs: OutputRun) -> None:
    runs = _runs.get()
    if runs is not None:
        runs.append(outputs)


@contextlib.contextmanager
def _watching_outputs() -> Iterator[list[OutputRun]]:
    runs: list[OutputRun] = []
    token = _runs.set(runs)
    try:
        yield runs
    finally:
        _runs.reset(token)


def _interrupted_line(exc: Interrupted, runs: Sequence[OutputRun]) -> str:
    """What a signal did: removed the output being written, or came once the command had finished (the output
    complete and kept, though the status still says the run was stopped)."""
    if runs and all(r.kept for r in runs):
        return f"interrupted by {exc.name} once the command had finished; its output is complete and was kept"
    return f"interrupted by {exc.name}; the output being written was removed"


def run_app(app: typer.Typer, argv: list[str] | None) -> int:
    """Run ``app`` on ``argv`` and return the exit status: each error a user can fix (bad input, options or
    configuration; an environment that refuses the output) is one line on stderr and status 2; a signal is
    128 + its number; anything else is a bug and shows its traceback (status 1)."""
    with signals_interrupt(), _watching_outputs() as runs:
        try:
            try:
                status = app(args=argv, prog_name="vpr-mcap", standalone_mode=False)
            except BaseException as exc:
                interrupted = interruption(exc)
                if interrupted is None or interrupted is exc:
                    raise
                raise interrupted from None
        except Interrupted as exc:
            _error(_interrupted_line(exc, runs))
            return exc.exit_code
        except KeyboardInterrupt:  # raised by something other than our handler
            _error("interrupted; the output being written was removed")
            return EXIT_INTERRUPTED
        except typer.Exit as exc:
            return exc.exit_code
        except typer.TyperException as exc:  # usage errors: bad option, missing argument
            if type(exc).__name__ == "NoArgsIsHelpError":  # bare `vpr-mcap` or a group without a command
                _console(stderr=True).print(exc.format_message(), highlight=False, markup=False)
                return exc.exit_code
            ctx = getattr(exc, "ctx", None)
            hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
            _error(exc.format_message().replace("\n", " ") + hint)
            return exc.exit_code
        except typer.Abort:
            _error("aborted")
            return EXIT_INTERRUPTED
        except (InputError, OfflineError, PluginError, WorkerLost, ConfigError, MissingExtra) as exc:
            _error(str(exc))
            return EXIT_BAD_INPUT
        except ImportError as exc:  # a system library the loader cannot find (libGL): the environment, not a bug
            line = missing_system_library(exc)
            if line is None:
                raise
            _error(line)
            return EXIT_BAD_INPUT
        except OSError as exc:  # what the system refused (a name too long, a folder that cannot be made, a full disk)
            _error(os_error_line(exc))
            return EXIT_BAD_INPUT
    return status if isinstance(status, int) else 0
