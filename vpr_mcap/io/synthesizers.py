"""Synthetic drives as plugins: a ``Synthesizer`` writes a dataset folder of a world it makes, with ground truth.

The project's own is the synthetic street (``synthetic``, in ``converters/synthetic``), registered in the
``vpr_mcap.synthesizers`` entry-point group like any third-party one; ``vpr-mcap synth`` and ``vpr-mcap demo``
reach it only through :mod:`vpr_mcap.registry`, so the library never imports the converters' package.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from vpr_mcap import registry
from vpr_mcap.config import ConfigError

SYNTHETIC = "synthetic"  # the synthetic street in the RobotCar layout (what `synth` and `demo` write)

Progress = Callable[[int, int], None]  # (images written, images in all)


@runtime_checkable
class Synthesizer(Protocol):
    """Makes a world and writes one drive through it as a dataset folder that a converter plugin reads."""

    Config: type  # its options: a dataclass that checks its values when made

    def target(self, out_dir: Path, config: Any) -> Path:
        """The folder :meth:`write` makes under ``out_dir`` for ``config`` (to refuse an existing one early)."""
        ...

    def write(self, out_dir: Path, config: Any, progress: Progress | None = None, overwrite: bool = False) -> Path:
        """Write the drive of ``config`` under ``out_dir`` (whole or not at all) and return its folder."""
        ...


def synthesizer(name: str = SYNTHETIC) -> Synthesizer:
    """The installed synthesizer plugin ``name`` (a one-line error naming the installed ones if unknown)."""
    return registry.build("synthesizer", name)


def synthetic_config(**options: Any) -> Any:
    """The synthetic street's configuration (its plugin's ``Config``) with ``options`` over its defaults, checked."""
    return synthesizer().Config(**options)


def synthetic_check(key: str) -> Callable[[Any], None]:
    """A ``setting(check=...)`` refusing what the synthetic street refuses for its option ``key`` (a demo's
    seed, camera size): the limits stay declared once, on the plugin's ``Config``."""

    def check(value: Any) -> None:
        try:
            synthetic_config(**{key: value})
        except ConfigError as exc:
            raise ValueError(exc.message) from None

    return check
