"""What a file *is*, independent of its name: a content hash of an MCAP file, and a provenance record.

An MCAP file's summary section indexes every chunk (offset, size, time range, message counts) and each
chunk record carries the CRC32 of its uncompressed bytes, so hashing the summary plus every chunk's
CRC identifies the messages without reading them: two files with the same hash hold the same
chunks (up to CRC32 collisions), and any change to a message changes its chunk's CRC. Cost: one
seek and a 37-byte read per chunk. A file without a summary or chunk index, or with a chunk whose
CRC was not written (0), is hashed in full instead. This names the content a file declares; it does
not verify it (a damaged chunk keeps its stored CRC): checking CRCs is the reader's job.

Used for the provenance written into annotated files; a content-based drive identity (e.g. for the
frame cache) can use :func:`content_hash` as it is.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import struct
from collections.abc import Mapping
from pathlib import Path

from vpr_mcap.errors import InputError

__all__ = ["content_hash", "file_sha256", "file_record", "provenance_record"]

_MAGIC = b"\x89MCAP0\r\n"
_FOOTER = struct.Struct("<BQQQI")  # opcode 0x02, record length (20), summary_start, summary_offset_start, crc
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode 0x06, length, message_start, message_end, uncompressed size, crc
_OP_FOOTER, _OP_CHUNK = 0x02, 0x06


def file_sha256(path: str | Path) -> str:
    """``sha256:<hex>`` of the whole file, streamed in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return f"sha256:{digest.hexdigest()}"


def content_hash(path: str | Path) -> str:
    """``mcap-summary-crc:<hex>`` (summary section + chunk CRCs), else ``sha256:<hex>`` of the whole file."""
    from mcap.reader import make_reader

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    size = path.stat().st_size
    with open(path, "rb") as stream:
        if size < len(_MAGIC) * 2 + _FOOTER.size:
            return file_sha256(path)
        stream.seek(size - len(_MAGIC) - _FOOTER.size)
        footer = stream.read(_FOOTER.size + len(_MAGIC))
        opcode, _length, summary_start, _offsets, _crc = _FOOTER.unpack(footer[:_FOOTER.size])
        if footer[_FOOTER.size:] != _MAGIC or opcode != _OP_FOOTER or not 0 < summary_start < size:
            return file_sha256(path)
        digest = hashlib.sha256(b"vpr-mcap content/1\0")
        stream.seek(summary_start)
        digest.update(stream.read(size - len(_MAGIC) - _FOOTER.size - summary_start))
        stream.seek(0)
        try:
            summary = make_reader(stream).get_summary()
        except Exception:  # noqa: BLE001 - any unreadable summary: fall back to hashing every byte
            summary = None
        if summary is None or not summary.chunk_indexes:  # unchunked messages: no CRC stands for them
            return file_sha256(path)
        for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            stream.seek(index.chunk_start_offset)
            head = stream.read(_CHUNK_HEAD.size)
            if len(head) < _CHUNK_HEAD.size:
                return file_sha256(path)
            opcode, _length, _start, _end, _usize, crc = _CHUNK_HEAD.unpack(head)
            if opcode != _OP_CHUNK or crc == 0:
                return file_sha256(path)
            digest.update(struct.pack("<QI", index.chunk_start_offset, crc))
    return f"mcap-summary-crc:{digest.hexdigest()}"


def file_record(path: str | Path, mcap: bool = True) -> dict[str, str]:
    """``{name, size_bytes, content_hash}`` of one input (an MCAP's content hash, else the file's sha256)."""
    path = Path(path)
    return {"name": path.name, "size_bytes": str(path.stat().st_size),
            "content_hash": content_hash(path) if mcap else file_sha256(path)}


def provenance_record(inputs: Mapping[str, tuple[Path | None, bool]], tool_version: str) -> dict[str, str]:
    """Flat metadata: tool, version, UTC creation time and ``<role>.name/.size_bytes/.content_hash`` per input.

    ``inputs`` maps a role (``query``, ``pairs_file``, ...) to ``(path or None, is_mcap)``; None is left out.
    """
    record = {"tool": "vpr-mcap", "tool_version": tool_version,
              "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    for role, (path, is_mcap) in inputs.items():
        if path is not None:
            record.update({f"{role}.{key}": value for key, value in file_record(path, is_mcap).items()})
    return record
