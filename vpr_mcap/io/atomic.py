"""Atomic output: write beside the target, rename into place only when complete, leave nothing behind.

The temporary file is ``.<target name>.<host>-<pid>.<random>.partial``: on an error or an interrupt
(SIGINT, and SIGTERM/SIGHUP which the CLI turns into exceptions) it is removed; after a SIGKILL or a
power cut it stays, and the next write into that folder removes it once the process that made it is
gone (same host, pid no longer alive), so a concurrent run's live partial is never touched. Before the
rename the file is fsynced, and the folder after it, so a crash leaves the old target or the new one,
never an empty file. The rename of a new output never replaces a file that appeared meanwhile, folders
the write made are removed again when it fails, and a full disk is named by the output it hit
(:mod:`vpr_mcap.io.outputs`). A folder output (:func:`atomic_folder`) is built the same way and put in
place whole.
"""

from __future__ import annotations

import contextlib
import glob
import logging
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from vpr_mcap.io.outputs import (
    FULL_ERRNOS,
    check_output,
    commit,
    host,
    make_folders,
    may_replace,
    partial_prefix,
    remove_empty_folders,
)

__all__ = ["atomic_output", "atomic_path", "atomic_folder", "check_output", "remove_stale_partials"]

log = logging.getLogger(__name__)


def _umask_mode(folder: bool = False) -> int:
    """The mode a plain ``open()`` (``mkdir()``) would give a new file (folder); mkstemp makes 0600 files."""
    mask = os.umask(0)
    os.umask(mask)
    return (0o777 if folder else 0o666) & ~mask


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


_swept: set[Path] = set()


def remove_stale_partials(folder: str | Path) -> list[Path]:
    """Remove the partial files and folders in ``folder`` left by dead processes of this host (one warning each).

    A partial whose process is alive (a concurrent run) or that another host made is left alone.
    """
    pattern = re.compile(rf"^\..+\.{re.escape(host())}-(\d+)\.[^.]+\.partial")
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        m = pattern.match(entry.name)
        if m is None or int(m.group(1)) == os.getpid() or _pid_alive(int(m.group(1))):
            continue
        with contextlib.suppress(FileNotFoundError):  # a concurrent run removed it first
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
            removed.append(Path(entry.path))
            log.warning("removed %s, left by an interrupted run (pid %s)", entry.path, m.group(1))
    return removed


def _fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (where the platform lets a folder be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    with open(path, "rb") as handle:
        os.fsync(handle.fileno())


def _sweep(folder: Path) -> None:
    folder = folder.resolve()
    if folder not in _swept:  # once per folder and process: a cache folder holds thousands of entries
        _swept.add(folder)
        remove_stale_partials(folder)


def _remove_own_partials(target: Path) -> None:
    """Remove this process's partials of ``target``: what an interrupt inside the set-up could leave."""
    for p in target.parent.glob(f"{glob.escape(partial_prefix(target))}*.partial*"):
        if p.name.endswith(".partial.old"):  # what an earlier commit of this run replaced, kept to put back
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)


def _named(exc: OSError, target: Path) -> OSError:
    """A full disk (or quota, or file-size limit) named by the output it hit, not by its partial file."""
    if exc.errno in FULL_ERRNOS:
        return OSError(exc.errno, f"cannot be written: {os.strerror(exc.errno)}", str(target))
    return exc


@contextlib.contextmanager
def _writing(target: str | Path, replace: bool | None, make: Callable[[Path], Path], folder: bool = False):
    """The steps every atomic writer shares: check, make the folders, a partial beside the target, and at the
    end the rename, or on any failure the removal of the partial and of the folders this write made."""
    target = Path(target)
    check_output(target, folder=folder)
    existed = target.exists() or target.is_symlink()
    if replace is None:  # a command: only with --overwrite (never a file that appeared after its checks); else as found
        allowed = may_replace(target)
        replace = existed if allowed is None else allowed
    made: list[Path] = []
    try:
        made = make_folders(target.parent)
        _sweep(target.parent)
        tmp = make(target)
        yield tmp
        if not folder:
            _fsync_file(tmp)
        os.chmod(tmp, _umask_mode(folder))
        commit(tmp, target, replace)
        _fsync_folder(target.parent)
    except BaseException as exc:  # an error or an interrupt, even one inside the set-up: leave nothing
        _remove_own_partials(target)
        remove_empty_folders(made)
        if isinstance(exc, OSError) and _named(exc, target) is not exc:
            raise _named(exc, target) from exc
        raise


def _partial_file(suffix: str) -> Callable[[Path], Path]:
    def make(target: Path) -> Path:
        fd, name = tempfile.mkstemp(prefix=partial_prefix(target), suffix=f".partial{suffix}", dir=target.parent)
        os.close(fd)
        return Path(name)

    return make


@contextlib.contextmanager
def atomic_output(target: str | Path, mode: str = "wb", replace: bool | None = None) -> Iterator[tuple[Path, IO[Any]]]:
    """Yield ``(temp_path, open_file)`` for a temporary file next to ``target``.

    On normal exit the file is flushed, fsynced and renamed to ``target`` (then the folder fsynced); on
    any exception (including KeyboardInterrupt) it is deleted, so no half-written file is left at ``target``.
    ``replace`` (default: in a command, when it runs with --overwrite or wrote ``target`` itself; in library use,
    when ``target`` existed at the start) lets the rename replace a file at ``target``; otherwise a file that is
    there by then, whenever it appeared, is an error
    (:class:`~vpr_mcap.io.outputs.OutputAppeared`). Caches, whose entries are equal whoever writes them, pass True.
    """
    with _writing(target, replace, _partial_file("")) as tmp, open(tmp, mode) as handle:
        yield tmp, handle


@contextlib.contextmanager
def atomic_path(target: str | Path, suffix: str = "", replace: bool | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``target`` for libraries that open files themselves.

    When the block ends the file is fsynced and renamed to ``target`` (then the folder fsynced); on
    failure it is removed. ``replace`` as for :func:`atomic_output`.
    """
    with _writing(target, replace, _partial_file(suffix)) as tmp:
        yield tmp


def _partial_folder(target: Path) -> Path:
    return Path(tempfile.mkdtemp(prefix=partial_prefix(target), suffix=".partial", dir=target.parent))


@contextlib.contextmanager
def atomic_folder(target: str | Path, replace: bool | None = None) -> Iterator[Path]:
    """Yield a temporary folder next to ``target``, filled by the block and put in place whole when it ends
    (an old folder there swapped out in one step); on failure removed. ``replace`` as for :func:`atomic_output`."""
    with _writing(target, replace, _partial_folder, folder=True) as tmp:
        yield tmp
