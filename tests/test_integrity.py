"""Damaged MCAP files are refused with one line naming where, never read as wrong data (issue 9: 1, 2, 8, 15)."""

from __future__ import annotations

import json
import shutil
import struct

import numpy as np
import pytest
from mcap.reader import make_reader

from vpr_mcap.annotate.frames import open_drive
from vpr_mcap.cli import main
from vpr_mcap.contract import METADATA_SOURCE
from vpr_mcap.errors import InputError
from vpr_mcap.io import codecs
from vpr_mcap.io.info import describe
from vpr_mcap.io.integrity import DATA_END_SIZE, check_file, verification
from vpr_mcap.io.reader import iter_messages, iter_raw_messages
from vpr_mcap.io.writer import McapWriter

N_CLOUDS = 60


def write_clouds(path, seed: int = 0, traversal: str = "t1", chunk_size: int = 20_000):
    """Point clouds (random, so zstd leaves them almost uncompressed) over several small chunks."""
    rng = np.random.default_rng(seed)
    with McapWriter(path, chunk_size=chunk_size) as w:
        w.add_metadata(METADATA_SOURCE, {"traversal": traversal})
        for i in range(N_CLOUDS):
            pts = rng.normal(size=(100, 3)) * 10
            w.write("/lms_front/points", codecs.pointcloud_from_array(pts, ["x", "y", "z"], i, "lms"),
                    10**9 + i * 10**8)
    return path


def layout(path):
    """(summary, [(chunk index, offset of its compressed data, its length)]) read with the mcap library."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        chunks = []
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 9 + 8 + 8 + 8 + 4)
            (n,) = struct.unpack("<I", f.read(4))
            f.read(n)
            (length,) = struct.unpack("<Q", f.read(8))
            chunks.append((ci, f.tell(), length))
    return summary, chunks


def flip(src, dst, offset: int, mask: int = 0x04):
    data = bytearray(src.read_bytes())
    data[offset] ^= mask
    dst.write_bytes(bytes(data))
    return dst


def without_data_crc(src, dst):
    """The same file with its data-section CRC set to 0 ('not available'), as many other writers leave it."""
    data = bytearray(src.read_bytes())
    with open(src, "rb") as f:
        start = make_reader(f).get_summary() and struct.unpack("<Q", data[-8 - 29 + 9:-8 - 29 + 17])[0]
    at = start - DATA_END_SIZE + 9
    data[at:at + 4] = b"\0\0\0\0"
    dst.write_bytes(bytes(data))
    return dst


@pytest.fixture
def clouds(tmp_path):
    path = write_clouds(tmp_path / "clouds.mcap")
    summary, chunks = layout(path)
    assert len(chunks) >= 3
    return path, summary, chunks


def test_clean_file_passes_and_reads_every_message(clouds):
    path, summary, _ = clouds
    check = check_file(path)
    assert check.verified and check.data_crc != 0
    assert len(list(iter_messages(path))) == N_CLOUDS


def test_a_flip_in_a_chunk_is_refused_before_reading_naming_the_chunk(clouds, tmp_path):
    path, _, chunks = clouds
    ci, data_at, length = chunks[1]
    bad = flip(path, tmp_path / "bad.mcap", data_at + length // 2)
    with pytest.raises(InputError) as err:
        next(iter_messages(bad))
    msg = str(err.value)
    assert f"chunk 2 of {len(chunks)} at byte {ci.chunk_start_offset}" in msg
    assert f"log time {ci.message_start_time}..{ci.message_end_time} ns" in msg and "CRC mismatch" in msg


def test_without_verification_the_same_flip_reads_as_wrong_data(clouds, tmp_path):
    path, _, chunks = clouds
    ci, data_at, length = chunks[1]
    bad = flip(path, tmp_path / "bad.mcap", data_at + length // 2)
    with verification(False):
        got = [r.data for r in iter_raw_messages(bad)]
    want = [r.data for r in iter_raw_messages(path)]
    # silently wrong: why we verify
    assert len(got) == len(want) and sum(a != b for a, b in zip(got, want, strict=True)) == 1


def test_chunk_crc_catches_a_flip_in_a_file_without_data_crc(clouds, tmp_path):
    path, _, chunks = clouds
    plain = without_data_crc(path, tmp_path / "plain.mcap")
    assert not check_file(plain).verified and len(list(iter_messages(plain))) == N_CLOUDS
    ci, data_at, length = chunks[2]
    bad = flip(plain, tmp_path / "bad.mcap", data_at + length // 2)
    with pytest.raises(InputError, match=f"chunk 3 of {len(chunks)} at byte {ci.chunk_start_offset} .* CRC mismatch"):
        list(iter_messages(bad))


def test_broken_zstd_frame_is_named(clouds, tmp_path):
    path, _, chunks = clouds
    ci, data_at, _ = chunks[0]
    bad = flip(without_data_crc(path, tmp_path / "plain.mcap"), tmp_path / "bad.mcap", data_at + 1, 0xFF)
    with pytest.raises(InputError, match=f"chunk 1 of {len(chunks)} at byte {ci.chunk_start_offset} .* zstd"):
        list(iter_messages(bad))
    with pytest.raises(InputError, match="chunk 1 of .* zstd"):  # with the data CRC, found before reading
        check_file(flip(path, tmp_path / "bad2.mcap", data_at + 1, 0xFF))


def test_summary_flip_is_refused(clouds, tmp_path):
    path, _, _ = clouds
    start = struct.unpack("<Q", path.read_bytes()[-8 - 29 + 9:-8 - 29 + 17])[0]
    bad = flip(path, tmp_path / "bad.mcap", start + 40)
    with pytest.raises(InputError, match="summary section damaged"):
        describe(bad)


@pytest.mark.parametrize("keep", [0.2, 0.5, 0.9, 0.999])
def test_truncated_file_names_the_byte_where_it_stops(clouds, tmp_path, keep):
    path, _, _ = clouds
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * keep)])
    pos = 8  # the record the cut falls in: walk the intact file's records
    while True:
        opcode, length = struct.unpack("<BQ", data[pos:pos + 9])
        if pos + 9 + length > int(len(data) * keep):
            break
        pos += 9 + length
    with pytest.raises(InputError, match=f"truncated or damaged at byte {pos} of {int(len(data) * keep)}"):
        check_file(cut)


def test_damaged_message_index_is_named_by_info(clouds, tmp_path, capsys):
    path, summary, _ = clouds
    offset = next(iter(summary.chunk_indexes[1].message_index_offsets.values()))
    bad = flip(path, tmp_path / "bad.mcap", offset + 9 + 2, 0x01)  # the records' byte length
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "between the chunks" in err[0]
    with verification(False), pytest.raises(InputError, match=f"message index at byte {offset} of chunk 2"):
        describe(bad)  # without CRCs the record's own checks still refuse it
    times = flip(path, tmp_path / "times.mcap", offset + 9 + 6 + 7, 0x40)  # a log time's top byte
    with verification(False), pytest.raises(InputError, match="entries outside the chunk"):
        describe(times)


def test_info_json_of_a_clean_file(clouds, capsys):
    path, _, chunks = clouds
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["chunks"] == len(chunks) and info["messages"] == N_CLOUDS
    (ch,) = info["channels"]
    assert ch["rate_hz"] == pytest.approx(10.0)


def test_drive_identity_is_its_content_not_its_traversal_name(tmp_path):
    a = write_clouds(tmp_path / "a.mcap", seed=0, traversal="same-name")
    b = write_clouds(tmp_path / "b.mcap", seed=1, traversal="same-name")
    (tmp_path / "moved").mkdir()
    a_copy = shutil.copy(a, tmp_path / "moved" / "renamed.mcap")
    ida, idb, idc = (open_drive(p).drive_id for p in (a, b, a_copy))
    assert ida.startswith("same-name-") and idb.startswith("same-name-")
    assert ida != idb  # same traversal name, other content: never one cache
    assert ida == idc  # a copy elsewhere keeps its cache entries
