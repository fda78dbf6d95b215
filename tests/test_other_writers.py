"""Issue 18 class 8: MCAP files from other writers. Chunks, chunk and message indexes, statistics, the repeated
schemas and channels, summary offsets, CRCs and the summary itself are all optional in MCAP; a file written
with any combination of the mcap Writer's options is described by ``info``, read message for message and
metadata for metadata, and annotated, exactly like the same drive written by vpr-mcap. Damaged ones are
still refused."""

from __future__ import annotations

import itertools
import json
import struct
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from tests.tiny_drives import drives, messages  # noqa: F401 (fixtures)
from vpr_mcap.cli import main
from vpr_mcap.contract import TOPIC_IMAGE as IMAGE
from vpr_mcap.io.index import topic_log_times
from vpr_mcap.io.info import describe
from vpr_mcap.io.integrity import check_file
from vpr_mcap.io.reader import iter_raw_messages, list_metadata, topic_message_counts


def rewrite(src: Path, target: Path, keep=None, order=None, **options) -> Path:
    """``src``'s messages (those ``keep`` selects, in ``order``) and metadata, written by the mcap library's
    Writer with ``options``."""
    raws = [r for r in iter_raw_messages(src) if keep is None or keep(r)]
    if order is not None:
        raws = order(raws)
    with open(target, "wb") as stream:
        writer = Writer(stream, **options)
        writer.start(profile="", library="another-writer 1.0")
        schemas, channels = {}, {}
        for r in raws:
            if r.topic not in channels:
                key = (r.schema.name, r.schema.encoding, r.schema.data)
                if key not in schemas:
                    schemas[key] = writer.register_schema(*key)
                channels[r.topic] = writer.register_channel(r.topic, r.message_encoding, schemas[key],
                                                            r.channel_metadata)
            writer.add_message(channels[r.topic], r.log_time_ns, r.data, r.publish_time_ns, r.sequence)
        for name, data in list_metadata(src).items():
            writer.add_metadata(name, data)
        writer.finish()
    return target


def summary_of(info) -> tuple:
    return ([(c.topic, c.schema, c.messages, c.start_ns, c.end_ns, round(c.rate_hz, 6)) for c in info.channels],
            info.messages, info.start_ns, info.end_ns, info.metadata)


def _combinations():
    flags = ("repeat_channels", "repeat_schemas", "use_statistics", "use_summary_offsets", "enable_crcs",
             "enable_data_crcs")
    indexes = {"none": IndexType.NONE, "chunk": IndexType.CHUNK, "message": IndexType.MESSAGE,
               "chunk+message": IndexType.CHUNK | IndexType.MESSAGE, "metadata": IndexType.METADATA,
               "all": IndexType.ALL}
    for chunked, compression, index in itertools.product((True, False), ("none", "zstd", "lz4"), indexes):
        if not chunked and (compression != "none" or "chunk" in index or "message" in index):
            continue  # no chunks: compression and chunk/message indexes do not apply
        if compression == "lz4" and index != "all":
            continue  # lz4 is read like zstd: once is enough
        for values in itertools.product((True, False), repeat=len(flags)):
            yield dict(use_chunking=chunked, compression=CompressionType[compression.upper()],
                       index_types=indexes[index], chunk_size=4096, **dict(zip(flags, values, strict=True)))


COMBINATIONS = list(_combinations())


@pytest.mark.slow
def test_every_writer_option_combination_is_read_like_the_original(drives, tmp_path):
    """All 64 flag settings x chunking, compression and index choices (1024 files): the layout check passes,
    info says what it says of the original, messages, metadata, counts and image times are the same."""
    start, images = first_ns(drives), topic_log_times(drives.a, IMAGE)[:2]  # 0.2 s of every topic and two images
    original = rewrite(drives.a, tmp_path / "original.mcap", chunk_size=4096,
                       keep=lambda r: (r.log_time_ns < start + 2 * 10**8
                                       or (r.topic == IMAGE and r.log_time_ns in images)))
    expected = (summary_of(describe(original)), messages(original), list_metadata(original),
                topic_message_counts(original), topic_log_times(original, IMAGE).tolist())
    assert len(expected[1]) > 20 and len(expected[4]) == 2 and expected[2]
    for i, options in enumerate(COMBINATIONS):
        path = rewrite(original, tmp_path / f"{i}.mcap", **options)
        check_file(path)
        got = (summary_of(describe(path)), messages(path), list_metadata(path), topic_message_counts(path),
               topic_log_times(path, IMAGE).tolist())
        assert got == expected, options
        path.unlink()
    assert len(COMBINATIONS) == 2 * 6 * 64 + 64 + 3 * 64


def first_ns(drives) -> int:
    return min(r.log_time_ns for r in iter_raw_messages(drives.a))


@pytest.mark.parametrize("layout", [
    dict(use_chunking=False),  # the example: all() over zero chunk indexes
    dict(use_chunking=False, repeat_channels=False, repeat_schemas=False, use_statistics=False,
         index_types=IndexType.NONE, use_summary_offsets=False),  # no summary at all
    dict(index_types=IndexType.CHUNK, repeat_channels=False),  # chunk indexes, but no channel to decode them with
    dict(use_statistics=False, index_types=IndexType.CHUNK),  # no statistics, no message indexes
])
def test_info_describes_and_annotate_reads_a_drive_written_without_chunks_or_summary(drives, tmp_path, capsys, layout):
    foreign = rewrite(drives.a, tmp_path / "a.mcap", **layout)
    capsys.readouterr()
    assert main(["info", str(foreign), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert main(["info", str(drives.a), "--json"]) == 0
    ours = json.loads(capsys.readouterr().out)
    assert [(c["topic"], c["messages"], c["start_ns"], c["end_ns"]) for c in info["channels"]] == \
        [(c["topic"], c["messages"], c["start_ns"], c["end_ns"]) for c in ours["channels"]]
    assert info["metadata"] == ours["metadata"] and info["messages"] == ours["messages"]
    out = tmp_path / "a.vpr.mcap"
    assert main(drives.annotate_args(foreign, drives.b, out, "-q")) == 0
    features = [m for m in messages(out) if m[0] == "/vpr/pair_features"]
    assert features and features == [m for m in messages(drives.annotated) if m[0] == "/vpr/pair_features"]


def test_an_unchunked_file_written_out_of_log_time_order_is_read_in_order(drives, tmp_path, caplog):
    shuffled = rewrite(drives.a, tmp_path / "a.mcap", order=lambda raws: raws[::-1], use_chunking=False)
    read = messages(shuffled)
    assert [t for _, t, _ in read] == sorted(t for _, t, _ in read) and sorted(read) == sorted(messages(drives.a))
    assert "not stored in log-time order" in caplog.text


def _flip(path: Path, offset: int, byte: int | None = None) -> None:
    data = bytearray(path.read_bytes())
    data[offset] = byte if byte is not None else data[offset] ^ 0xFF
    path.write_bytes(bytes(data))


def _lying_statistics(src: Path, tmp_path: Path) -> Path:
    """An unchunked file whose statistics claim one message more than it holds (no summary CRC to catch it)."""
    path = rewrite(src, tmp_path / "a.mcap", use_chunking=False, enable_crcs=False)
    with open(path, "rb") as f:
        count = make_reader(f).get_summary().statistics.message_count
    data = bytearray(path.read_bytes())
    at = data.rindex(struct.pack("<Q", count))  # the statistics record's message_count, near the end
    data[at:at + 8] = struct.pack("<Q", count + 1)
    path.write_bytes(bytes(data))
    return path


@pytest.mark.parametrize("damage", ["record length", "truncated", "statistics", "message bytes with a data CRC"])
def test_damaged_files_of_other_writers_are_still_refused(drives, tmp_path, capsys, damage):
    path = rewrite(drives.a, tmp_path / "a.mcap", use_chunking=False, enable_data_crcs=damage.endswith("CRC"))
    data = path.read_bytes()
    if damage == "record length":  # the first record after the header claims to run past the end of the file
        (header_len,) = struct.unpack("<Q", data[9:17])
        at = 8 + 9 + header_len + 1
        path.write_bytes(data[:at] + struct.pack("<Q", len(data)) + data[at + 8:])
    elif damage == "truncated":
        path.write_bytes(data[:len(data) // 2])
    elif damage == "statistics":
        path = _lying_statistics(drives.a, tmp_path)
    else:
        flipped = bytearray(data)
        flipped[len(data) // 3] ^= 0xFF
        path.write_bytes(bytes(flipped))
    before = path.read_bytes()
    capsys.readouterr()
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {path}: "), err
    assert path.read_bytes() == before
