"""Errors that the CLI turns into one line on stderr and a non-zero exit."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path


@dataclass
class InputError(Exception):
    """Bad user input: names the file (and line, when known) and what is wrong with it."""

    path: str | Path
    message: str
    line: int | None = None

    def __str__(self) -> str:
        where = f"{self.path}:{self.line}" if self.line is not None else f"{self.path}"
        return f"{where}: {self.message}"


class FrameError(InputError):
    """A camera frame given to the verifier (:mod:`vpr_mcap.api`) that cannot be used: its image, intrinsics, point
    cloud or depth image, named with what is wrong, before any work (so never a partial verdict)."""


class OfflineError(RuntimeError):
    """Something (model weights, usually) is missing and cannot be downloaded; says where to put it."""


class WorkerLost(RuntimeError):
    """A worker running annotate's passes died and its work could not be retried (killed, out of memory)."""


class UnusableMessage(ValueError):
    """One message that cannot be used (an image that does not decode, a point cloud whose layout disagrees with
    its fields, a non-finite pose): the run skips it and goes on (:class:`vpr_mcap.io.problems.MessageProblems`),
    or stops with ``--strict``. The text says what is wrong with the message, not where it is."""


class MissingExtra(ImportError):
    """An optional part is not installed: one line naming what needs it and the ``pip install`` that adds it.

    An ImportError, so code that lists what is importable (``vpr-mcap plugins``) treats it as one."""

    def __init__(self, what: str, extra: str, cause: str = "") -> None:
        super().__init__(what, extra, cause)
        self.what, self.extra, self.cause = what, extra, cause

    def __str__(self) -> str:
        return (f"{self.what}: not installed" + (f" ({self.cause})" if self.cause else "")
                + f"; pip install 'vpr-mcap[{self.extra}]'")


# Debian/Ubuntu packages of the system libraries our wheels load but do not ship (OpenCV: GL and GLib; the X
# libraries of older opencv-python builds; the OpenMP runtime of scikit-learn and torch on slim images).
SYSTEM_PACKAGES = {"libGL.so.1": "libgl1", "libEGL.so.1": "libegl1", "libglib-2.0.so.0": "libglib2.0-0",
                   "libgthread-2.0.so.0": "libglib2.0-0", "libgobject-2.0.so.0": "libglib2.0-0",
                   "libSM.so.6": "libsm6", "libICE.so.6": "libice6", "libXext.so.6": "libxext6",
                   "libXrender.so.1": "libxrender1", "libX11.so.6": "libx11-6", "libgomp.so.1": "libgomp1"}
# what to install with a library's package, because the same module loads these next (OpenCV: GL, then GLib)
SYSTEM_PACKAGES_TOGETHER = {"cv2": ("libgl1", "libglib2.0-0")}
_SHARED_LIBRARY = re.compile(r"(?:^|/)(lib[^/\s:]+\.so(?:\.[0-9.]+)?): (.+)$")


def missing_system_library(exc: ImportError) -> str | None:
    """One line for an ImportError raised because the dynamic loader could not load a system library (``libGL.so.1:
    cannot open shared object file``): the library, the module that needed it and the ``apt-get install`` that
    adds it. None for any other ImportError."""
    match = _SHARED_LIBRARY.search(str(exc).strip().splitlines()[-1] if str(exc).strip() else "")
    if match is None:
        return None
    library, reason = match.groups()
    module = exc.name or _importing_module(exc)
    top = module.split(".")[0] if module else ""
    packages = list(dict.fromkeys([*filter(None, [SYSTEM_PACKAGES.get(library)]),
                                   *SYSTEM_PACKAGES_TOGETHER.get(top, ())]))
    where = f"{top} ({_DISPLAY.get(top, top)})" if top else "a module"
    install = (f"on Debian/Ubuntu: apt-get install {' '.join(packages)}" if packages
               else f"install the package that holds {library} (Debian/Ubuntu: apt-file search {library})")
    return f"{where} cannot load the system library {library} ({reason}); {install}"


_DISPLAY = {"cv2": "OpenCV", "torch": "PyTorch", "sklearn": "scikit-learn"}


def _importing_module(exc: BaseException) -> str:
    """The innermost module of the traceback that is neither importlib nor this package: the one that loaded the
    library (``cv2`` when ``import cv2`` fails inside OpenCV's loader)."""
    name = ""
    tb = exc.__traceback__
    while tb is not None:
        module = tb.tb_frame.f_globals.get("__name__", "")
        if module and not module.startswith(("importlib", "vpr_mcap", "_frozen_importlib")):
            name = module
        tb = tb.tb_next
    return name


class PluginError(ValueError):
    """A plugin that cannot be used: its module does not import, or two distributions register its name."""
