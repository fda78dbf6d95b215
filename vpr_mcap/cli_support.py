"""The conventions every ``vpr-mcap`` command follows, in one place (``docs/cli.md``).

* Exit status: 0 done; 2 bad input, options or environment (one ``error:`` line on stderr, no output
  left behind); 130 interrupted by Ctrl-C (128 + the signal number for SIGTERM and SIGHUP); 1 only
  for a bug, with its traceback.
* Options on every command: ``-q/--quiet`` (only warnings and errors), ``-v/--verbose`` (library
  details: file checks, cache decisions, per-step times); on every command that writes something
  ``--json`` (one JSON object on stdout: what was written and measured) and ``--overwrite`` (an
  existing output is refused without it, before any work); on commands that read MCAP files
  ``--no-verify`` (skip the CRC checks, :mod:`vpr_mcap.io.integrity`); on commands that decode messages
  ``--strict`` (a message that cannot be used is an error, not skipped: :mod:`vpr_mcap.io.problems`).
* Human output goes to stderr, stdout carries only results (tables, JSON). On a terminal progress is a
  transient bar; elsewhere (a pipe, a log file, CI) it is a plain line every
  ``$VPR_MCAP_PROGRESS_SECONDS`` (default 10) and nothing is wrapped.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import json
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import typer
from rich.console import Console

from vpr_mcap.io.atomic import check_output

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
    ignored: a run under ``nohup`` keeps ignoring SIGHUP). The main thread only; handlers restored after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}

    def interrupt(signum, _frame):
        raise Interrupted(signum)

    for sig in _HANDLED_SIGNALS:
        if signal.getsignal(sig) is not signal.SIG_IGN:
            previous[sig] = signal.signal(sig, interrupt)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _console(stderr: bool) -> Console:
    """A rich console; off a terminal it never wraps (a long path stays on its line)."""
    console = Console(stderr=stderr)
    if console.is_terminal:
        return console
    return Console(stderr=stderr, width=100_000, soft_wrap=True, no_color=True)


class _PlainProgress:
    """Progress for logs and pipes: a plain line at most every ``interval`` seconds, and when a step ends."""

    def __init__(self, say: Callable[[str], None], label: str, interval: float) -> None:
        self.say, self.label, self.interval = say, label, interval
        self.start = time.monotonic()
        self.last: dict[str, float] = {}
        self.finished: set[str] = set()

    def __call__(self, step: str, done: int, total: int | None) -> None:
        now = time.monotonic()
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
        self.say(f"{name}: {amount}, {now - self.start:.0f} s")


class _StepBars:
    """A rich Progress with one bar per named step; called as ``progress(step, done, total)``."""

    def __init__(self, bar) -> None:
        self.bar, self.tasks = bar, {}

    def __call__(self, step: str, done: int, total: int | None) -> None:
        if step not in self.tasks:
            self.tasks[step] = self.bar.add_task(step, total=total)
        self.bar.update(self.tasks[step], completed=done, total=total)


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

    def say(self, text: str) -> None:
        """A line for people (stderr), unless --quiet."""
        if not self.quiet:
            self.err.print(text, highlight=False, soft_wrap=True, markup=False)

    def detail(self, text: str) -> None:
        """A line shown with --verbose only."""
        if self.verbose and not self.quiet:
            self.err.print(text, highlight=False, soft_wrap=True, markup=False)

    def show(self, renderable: Any) -> None:
        """A result for people on stdout (a table), unless --json or --quiet."""
        if not self.json and not self.quiet:
            self.out.print(renderable)

    def output(self, path: Path, folder: bool = False) -> Path:
        """Check an output before any work: writable, and not already there unless --overwrite."""
        return check_output(path, self.overwrite, folder)

    @contextlib.contextmanager
    def progress(self, label: str) -> Iterator[Callable[[str, int, int | None], None]]:
        """Yield ``progress(step, done, total)``: bars on a terminal, plain lines elsewhere, none if quiet."""
        if self.quiet:
            yield lambda *_: None
        elif self.err.is_terminal:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            columns = (TextColumn("{task.description:<24}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
            with Progress(*columns, console=self.err, transient=True) as bar:
                yield _StepBars(bar)
        else:
            yield _PlainProgress(self.say, label, float(os.environ.get(PROGRESS_SECONDS_ENV, "10")))

    @contextlib.contextmanager
    def bar(self, label: str) -> Iterator[Callable[[int, int | None], None]]:
        """Yield ``update(done, total)`` for a library's single-step progress callback."""
        with self.progress(label) as step:
            yield lambda done, total=None: step(label, done, total)

    @contextlib.contextmanager
    def logging(self) -> Iterator[None]:
        """Route the library's log records (``vpr_mcap.*``) to stderr: warnings always, info with -v."""
        logger = logging.getLogger("vpr_mcap")
        handler = _LogToUi(self)
        level = logging.INFO if self.verbose else logging.WARNING
        handler.setLevel(level)
        old_level = logger.level
        logger.addHandler(handler)
        logger.setLevel(min(level, old_level) if old_level else level)
        try:
            yield
        finally:
            logger.removeHandler(handler)
            logger.setLevel(old_level)


def _param(name: str, default: Any, *decls: str, help: str) -> inspect.Parameter:
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=type(default),
                             default=typer.Option(default, *decls, help=help))


def command(app: typer.Typer, name: str, *, writes: bool = True, reads_mcap: bool = False,
            overwrite: bool | None = None, cls: type | None = None, reads_messages: bool = False) -> Callable:
    """Register ``fn(ui, ...)`` as command ``name`` with the common options (module docstring);
    ``reads_messages``: the command decodes messages, and ``--strict`` makes one it cannot use an error.

    ``fn`` returns the JSON-ready dict of what it wrote and measured (``--json`` prints it with the
    command's name and ``written`` list first), or None. ``overwrite`` (default: ``writes``) adds
    ``--overwrite``; an idempotent command (one that keeps what is already right) goes without it.
    """
    overwrite = writes if overwrite is None else overwrite

    def register(fn: Callable[..., dict | None]) -> Callable:
        own = [p for p in inspect.signature(fn).parameters.values() if p.name != "ui"]
        common = [_param("quiet", False, "-q", "--quiet", help="print only warnings and errors"),
                  _param("verbose", False, "-v", "--verbose", help="print details: file checks, cache, timings")]
        if writes:
            common.append(_param("as_json", False, "--json", help="print one JSON object on stdout: what was "
                                                                  "written and measured"))
        if overwrite:
            common.append(_param("overwrite", False, "--overwrite", help="replace an existing output"))
        if reads_mcap:
            common.append(_param("no_verify", False, "--no-verify", help="skip the CRC checks of input MCAP files"))
        if reads_messages:
            common.append(_param("strict", False, "--strict", help="a message that cannot be used (an image that "
                                                                   "does not decode, a bad point cloud, a non-finite "
                                                                   "pose) is an error, not skipped with a warning"))

        @functools.wraps(fn)
        def run(**kwargs: Any) -> None:
            from vpr_mcap.io.integrity import verification

            ui = Ui(quiet=kwargs.pop("quiet"), verbose=kwargs.pop("verbose"), json=kwargs.pop("as_json", False),
                    overwrite=kwargs.pop("overwrite", False), strict=kwargs.pop("strict", False))
            verify = not kwargs.pop("no_verify", False)
            with ui.logging(), verification(verify):
                result = fn(ui, **kwargs)
            if ui.json and result is not None:
                typer.echo(json.dumps({"command": name, **result}, indent=2, default=str))

        run.__signature__ = inspect.Signature(own + common)
        run.__annotations__ = {k: v for k, v in fn.__annotations__.items() if k != "ui"}
        return app.command(name, cls=cls)(run)

    return register
