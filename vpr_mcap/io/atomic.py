"""Atomic output: write beside the target, rename into place only when complete, leave nothing behind.

The temporary file is ``.<target name>.<host>-<pid>.<random>.partial``: on an error or an interrupt
(SIGINT, and SIGTERM/SIGHUP which the CLI turns into exceptions) it is removed; after a SIGKILL or a
power cut it stays, and the next write into that folder removes it once the process that made it is
gone (same host, pid no longer alive), so a concurrent run's live partial is never touched. Before the
rename the file is fsynced, and the folder after it, so a crash leaves the old target or the new one,
never an empty file.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import glob
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

from vpr_mcap.errors import InputError

log = logging.getLogger(__name__)


def _umask_mode() -> int:
    """The mode a plain ``open()`` would give a new file (mkstemp makes 0600 files)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9]", "_", socket.gethostname()) or "host"


def _partial_prefix(target: Path, pid: int | None = None) -> str:
    return f".{target.name}.{_host()}-{os.getpid() if pid is None else pid}."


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
    """Remove the partial files in ``folder`` left by dead processes of this host (one warning each).

    A partial whose process is alive (a concurrent run) or that another host made is left alone.
    """
    pattern = re.compile(rf"^\..+\.{re.escape(_host())}-(\d+)\.[^.]+\.partial")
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
                continue
            os.unlink(entry.path)
            removed.append(Path(entry.path))
            log.warning("removed %s, left by an interrupted run (pid %s)", entry.path, m.group(1))
    return removed


def check_output(target: str | Path, overwrite: bool = True, folder: bool = False) -> Path:
    """Refuse an output path that cannot be written before any work: an existing folder where a file is
    wanted (or a file where a folder is), a path under a file, an existing output without ``overwrite``."""
    target = Path(target)
    for parent in target.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(target, f"cannot be created: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise InputError(target, f"cannot be created: no permission to write in {parent}")
            break
    if target.exists() or target.is_symlink():
        if folder and not target.is_dir():
            raise InputError(target, "is a file; the output is a folder")
        if not folder and target.is_dir():
            raise InputError(target, "is a folder; give the output file's name")
        if folder and target.is_dir() and not any(target.iterdir()):
            return target  # an empty folder is no output to lose
        if not overwrite:
            raise InputError(target, "already exists (pass --overwrite to replace it)")
    return target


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


def _temporary(target: Path, suffix: str) -> tuple[int, Path]:
    target.parent.mkdir(parents=True, exist_ok=True)
    folder = target.parent.resolve()
    if folder not in _swept:  # once per folder and process: a cache folder holds thousands of entries
        _swept.add(folder)
        remove_stale_partials(folder)
    fd, name = tempfile.mkstemp(prefix=_partial_prefix(target), suffix=f".partial{suffix}", dir=target.parent)
    return fd, Path(name)


def _remove_own_partials(target: Path) -> None:
    """Remove this process's partials of ``target``: what an interrupt inside the set-up could leave."""
    for p in target.parent.glob(f"{glob.escape(_partial_prefix(target))}*.partial*"):
        p.unlink(missing_ok=True)


def _commit(tmp: Path, target: Path) -> None:
    os.chmod(tmp, _umask_mode())
    os.replace(tmp, target)
    _fsync_folder(target.parent)


@contextlib.contextmanager
def atomic_output(target: str | Path, mode: str = "wb") -> Iterator[tuple[Path, object]]:
    """Yield ``(temp_path, open_file)`` for a temporary file next to ``target``.

    On normal exit the file is flushed, fsynced and renamed to ``target`` (then the folder fsynced); on
    any exception (including KeyboardInterrupt) it is deleted, so no half-written file is left at ``target``.
    """
    target = Path(target)
    check_output(target)
    try:
        fd, tmp = _temporary(target, "")
        with os.fdopen(fd, mode) as handle:
            yield tmp, handle
            handle.flush()
            os.fsync(handle.fileno())
        _commit(tmp, target)
    except BaseException:  # an error or an interrupt, even one inside the set-up: remove this run's partial
        _remove_own_partials(target)
        raise


@contextlib.contextmanager
def atomic_path(target: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path next to ``target`` for libraries that open files themselves.

    When the block ends the file is fsynced and renamed to ``target`` (then the folder fsynced); on
    failure it is removed.
    """
    target = Path(target)
    check_output(target)
    try:
        fd, tmp = _temporary(target, suffix)
        os.close(fd)
        yield tmp
        _fsync_file(tmp)
        _commit(tmp, target)
    except BaseException:  # an error or an interrupt, even one inside the set-up: remove this run's partial
        _remove_own_partials(target)
        raise
