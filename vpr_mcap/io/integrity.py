"""Is an MCAP file whole? Check its layout and CRCs before anything is read, and say where it is damaged.

An MCAP file written by ``vpr-mcap`` carries three kinds of CRC32: one over the data section (every
record before the summary), one over the summary section and footer, and one per chunk over its
uncompressed records. :func:`check_file` verifies the first two in one sequential read (no chunk is
decompressed), so a flipped bit anywhere in the file is found before a command writes anything; the
chunk CRCs are verified as chunks are read (:mod:`vpr_mcap.io.reader`), which also covers files from
other writers that leave the data-section CRC out. A damaged file becomes one
:class:`~vpr_mcap.errors.InputError` naming the byte offset and, for a chunk, its log-time range.

The result is memoised per file version (device, inode, size, mtime), so the many opens of one drive
in a run cost one check. :func:`verification` turns the CRC checks off (``--no-verify``); the layout
checks always run.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import logging
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from vpr_mcap.errors import InputError
from vpr_mcap.io.inputs import register_input, require_regular_file
from vpr_mcap.timing import Timer

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
FOOTER_SIZE = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc
DATA_END_SIZE = 1 + 8 + 4  # opcode, length, data_section_crc
OP_FOOTER, OP_CHUNK, OP_DATA_END = 0x02, 0x06, 0x0F
_KNOWN_OPCODES = {0x01: "header", 0x02: "footer", 0x03: "schema", 0x04: "channel", 0x05: "message", 0x06: "chunk",
                  0x07: "message index", 0x08: "chunk index", 0x09: "attachment", 0x0A: "attachment index",
                  0x0B: "statistics", 0x0C: "metadata", 0x0D: "metadata index", 0x0E: "summary offset",
                  0x0F: "data end"}
_READ_BLOCK = 8 << 20

_verify: contextvars.ContextVar[bool] = contextvars.ContextVar("vpr_mcap_verify", default=True)


@contextlib.contextmanager
def verification(enabled: bool) -> Iterator[None]:
    """Within the block, CRC checks are on (the default) or off; layout checks always run."""
    token = _verify.set(enabled)
    try:
        yield
    finally:
        _verify.reset(token)


def verifying() -> bool:
    """Whether CRCs are checked in the current context."""
    return _verify.get()


@dataclass(frozen=True)
class FileCheck:
    """What the check of one file found: its layout, whether the CRCs were verified, its content id."""

    path: Path
    size: int
    summary_start: int  # 0: no summary section
    data_end: int  # offset of the DataEnd record: the data section is [0, data_end)
    data_crc: int  # stored data-section CRC (0: the writer left it out)
    verified: bool  # the data-section CRC was checked (False when turned off or the file has none)
    content_id: str  # sha256 of the summary section and the data-section CRC: names the content, not the path


_checked: dict[tuple, FileCheck] = {}


def check_file(path: str | Path) -> FileCheck:
    """Verify ``path``'s layout (magic, footer, data end) and, unless turned off, its data and summary CRCs.

    Raises :class:`InputError` naming the damaged byte range; memoised per file version.
    """
    path = Path(path)
    require_regular_file(path, "MCAP file")  # a pipe cannot be sought: refused with a clear message
    st = path.stat()
    register_input(path, st)  # every MCAP open comes here first: no output of the run may replace it
    verify = verifying()
    key = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, verify)
    found = _checked.get(key) or (_checked.get(key[:-1] + (True,)) if not verify else None)
    if found is not None:
        return found
    with Timer() as timer, open(path, "rb") as f:
        result = _check(path, f, st.st_size, verify)
    log.info("%s: %s in %.2f s (%d bytes)", path, "CRCs verified" if result.verified else "layout checked",
             timer.seconds, st.st_size)
    _checked[key] = result
    return result


def _check(path: Path, f, size: int, verify: bool) -> FileCheck:
    if size < len(MAGIC) or _read_at(f, 0, len(MAGIC)) != MAGIC:
        raise InputError(path, "not an MCAP file (no MCAP magic at byte 0)")
    tail = size - len(MAGIC) - FOOTER_SIZE
    if size < 2 * len(MAGIC) + FOOTER_SIZE or _read_at(f, size - len(MAGIC), len(MAGIC)) != MAGIC:
        raise InputError(path, truncation(f, size))
    opcode, length, summary_start, summary_offset_start, summary_crc = struct.unpack(
        "<BQQQI", _read_at(f, tail, FOOTER_SIZE))
    if opcode != OP_FOOTER or length != FOOTER_SIZE - 9:
        raise InputError(path, f"damaged at byte {tail}: no MCAP footer there ({truncation(f, size)})")
    if summary_start:
        if not len(MAGIC) + DATA_END_SIZE <= summary_start <= tail:
            raise InputError(path, f"damaged footer at byte {tail}: summary offset {summary_start} lies outside "
                                   "the file")
        if verify and summary_crc:
            crc = _crc_range(f, summary_start, tail)
            crc = zlib.crc32(struct.pack("<BQQQ", opcode, length, summary_start, summary_offset_start), crc)
            if crc != summary_crc:
                raise InputError(path, f"summary section damaged (bytes {summary_start}..{size}): CRC mismatch")
        data_end = summary_start - DATA_END_SIZE
    else:
        data_end = tail - DATA_END_SIZE
    d_op, d_len, data_crc = struct.unpack("<BQI", _read_at(f, data_end, DATA_END_SIZE))
    if d_op != OP_DATA_END or d_len != 4:
        raise InputError(path, f"damaged at byte {data_end}: no data-end record where the footer says "
                               f"({truncation(f, size)})")
    summary = _read_at(f, summary_start, tail - summary_start) if summary_start else b""
    verified = verify and bool(data_crc)
    computed = _crc_range(f, 0, data_end) if verified or not data_crc else data_crc
    if verified and computed != data_crc:
        raise InputError(path, damage_outside_summary(path, f))
    content = hashlib.sha256(summary + struct.pack("<IQ", computed, data_end)).hexdigest()
    return FileCheck(path, size, summary_start, data_end, data_crc, verified, content)


def _read_at(f, offset: int, n: int) -> bytes:
    f.seek(offset)
    return f.read(n)


def _crc_range(f, start: int, end: int) -> int:
    """CRC32 of bytes [start, end) of an open file, read in blocks."""
    f.seek(start)
    crc, left = 0, end - start
    while left > 0:
        block = f.read(min(_READ_BLOCK, left))
        if not block:
            break
        crc = zlib.crc32(block, crc)
        left -= len(block)
    return crc


def truncation(f, size: int) -> str:
    """Walk the records from the start: where the file stops being a sequence of whole records."""
    pos = len(MAGIC)
    while pos < size:
        head = _read_at(f, pos, 9)
        if len(head) < 9:
            break
        opcode, length = struct.unpack("<BQ", head)
        if opcode not in _KNOWN_OPCODES and opcode < 0x80:
            return f"damaged at byte {pos} of {size}: no MCAP record starts there"
        end = pos + 9 + length
        if end > size:
            name = _KNOWN_OPCODES.get(opcode, f"opcode {opcode:#x}")
            return f"truncated or damaged at byte {pos} of {size}: a {name} record of {length} bytes runs past the end"
        if opcode == OP_FOOTER:
            return f"damaged at byte {end} of {size}: bytes after the footer"
        pos = end
    return f"truncated or damaged at byte {pos} of {size}: the file ends without a footer (was writing interrupted?)"


def chunk_label(index: int, count: int, offset: int, start_ns: int, end_ns: int, first_ns: int | None) -> str:
    """``chunk 3 of 12 at byte 1048576 (log time ...)``: how errors name a chunk."""
    rel = f", +{(start_ns - first_ns) / 1e9:.2f}..+{(end_ns - first_ns) / 1e9:.2f} s" if first_ns is not None else ""
    return f"chunk {index + 1} of {count} at byte {offset} (log time {start_ns}..{end_ns} ns{rel})"


def damage_outside_summary(path: Path, f) -> str:
    """The data-section CRC failed: find the first damaged chunk, else blame the records between chunks."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk
    from mcap.stream_reader import get_chunk_data_stream

    try:
        f.seek(0)
        summary = make_reader(f).get_summary()
    except Exception:  # its CRC passed, so this is a bug; the message below still holds
        summary = None
    indexes = summary.chunk_indexes if summary else []
    first = summary.statistics.message_start_time if summary and summary.statistics else None
    for i, ci in enumerate(indexes):
        where = chunk_label(i, len(indexes), ci.chunk_start_offset, ci.message_start_time, ci.message_end_time, first)
        try:
            f.seek(ci.chunk_start_offset)
            opcode, length = struct.unpack("<BQ", f.read(9))
            if opcode != OP_CHUNK or length + 9 != ci.chunk_length:
                return f"{where} is damaged: its record header does not match the index"
            get_chunk_data_stream(Chunk.read(ReadDataStream(f)), validate_crc=True)
        except Exception as exc:  # any failure to decode this chunk is its damage
            return f"{where} is damaged: {describe_damage(exc)}"
    return ("damaged between the chunks (a message index or metadata record): the data-section CRC does not "
            f"match, all {len(indexes)} chunks are intact")


def describe_damage(exc: BaseException) -> str:
    """A few words for what a decoder said about damaged bytes."""
    name = type(exc).__name__
    if name == "CRCValidationError":
        return "CRC mismatch"
    if name == "ZstdError":
        return f"zstd cannot decompress it ({exc})"
    return f"{name}: {exc}" if str(exc) else name
