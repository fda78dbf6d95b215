"""Content hash of MCAP files: same messages -> same hash, whatever the name; any message change -> another."""

from __future__ import annotations

import hashlib
import shutil

import pytest

from mcap.writer import Writer

from vpr_mcap.io.identity import content_hash, file_record
from vpr_mcap.io.writer import McapWriter
from vpr_mcap.messages import PairFeatures


def _write(path, values, chunk_size=256):
    with McapWriter(path, chunk_size=chunk_size) as writer:
        for i, v in enumerate(values):
            writer.write("/vpr/pair_features", PairFeatures(n_matches=v, method="sift"), 1000 + i)
    return path


def test_same_messages_same_hash_any_change_another(tmp_path):
    values = list(range(40))
    a = _write(tmp_path / "a.mcap", values)
    assert content_hash(a).startswith("mcap-summary-crc:")
    renamed = tmp_path / "elsewhere" / "b.mcap"
    renamed.parent.mkdir()
    shutil.copy(a, renamed)
    assert content_hash(renamed) == content_hash(a)
    assert content_hash(_write(tmp_path / "again.mcap", values)) == content_hash(a)  # written twice, same content
    changed = values.copy()
    changed[17] = 999  # one message of one chunk
    assert content_hash(_write(tmp_path / "c.mcap", changed)) != content_hash(a)
    assert content_hash(_write(tmp_path / "d.mcap", values[:-1])) != content_hash(a)  # one message fewer
    record = file_record(a)
    assert record == {"name": "a.mcap", "size_bytes": str(a.stat().st_size), "content_hash": content_hash(a)}


@pytest.mark.parametrize("statistics", [False, True])
def test_file_without_chunk_index_is_hashed_in_full(tmp_path, statistics):
    path = tmp_path / "unchunked.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream, use_summary_offsets=False, repeat_channels=statistics, repeat_schemas=statistics,
                        use_chunking=False, use_statistics=statistics)
        writer.start()
        schema = writer.register_schema("s", "jsonschema", b"{}")
        channel = writer.register_channel("/t", "json", schema)
        writer.add_message(channel, 1, b"{}", 1)
        writer.finish()
    assert content_hash(path) == "sha256:" + hashlib.sha256(path.read_bytes()).hexdigest()
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"no mcap at all")
    assert content_hash(junk) == "sha256:" + hashlib.sha256(b"no mcap at all").hexdigest()
