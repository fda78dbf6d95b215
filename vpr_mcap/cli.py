"""The ``vpr-mcap`` command. Thin: parse arguments, call the library, show progress.

Each command lives in the section of its layer below; library code never prints. Errors the user can
fix (:class:`~vpr_mcap.errors.InputError`, :class:`~vpr_mcap.errors.OfflineError`) become one line on
stderr and exit status 2.
"""

from __future__ import annotations

import sys

import typer
from rich.console import Console

from vpr_mcap.errors import InputError, OfflineError

app = typer.Typer(
    name="vpr-mcap",
    help="Visual place recognition verification on robot drive logs stored as MCAP.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
console = Console(stderr=True)

EXIT_BAD_INPUT = 2


@app.callback()
def _root() -> None:
    """Visual place recognition verification on robot drive logs stored as MCAP."""


# ---------------------------------------------------------------- synth / convert / info (issue 2)


# ---------------------------------------------------------------- geometry (issue 3)


# ---------------------------------------------------------------- matching (issue 4)


# ---------------------------------------------------------------- annotate / export / train / evaluate / demo (issue 5)


# ---------------------------------------------------------------- entry point


def main(argv: list[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default: ``sys.argv[1:]``) and return the exit status."""
    try:
        app(args=argv, prog_name="vpr-mcap", standalone_mode=False)
    except typer.Exit as exc:
        return exc.exit_code
    except typer.TyperException as exc:  # usage errors: bad option, missing argument
        show = getattr(exc, "show", None)
        show() if show else console.print(exc.format_message())
        return exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        console.print("aborted")
        return 130
    except (InputError, OfflineError) as exc:
        console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        return EXIT_BAD_INPUT
    return 0


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())
