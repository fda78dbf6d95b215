"""Inputs read once, bounded, and known: what a command opens is never what it replaces.

A pair list, a model, a configuration or a manifest may be a pipe (a FIFO, ``/dev/stdin``), which can be read
only once, so every input that is not an MCAP file is read through :func:`read_input`, and its hash
(provenance) is computed from the bytes read, never by opening it again. Each kind of input has a size limit
(``limit``: a pair list is not a gigabyte), so an input that never ends (``/dev/zero``, a FIFO fed by ``yes``)
or claims too much is one error at the limit, never memory without bound; a device (``/dev/zero``, a terminal)
is refused where a file or a pipe is wanted.

Within a :func:`reading_once` scope (a command, an ``annotate`` or ``batch`` run) a file is read at most once
and later reads get the same bytes, so what a run used and what it records are one thing even if the file
changes meanwhile. MCAP inputs are different: their readers seek (summary at the end, chunks by index) and
open a drive several times, so a pipe is refused there with a clear message (:func:`require_regular_file`).

The same scope records every input file the command opens (:func:`register_input`: by resolved name and by
device and inode, whatever links or folders led to it): the read-once reads here, each MCAP file as it is
checked, each file a converter or importer reads. The final step of every output
(:func:`vpr_mcap.io.outputs.commit`) refuses to put a file in place of any of them, so an output named through a
symlinked folder, a hard link or ``..`` can never replace a file the run read.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import os
import stat
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from vpr_mcap.errors import InputError

__all__ = ["InputBytes", "read_input", "read_input_text", "input_digest", "reading_once", "require_regular_file",
           "register_input", "opened_input", "not_inputs", "read_file", "input_lines", "MiB", "GiB"]

MiB, GiB = 1 << 20, 1 << 30
DEFAULT_LIMIT = 64 * MiB  # an input of a kind that names no limit of its own
_BLOCK = 1 * MiB


@dataclass(frozen=True)
class InputBytes:
    """The whole content of one input as read, and its SHA-256."""

    path: Path
    data: bytes

    @property
    def sha256(self) -> str:
        return f"sha256:{hashlib.sha256(self.data).hexdigest()}"


@dataclass
class OpenedInputs:
    """Every input file of one scope, by (device, inode) and by resolved name: what its outputs must never replace.
    Shared by the threads of the command (a converter reads images in a pool), so guarded by a lock."""

    by_id: dict[tuple[int, int], Path] = field(default_factory=dict)
    by_name: dict[str, Path] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(self, path: Path, st: os.stat_result) -> None:
        if not stat.S_ISREG(st.st_mode):  # a pipe is gone once read: nothing an output could replace
            return
        with self.lock:
            self.by_id.setdefault((st.st_dev, st.st_ino), path)
            self.by_name.setdefault(os.path.realpath(path), path)

    def holding(self, target: Path) -> Path | None:
        """The input that ``target`` (an existing file, or the name a file is about to take) is, or None."""
        ids = set()
        for follow in (True, False):
            with contextlib.suppress(OSError, ValueError):
                st = os.stat(target, follow_symlinks=follow)
                ids.add((st.st_dev, st.st_ino))
        with self.lock:
            for key in ids:
                if key in self.by_id:
                    return self.by_id[key]
            return self.by_name.get(os.path.realpath(target))

    def inside(self, folder: Path) -> Path | None:
        """An input lying inside ``folder`` (by resolved name), or None."""
        root = os.path.join(os.path.realpath(folder), "")
        with self.lock:
            return next((given for name, given in self.by_name.items() if name.startswith(root)), None)


_read: contextvars.ContextVar[dict[tuple[int, int], InputBytes] | None] = contextvars.ContextVar(
    "vpr_mcap_inputs", default=None)
_opened: contextvars.ContextVar[OpenedInputs | None] = contextvars.ContextVar("vpr_mcap_opened", default=None)
_registering: contextvars.ContextVar[bool] = contextvars.ContextVar("vpr_mcap_registering", default=True)
# the outermost scope's inputs, for the threads a command starts (a thread does not inherit its starter's context)
_process_opened: list[OpenedInputs] = []


@contextlib.contextmanager
def reading_once() -> Iterator[None]:
    """Within the block each input is read at most once (nested blocks share the outer one's reads), and every
    input file opened is recorded (:func:`register_input`)."""
    if _read.get() is not None:
        yield
        return
    opened = OpenedInputs()
    token, opened_token = _read.set({}), _opened.set(opened)
    _process_opened.append(opened)
    try:
        yield
    finally:
        _process_opened.remove(opened)
        _opened.reset(opened_token)
        _read.reset(token)


def current_inputs() -> OpenedInputs | None:
    """The input files recorded in this scope (in a thread the command started: the command's), None outside one."""
    opened = _opened.get()
    if opened is None and _process_opened and threading.current_thread() is not threading.main_thread():
        return _process_opened[-1]
    return opened


def register_input(path: str | Path, st: os.stat_result | None = None) -> None:
    """Record that the running command reads the file ``path`` (``st``: its stat, when the caller has it), so that
    none of its outputs replaces it. Outside a :func:`reading_once` scope, or inside :func:`not_inputs`, nothing."""
    opened = current_inputs()
    if opened is None or not _registering.get():
        return
    if st is None:
        try:
            st = os.stat(path)
        except OSError:
            return
    opened.add(Path(path), st)


def opened_input(target: str | Path, folder: bool = False) -> Path | None:
    """The input of this scope that writing ``target`` would replace (a ``folder``: one inside it), or None."""
    opened = current_inputs()
    if opened is None:
        return None
    target = Path(target)
    return opened.inside(target) if folder else opened.holding(target)


@contextlib.contextmanager
def not_inputs() -> Iterator[None]:
    """Within the block the files read are not recorded as inputs: a command looking at one of its own outputs
    (is it finished already?) before it replaces it."""
    token = _registering.set(False)
    try:
        yield
    finally:
        _registering.reset(token)


def _stat(path: Path, what: str) -> os.stat_result:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except OSError as exc:
        raise InputError(path, f"cannot read it ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(path, f"is a folder, not {_a(what)}")
    if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode):
        raise InputError(path, f"is a device (a terminal, /dev/zero, a disk), not {_a(what)}: give a file, or pipe it "
                               "in")
    return st


def _size(n: int) -> str:
    return f"{n / MiB:g} MiB" if n >= MiB else f"{n} bytes"


def _read_bounded(path: Path, what: str, limit: int) -> bytes:
    """At most ``limit`` bytes of ``path``; one more is an :class:`InputError` (a file is refused by its size
    first, a pipe once it has given that much)."""
    too_large = f"is larger than the {_size(limit)} {_a(what)} may hold (read stopped there)"
    try:
        with open(path, "rb") as stream:
            st = os.fstat(stream.fileno())
            if stat.S_ISREG(st.st_mode) and st.st_size > limit:
                raise InputError(path, f"is {_size(st.st_size)}, larger than the {_size(limit)} {_a(what)} may hold")
            register_input(path, st)
            blocks, size = [], 0
            while size <= limit:
                block = stream.read(min(_BLOCK, limit + 1 - size))
                if not block:
                    break
                blocks.append(block)
                size += len(block)
    except IsADirectoryError:
        raise InputError(path, f"is a folder, not {_a(what)}") from None
    except OSError as exc:
        raise InputError(path, f"cannot read it ({exc.strerror or exc})") from None
    if size > limit:
        raise InputError(path, too_large)
    return b"".join(blocks)


def read_input(path: str | Path, what: str = "file", limit: int = DEFAULT_LIMIT) -> InputBytes:
    """Every byte of ``path`` (a file, a FIFO, ``/dev/stdin``; not a device), read once per :func:`reading_once`
    scope; more than ``limit`` bytes (what an input of this kind may hold) is an :class:`InputError`."""
    path = Path(path)
    st = _stat(path, what)
    seen = _read.get()
    key = (st.st_dev, st.st_ino)
    if seen is not None and key in seen:
        return seen[key]
    read = InputBytes(path, _read_bounded(path, what, limit))
    if seen is not None:
        seen[key] = read
    return read


def read_file(path: str | Path, what: str = "file", limit: int = DEFAULT_LIMIT) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` (what a file of this kind may hold), recorded as an
    input but not kept for a second read (a converter's images and scans: each is read once, and many)."""
    path = Path(path)
    require_regular_file(path, what)
    return _read_bounded(path, what, limit)


def input_lines(path: str | Path, what: str = "text file", longest: int = 1 * MiB,
                start: int = 1) -> Iterator[tuple[int, str]]:
    """``(line number, line)`` of the regular text file ``path``, streaming (a file of any length), each line at
    most ``longest`` characters: a longer one is an :class:`InputError` naming its line, never a line of
    unbounded memory. The file is recorded as an input."""
    path = Path(path)
    require_regular_file(path, what)
    try:
        with open(path, encoding="utf-8", errors="replace") as handle:
            register_input(path, os.fstat(handle.fileno()))
            number = start - 1
            while line := handle.readline(longest + 1):
                number += 1
                if len(line) > longest and not line.endswith("\n"):
                    raise InputError(path, f"line is longer than the {longest:,} characters a line of {_a(what)} may "
                                           "have", line=number)
                yield number, line
    except OSError as exc:
        raise InputError(path, f"cannot read it ({exc.strerror or exc})") from None


def read_input_text(path: str | Path, what: str = "text file", limit: int = DEFAULT_LIMIT) -> str:
    """:func:`read_input` decoded as UTF-8 (a byte-order mark, as spreadsheets write it, dropped)."""
    read = read_input(path, what, limit)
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
