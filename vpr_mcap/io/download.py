"""Files from the web into the user cache, kept only when their SHA-256 is the one expected.

A download is streamed into a temporary file beside the target and renamed into place after the
checksum matched (:func:`~vpr_mcap.io.atomic.atomic_output`), so a wrong, truncated or interrupted
download never leaves a file where the next run would trust it.
"""

from __future__ import annotations

import hashlib
import urllib.error
import urllib.request
from pathlib import Path

from vpr_mcap.environment import environment
from vpr_mcap.errors import InputError, OfflineError
from vpr_mcap.io.atomic import atomic_output

TIMEOUT_S = 30.0
_BLOCK = 1 << 16


def user_cache_dir(*parts: str) -> Path:
    """``$XDG_CACHE_HOME/vpr-mcap/<parts>`` (default ``~/.cache/vpr-mcap/<parts>``)."""
    base = environment().XDG_CACHE_HOME or Path.home() / ".cache"
    return Path(base, "vpr-mcap", *parts)


def sha256_of(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(_BLOCK), b""):
            digest.update(block)
    return digest.hexdigest()


def is_verified(path: str | Path, sha256: str) -> bool:
    """True when ``path`` is a file whose SHA-256 is ``sha256``."""
    return Path(path).is_file() and sha256_of(path) == sha256


def download_verified(url: str, target: str | Path, sha256: str, timeout_s: float = TIMEOUT_S) -> Path:
    """Download ``url`` to ``target`` if its SHA-256 is ``sha256``; else nothing is written.

    No connection, an HTTP error or a timeout is an :class:`OfflineError`; other bytes than the expected
    ones are an :class:`InputError` naming the URL and both checksums.
    """
    target = Path(target)
    digest = hashlib.sha256()
    try:
        # replace=True: verified bytes are the same whoever downloads them first
        with urllib.request.urlopen(url, timeout=timeout_s) as response, \
                atomic_output(target, replace=True) as (_, handle):
            for block in iter(lambda: response.read(_BLOCK), b""):
                digest.update(block)
                handle.write(block)
            if digest.hexdigest() != sha256:
                raise InputError(url, f"sha256 {digest.hexdigest()} is not the expected {sha256}; "
                                      f"not saved (a changed or corrupted source)")
    except urllib.error.HTTPError as exc:
        raise OfflineError(f"cannot download {url}: HTTP {exc.code} {exc.reason}") from None
    except (OSError, TimeoutError) as exc:  # URLError (no route, refused, DNS), socket timeouts
        reason = getattr(exc, "reason", exc)
        raise OfflineError(f"cannot download {url} ({type(exc).__name__}: {reason})") from None
    return target
