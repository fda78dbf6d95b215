"""Inputs read once: a pair list, a model, a configuration or a manifest may be a pipe (a FIFO, ``/dev/stdin``),
which can be read only once, so every input that is not an MCAP file is read whole through
:func:`read_input`, and its hash (provenance) is computed from the bytes read, never by opening it again.

Within a :func:`reading_once` scope (a command, an ``annotate`` or ``batch`` run) a file is read at most once
and later reads get the same bytes, so what a run used and what it records are one thing even if the file
changes meanwhile. MCAP inputs are different: their readers seek (summary at the end, chunks by index) and
open a drive several times, so a pipe is refused there with a clear message (:func:`require_regular_file`).
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import os
import stat
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from vpr_mcap.errors import InputError

__all__ = ["InputBytes", "read_input", "read_input_text", "input_digest", "reading_once", "require_regular_file"]


@dataclass(frozen=True)
class InputBytes:
    """The whole content of one input as read, and its SHA-256."""

    path: Path
    data: bytes

    @property
    def sha256(self) -> str:
        return f"sha256:{hashlib.sha256(self.data).hexdigest()}"


_read: contextvars.ContextVar[dict[tuple[int, int], InputBytes] | None] = contextvars.ContextVar(
    "vpr_mcap_inputs", default=None)


@contextlib.contextmanager
def reading_once() -> Iterator[None]:
    """Within the block each input is read at most once (nested blocks share the outer one's reads)."""
    if _read.get() is not None:
        yield
        return
    token = _read.set({})
    try:
        yield
    finally:
        _read.reset(token)


def _stat(path: Path, what: str) -> os.stat_result:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except OSError as exc:
        raise InputError(path, f"cannot read it ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(path, f"is a folder, not {_a(what)}")
    return st


def read_input(path: str | Path, what: str = "file") -> InputBytes:
    """Every byte of ``path`` (a file, a FIFO, ``/dev/stdin``), read once per :func:`reading_once` scope."""
    path = Path(path)
    st = _stat(path, what)
    seen = _read.get()
    key = (st.st_dev, st.st_ino)
    if seen is not None and key in seen:
        return seen[key]
    try:
        with open(path, "rb") as stream:
            data = stream.read()
    except IsADirectoryError:
        raise InputError(path, f"is a folder, not {_a(what)}") from None
    except OSError as exc:
        raise InputError(path, f"cannot read it ({exc.strerror or exc})") from None
    read = InputBytes(path, data)
    if seen is not None:
        seen[key] = read
    return read


def read_input_text(path: str | Path, what: str = "text file") -> str:
    """:func:`read_input` decoded as UTF-8 (a byte-order mark, as spreadsheets write it, dropped)."""
    read = read_input(path, what)
    try:
        return read.data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(path, f"not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None


def input_digest(path: str | Path) -> tuple[str, int]:
    """``(sha256:<hex>, size in bytes)`` of the bytes of ``path`` as this run read them (read now if not yet)."""
    read = read_input(path)
    return read.sha256, len(read.data)


def is_regular_file(path: str | Path) -> bool:
    """Whether ``path`` names a regular file (links followed): one that can be opened again and sought."""
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except OSError:
        return False


def require_regular_file(path: str | Path, what: str = "MCAP file") -> None:
    """An :class:`InputError` unless ``path`` is a regular file; a pipe or device is named as one, since an
    MCAP reader needs to seek and a run opens a drive more than once."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(path, f"no such {what}") from None
    except OSError as exc:
        raise InputError(path, f"cannot read it ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(path, f"is a folder, not {_a(what)}")
    if stat.S_ISFIFO(st.st_mode) or stat.S_ISCHR(st.st_mode) or stat.S_ISSOCK(st.st_mode):
        kind = "a pipe (FIFO)" if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode) else "a device"
        raise InputError(path, f"is {kind}, not {_a(what)}: it is read with seeking (its index is at the end) "
                               "and more than once; save it to a file first")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(path, "not a regular file")


def _a(what: str) -> str:
    """``a model file``, ``an MCAP file``."""
    return f"{'an' if what[:1].lower() in 'aeio' or what.startswith(('MCAP', 'SVM')) else 'a'} {what}"
