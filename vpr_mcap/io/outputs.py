"""What a command may write, checked before any work, and what it wrote, undone when it fails.

* :func:`check_output`: the output can be written (its folder exists or can be made, no file in the way, a
  name the file system and the partial file beside it can hold, UTF-8 text), it is not an existing output
  unless ``overwrite``, it is never an input (:func:`overlap`): not the same file (after symlinks and ``..``,
  or by device and inode: a hard link), not inside an input folder, and, for a folder output, holding no
  input; and what is there is a regular file (:func:`not_replaceable`): ``--overwrite`` never replaces a
  FIFO, a device, a socket or a symbolic link (``/dev/stdout``, ``/dev/null``), nor takes ``-`` for stdout.
* :func:`commit`: the final step of every output. It refuses to put a file in place of any input the run
  opened (:func:`vpr_mcap.io.inputs.register_input`: whatever folder links led there), or of what is not a
  regular file, checked right before the step; a new output goes in with ``renameat2(RENAME_NOREPLACE)``
  (else a hard link and an unlink), which never replaces a file that appeared meanwhile, so two runs onto
  one new path cannot silently replace each other's result. A command replaces only with ``--overwrite``
  (or a file it wrote itself), never because something appeared at the output after its start.
* :func:`command_outputs`: one command's run: the outputs it declared (each held by a lock beside it, so a
  second run onto the same output is refused at once, or with --overwrite waits for the first), the folders
  it made, the files it put in place and the ones it replaced. When the command fails (an error or an
  interrupt) the files it added under its declared outputs are removed, the ones it replaced are put back,
  and the folders it made are removed when empty; nothing of a concurrent run's is touched.
"""

from __future__ import annotations

import contextlib
import contextvars
import ctypes
import errno
import logging
import os
import re
import secrets
import signal
import socket
import stat
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from vpr_mcap.errors import InputError
from vpr_mcap.io.inputs import opened_input

log = logging.getLogger(__name__)

# errors that mean the disk (or a quota or a file-size limit) is full: named by the output they hit
FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})


# ---------------------------------------------------------------- outputs versus inputs


def _identity(path: Path) -> tuple[int, int] | None:
    """(device, inode) of what ``path`` names (links followed), None when it does not exist."""
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino


def _is_dir(path: Path) -> bool:
    try:
        return path.is_dir()
    except OSError:
        return False


def _ancestors(path: Path) -> Iterator[Path]:
    """``path``'s existing folders from the nearest up (links followed by stat, so a link to a folder counts)."""
    for parent in path.parents:
        if _identity(parent) is not None:
            yield parent


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` lies inside ``folder`` (by resolved name, or an existing ancestor being that folder)."""
    resolved, root = path.resolve(), folder.resolve()
    if root in resolved.parents:
        return True
    folder_id = _identity(folder)
    return folder_id is not None and any(_identity(a) == folder_id for a in _ancestors(path))


def overlap(target: str | Path, inputs: Iterable[str | Path | None], folder: bool = False) -> str | None:
    """Why writing ``target`` (a file, or a folder if ``folder``) could destroy one of ``inputs``, or None.

    An input is a file or a folder; None entries are skipped. The answer is a phrase to put after the
    output's name: ``would overwrite the input X.mcap``.
    """
    target = Path(target)
    target_id = _identity(target)
    for given in inputs:
        if given is None or str(given) == "":
            continue
        src = Path(given)
        src_id = _identity(src)
        if target.resolve() == src.resolve():
            return f"would overwrite the input {src}"
        if target_id is not None and target_id == src_id:
            return f"would overwrite the input {src} (the same file: a link to it)"
        if src_id is not None and _is_dir(src) and _inside(target, src):
            return f"lies inside the input folder {src}"
        if folder and _inside(src, target):
            return f"is a folder that holds the input {src}"
    return None


def refuse_overlap(target: str | Path, inputs: Iterable[str | Path | None], folder: bool = False) -> None:
    """An :class:`InputError` naming ``target`` and the input it would destroy, if any (:func:`overlap`)."""
    reason = overlap(target, inputs, folder)
    if reason is not None:
        raise InputError(target, f"output {reason}")


_SPECIAL = ((stat.S_ISFIFO, "a pipe (FIFO)"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
            (stat.S_ISSOCK, "a socket"))
# what a partial file's name adds to its output's: ``.<name>.<host>-<pid>.<8 random>.partial<.suffix>`` (the
# suffix at most ``.parquet``), and what a lock's adds (``.<name>.lock``)
_PARTIAL_EXTRA = len(".." "-" "1234567" ".12345678" ".partial" ".parquet")


def not_replaceable(target: Path, folder: bool = False) -> str | None:
    """Why what is at ``target`` must never be replaced by an output (a file, or a ``folder``), or None: a FIFO, a
    device, a socket (``/dev/null``, a terminal), a symbolic link (``/dev/stdout``: replacing it would put a file
    where the link was, and the link may be the system's)."""
    try:
        st = os.lstat(target)
    except (OSError, ValueError):
        return None
    if stat.S_ISREG(st.st_mode) or (folder and stat.S_ISDIR(st.st_mode)):
        return None
    if stat.S_ISLNK(st.st_mode):
        return (f"is a symbolic link (to {os.readlink(target)}), not a regular file: an output never replaces a "
                "link; give the path of the file itself")
    kind = next((name for test, name in _SPECIAL if test(st.st_mode)), None)
    if kind is not None:
        return (f"is {kind}, not a regular file: an output is a new file put in place of the old, which would "
                "destroy it; --overwrite replaces regular files only")
    return None


def _name_problem(target: Path, partial: bool = True) -> str | None:
    """Why ``target``'s name cannot be an output's: not UTF-8 text (MCAP metadata and Parquet hold names as UTF-8),
    or too long for the ``partial`` file written beside it first, or None."""
    try:
        str(target).encode("utf-8")
    except UnicodeEncodeError:
        raw = os.fsencode(target)
        bad = next((b for b in raw if b >= 0x80), 0)
        return f"the name holds bytes that are not UTF-8 text (0x{bad:02x}): give it a name in UTF-8"
    try:
        name_max = os.pathconf(_existing_parent(target), "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    room = name_max - (_PARTIAL_EXTRA + len(host()) if partial else 0)
    length = len(os.fsencode(target.name))
    if length > room:
        return (f"the file name is {length} bytes long; here it may have at most {room} (the folder's file names "
                f"hold {name_max} bytes, and the partial file written beside it first adds to it)")
    return None


def _existing_parent(target: Path) -> Path:
    return next((p for p in Path(os.path.abspath(target)).parents if _is_dir(p)), Path("/"))


def check_output(target: str | Path, overwrite: bool = True, folder: bool = False,
                 inputs: Iterable[str | Path | None] = (), container: bool = False) -> Path:
    """Refuse an output path that cannot be written before any work: ``-`` (stdout), a name that is not UTF-8 or
    too long, an input (:func:`overlap`), what is not a regular file (:func:`not_replaceable`), an existing
    folder where a file is wanted (or a file where a folder is), a path under a file, an existing output
    without ``overwrite``. A ``container`` is a folder the command writes its outputs into (what is there stays)."""
    target = Path(target)
    if str(target) == "-":
        raise InputError(target, "standard output is no output here: a result is a file put in place whole when it "
                                 "is complete; give a file name (./- for a file called '-')")
    problem = _name_problem(target, partial=not container)
    if problem is not None:
        raise InputError(target, problem)
    refuse_overlap(target, inputs, folder or container)
    special = not_replaceable(target, folder or container)
    if special is not None and not ((folder or container) and _is_dir(target)):  # a link to a folder holds outputs
        raise InputError(target, special)
    for parent in target.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(target, f"cannot be created: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise InputError(target, f"cannot be created: no permission to write in {parent}")
            break
    if target.exists() or target.is_symlink():
        if (folder or container) and not target.is_dir():
            raise InputError(target, "is a file; the output is a folder")
        if not (folder or container) and target.is_dir():
            raise InputError(target, "is a folder; give the output file's name")
        if container or (folder and not any(target.iterdir())):
            return target  # an empty folder is no output to lose
        if not overwrite:
            raise InputError(target, "already exists (pass --overwrite to replace it)")
    return target


# ---------------------------------------------------------------- the final rename

_RENAME_NOREPLACE, _RENAME_EXCHANGE, _AT_FDCWD = 1, 2, -100
_libc: ctypes.CDLL | Literal[False] | None = None  # None: not looked up yet; False: no renameat2


def _renameat2(src: Path, dst: Path, flags: int) -> bool:
    """``renameat2(src, dst, flags)``; False where the system or the filesystem does not offer it."""
    global _libc
    if _libc is None:
        try:
            _libc = ctypes.CDLL(None, use_errno=True)
            _libc.renameat2  # noqa: B018 - glibc >= 2.28, Linux >= 3.15
        except (OSError, AttributeError):
            _libc = False
    if _libc is False:
        return False
    if _libc.renameat2(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(dst))


class OutputAppeared(InputError):
    """The output did not exist when the run started writing it and exists now: another run made it."""

    def __init__(self, target: Path) -> None:
        super().__init__(target, "appeared while this run was writing it (another run writing the same output?); "
                                 "this run's result was discarded (pass --overwrite to replace it)")


def rename_new(tmp: Path, target: Path) -> None:
    """Rename ``tmp`` to ``target`` unless something is there by then (:class:`OutputAppeared`)."""
    try:
        if _renameat2(tmp, target, _RENAME_NOREPLACE):
            return
        if tmp.is_dir():  # no hard links for folders: the check and the rename are two steps here
            if target.exists() or target.is_symlink():
                raise OutputAppeared(target)
            os.rename(tmp, target)
            return
        try:
            os.link(tmp, target)
        except OSError as exc:
            if exc.errno == errno.EEXIST:
                raise
            if target.exists() or target.is_symlink():  # a filesystem without hard links: two steps here too
                raise OutputAppeared(target) from None
            os.replace(tmp, target)
            return
        os.unlink(tmp)
    except FileExistsError:
        raise OutputAppeared(target) from None
    except OSError as exc:
        if exc.errno in (errno.EEXIST, errno.ENOTEMPTY):
            raise OutputAppeared(target) from None
        raise


def exchange(new: Path, old: Path) -> bool:
    """Swap two existing paths in one step (``RENAME_EXCHANGE``); False where the system cannot."""
    return _renameat2(new, old, _RENAME_EXCHANGE)


# ---------------------------------------------------------------- one command's outputs

def host() -> str:
    """This machine's name as it appears in partial-file names."""
    return re.sub(r"[^A-Za-z0-9]", "_", socket.gethostname()) or "host"


def partial_prefix(target: Path, pid: int | None = None) -> str:
    """``.<name>.<host>-<pid>.``: how this process's partial files of ``target`` begin."""
    return f".{target.name}.{host()}-{os.getpid() if pid is None else pid}."


@dataclass
class OutputRun:
    """What one command declared and did to the file system (see :func:`command_outputs`)."""

    overwrite: bool
    declared: list[Path] = field(default_factory=list)  # outputs whose new files are undone on failure
    containers: list[Path] = field(default_factory=list)  # folders outputs go into (their files stay)
    created: list[Path] = field(default_factory=list)  # folders this run made
    added: list[tuple[Path, tuple[int, int] | None]] = field(default_factory=list)  # new files put in place
    replaced: list[tuple[Path, Path]] = field(default_factory=list)  # (target, backup of what was there)
    locks: list[tuple[Path, int]] = field(default_factory=list)  # (lock file, its descriptor) held till the end
    kept: bool = False  # the command succeeded: what it wrote stays, whatever comes after
    holding: list[int] | None = None  # the signals that came while the outputs were settled (None: not settling)

    def under_declared(self, path: Path) -> bool:
        path = Path(os.path.abspath(path))
        return any(path == d or d in path.parents for d in self.declared)

    def undo(self) -> None:
        """Put back what was replaced and remove what was added under the declared outputs (the folders this run
        made go when its locks are released, :func:`command_outputs`)."""
        for target, backup in reversed(self.replaced):
            with contextlib.suppress(OSError):
                if _is_dir(backup) and not backup.is_symlink():  # a folder: swap back, drop the new one
                    if not exchange(backup, target):
                        aside = _backup_name(target)
                        os.rename(target, aside)
                        os.rename(backup, target)
                        backup = aside
                    _remove_tree(backup)
                else:
                    os.replace(backup, target)
                log.info("%s: put back as it was before this run", target)
        for path, ident in reversed(self.added):
            if self.under_declared(path) and _identity(path) == ident:  # still ours, not a later run's
                with contextlib.suppress(OSError):
                    if path.is_dir() and not path.is_symlink():
                        _remove_tree(path)
                    else:
                        path.unlink()

    def finish(self) -> None:
        """The command succeeded: drop the backups of what it replaced."""
        for _target, backup in self.replaced:
            with contextlib.suppress(OSError):
                _remove_tree(backup) if backup.is_dir() and not backup.is_symlink() else backup.unlink()


_run: contextvars.ContextVar[OutputRun | None] = contextvars.ContextVar("vpr_mcap_outputs", default=None)


@contextlib.contextmanager
def command_outputs(overwrite: bool) -> Iterator[OutputRun]:
    """Within the block a command runs: ``overwrite`` is its --overwrite, its outputs are declared with
    :func:`declare`, and if the block fails what it wrote is undone (module docstring).

    Once the block is done, the outputs are settled (kept or undone) and their locks released with signals held
    (:attr:`OutputRun.holding`): a signal then ends the run only after that, nothing half put back or left behind."""
    run = OutputRun(overwrite)
    token = _run.set(run)
    try:
        yield run
        run.holding = []  # no call between the resumed yield and here, so no signal handler runs in between
        run.kept = True
    except BaseException:
        run.holding = []
        run.undo()
        raise
    finally:
        if run.kept:
            run.finish()
        for lock, fd in run.locks:  # removed while held, so a waiting run sees it gone and takes a new one
            with contextlib.suppress(OSError):
                os.unlink(lock)
            os.close(fd)
        if not run.kept:
            remove_empty_folders(run.created)  # after the locks: a folder holding only its lock was made for it
        _run.reset(token)
        held, run.holding = run.holding, None
        if held and run.kept:  # the command finished: the signal that came meanwhile ends it now (a failed run is
            signal.raise_signal(held[0])  # ending anyway, with the error or the interrupt that failed it)


def current_run() -> OutputRun | None:
    """The command run in progress (None in library use)."""
    return _run.get()


def declare(target: str | Path, container: bool = False) -> None:
    """Record ``target`` as one of the running command's outputs (a ``container`` keeps its files on failure) and
    hold the lock beside it (:func:`_claim`) until the command ends."""
    run = _run.get()
    if run is None:
        return
    target = Path(os.path.abspath(target))
    (run.containers if container else run.declared).append(target)
    if not container:
        _claim(target, run)


def lock_path(target: Path) -> Path:
    """``.<name>.lock`` beside ``target``: held by the run writing it."""
    return target.parent / f".{target.name}.lock"


def _claim(target: Path, run: OutputRun) -> None:
    """An exclusive lock beside ``target`` for the whole command, so that two runs onto one output never interleave:
    without --overwrite a second run is refused at once; with it, it waits and then replaces the first's result."""
    import fcntl

    lock = lock_path(target)
    make_folders(target.parent)
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if not run.overwrite:
                os.close(fd)
                raise InputError(target, "is being written by another run (wait for it to finish, or pass "
                                         "--overwrite to replace its result when it is done)") from None
            log.warning("%s: another run is writing it; waiting for it to finish, then replacing its result", target)
            fcntl.flock(fd, fcntl.LOCK_EX)
        held = os.fstat(fd)
        if _identity(lock) == (held.st_dev, held.st_ino):  # still the lock file there
            run.locks.append((lock, fd))
            return
        os.close(fd)  # the run before removed it as it finished: take the one there now


def overwriting() -> bool:
    """Whether the running command may replace an output that appeared after it started (--overwrite)."""
    run = _run.get()
    return run is not None and run.overwrite


def may_replace(target: Path) -> bool | None:
    """Whether the running command may replace what is at ``target``: with --overwrite, or a file it put there
    itself; never a file that appeared after the command checked its outputs (None: no command runs)."""
    run = _run.get()
    if run is None:
        return None
    if run.overwrite:
        return True
    ident = _identity(target)
    absolute = Path(os.path.abspath(target))
    return ident is not None and any(path == absolute and added == ident for path, added in run.added)


def make_folders(folder: Path) -> list[Path]:
    """Create ``folder`` and its missing parents; return the ones this call made (outermost first), which the
    running command also records, so that a failure removes them again."""
    missing = []
    for candidate in (folder, *folder.parents):
        if _is_dir(candidate):
            break
        missing.append(candidate)
    made = []
    for candidate in reversed(missing):
        try:
            candidate.mkdir()
        except FileExistsError:
            if not _is_dir(candidate):
                raise
            continue  # a concurrent run made it: not ours to remove
        made.append(candidate)
    run = _run.get()
    if run is not None:
        run.created.extend(made)
    return made


def remove_empty_folders(folders: Iterable[Path]) -> None:
    """Remove each of ``folders`` that is empty, innermost first (one that holds anything stays)."""
    for folder in sorted(set(folders), key=lambda p: len(p.parts), reverse=True):
        with contextlib.suppress(OSError):
            folder.rmdir()


def _remove_tree(path: Path) -> None:
    import shutil

    shutil.rmtree(path, ignore_errors=True)


def _backup_name(target: Path) -> Path:
    return target.with_name(f"{partial_prefix(target)}{secrets.token_hex(4)}.partial.old")


def refuse_replacing(target: Path, folder: bool = False) -> None:
    """An :class:`InputError` when putting an output at ``target`` would destroy an input the run opened (the file
    itself by name or inode, or for a ``folder``, a file inside it) or something that is not a regular file."""
    given = opened_input(target, folder)
    if given is not None:
        same = "" if os.path.abspath(given) == os.path.abspath(target) else f" ({given}, reached another way)"
        where = f"holds the input {given}, which" if folder else f"is the input{same}, which"
        raise InputError(target, f"output {where} this run read: it was not replaced; write the output elsewhere")
    special = not_replaceable(target, folder)
    if special is not None:
        raise InputError(target, special)


def commit(tmp: Path, target: Path, replace: bool) -> None:
    """Put the finished ``tmp`` (a file or a folder) at ``target``: replacing what is there only if ``replace``,
    and recording it in the running command (what it replaced is kept aside until the command succeeds). Never
    in place of an input of the run, or of what is not a regular file (:func:`refuse_replacing`)."""
    run = _run.get()
    if run is not None and not (run.declared or run.containers):
        raise RuntimeError(f"bug: the command writes {target} without declaring its outputs first (Ui.output)")
    refuse_replacing(target, _is_dir(tmp))
    if not replace:
        rename_new(tmp, target)
        if run is not None:
            run.added.append((target, _identity(target)))
        return
    existed = target.exists() or target.is_symlink()
    keep_old = run is not None and existed and run.under_declared(target)
    if _is_dir(tmp):
        _commit_folder(tmp, target, existed, run if keep_old else None)
    elif keep_old and run is not None:
        backup = _backup_name(target)
        try:
            os.link(target, backup, follow_symlinks=False)
        except OSError:  # no hard links here: what is replaced cannot be put back
            backup = None
        os.replace(tmp, target)
        if backup is not None:
            run.replaced.append((target, backup))
    else:
        os.replace(tmp, target)
    if run is not None and not existed:
        run.added.append((target, _identity(target)))


def _commit_folder(tmp: Path, target: Path, existed: bool, run: OutputRun | None) -> None:
    """A finished folder into place: swapped with the old one in one step where the system can."""
    if not existed:
        rename_new(tmp, target)
        return
    if exchange(tmp, target):
        old = tmp  # after the swap, tmp names the old folder
    else:
        old = _backup_name(target)
        os.rename(target, old)
        os.rename(tmp, target)
    if run is not None:
        run.replaced.append((target, old))
    else:
        _remove_tree(old)
