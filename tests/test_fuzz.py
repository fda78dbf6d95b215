"""Seeded corruption fuzz (issue 9's guards): damaged drives, annotated files, frame caches and pair lists
go through the real commands. Each case is refused (exit 2, one ``error:`` line naming the file, no output
and no partial file) or succeeds with output equal to the clean run's. Never a traceback, never a
silently different result."""

from __future__ import annotations

import json
import logging
import shutil
import struct
from dataclasses import dataclass

import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader

from tests.tiny_drives import messages, tiny_drives
from vpr_mcap.cli import main
from vpr_mcap.errors import InputError
from vpr_mcap.io.integrity import DATA_END_SIZE, FOOTER_SIZE, MAGIC
from vpr_mcap.io.reader import copy_messages
from vpr_mcap.io.writer import McapWriter
from vpr_mcap.learn.export import iter_pair_features
from vpr_mcap.pairs import read_pairs


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    return tiny_drives(tmp_path_factory)


# ---------------------------------------------------------------- where things are in an MCAP file


@dataclass
class Regions:
    """Byte ranges [start, end) of the parts of one MCAP file."""

    chunk_data: list[tuple[int, int]]
    pair_feature_chunks: list[tuple[int, int]]  # data of the chunks holding /vpr/pair_features (export reads)
    pair_feature_messages: list[tuple[int, int]]  # the messages' own bytes, where chunks are uncompressed
    chunk_headers: list[tuple[int, int]]
    message_indexes: list[tuple[int, int]]
    metadata: list[tuple[int, int]]
    header: tuple[int, int]
    summary: tuple[int, int]
    footer: tuple[int, int]
    data_end: tuple[int, int]


def regions(path) -> Regions:
    data = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    chunk_data, chunk_headers, message_indexes, feature_chunks, feature_messages = [], [], [], [], []
    features = {cid for cid, ch in summary.channels.items() if ch.topic == "/vpr/pair_features"}
    for ci in summary.chunk_indexes:
        at = ci.chunk_start_offset + 9 + 8 + 8 + 8 + 4
        (n,) = struct.unpack("<I", data[at:at + 4])
        compression = data[at + 4:at + 4 + n]
        at += 4 + n
        (length,) = struct.unpack("<Q", data[at:at + 8])
        chunk_headers.append((ci.chunk_start_offset, at + 8))
        chunk_data.append((at + 8, at + 8 + length))
        for cid in features & set(ci.message_index_offsets):
            feature_chunks.append(chunk_data[-1])
            o = ci.message_index_offsets[cid]
            (size,) = struct.unpack("<I", data[o + 11:o + 15])
            entries = np.frombuffer(data[o + 15:o + 15 + size], dtype="<u8").reshape(-1, 2)
            for offset in entries[:, 1] if compression == b"" else []:
                start = at + 8 + int(offset)
                (length,) = struct.unpack("<Q", data[start + 1:start + 9])
                feature_messages.append((start + 9 + 22, start + 9 + length))  # after channel, seq, times
        message_indexes += [(o, o + 9 + struct.unpack("<Q", data[o + 1:o + 9])[0])
                            for o in ci.message_index_offsets.values()]
    metadata = [(m.offset, m.offset + m.length) for m in summary.metadata_indexes]
    (header_len,) = struct.unpack("<Q", data[9:17])
    footer = len(data) - len(MAGIC) - FOOTER_SIZE
    (summary_start,) = struct.unpack("<Q", data[footer + 9:footer + 17])
    return Regions(chunk_data, feature_chunks, feature_messages, chunk_headers, message_indexes, metadata,
                   (8, 8 + 9 + header_len),
                   (summary_start, footer), (footer, len(data)), (summary_start - DATA_END_SIZE, summary_start))


def corruptions(path, seed: int, n_flips: dict[str, int], n_truncations: int, no_data_crc_flips: int = 0,
                no_data_crc_region: str = "chunk_data"):
    """Seeded (name, bytes) variants of ``path``: bit flips in each region, truncations, and chunk flips in a
    copy without its data-section CRC (what other MCAP writers produce)."""
    rng = np.random.default_rng(seed)
    data = path.read_bytes()
    reg = regions(path)

    def flipped(base: bytes, lo: int, hi: int) -> bytes:
        out = bytearray(base)
        out[int(rng.integers(lo, hi))] ^= 1 << int(rng.integers(0, 8))
        return bytes(out)

    def pick(ranges):
        return ranges[int(rng.integers(0, len(ranges)))] if isinstance(ranges, list) else ranges

    for region, count in n_flips.items():
        for i in range(count):
            yield f"flip-{region}-{i}", flipped(data, *pick(getattr(reg, region)))
    for i in range(n_truncations):
        yield f"truncated-{i}", data[: int(rng.integers(1, len(data) - 1))]
    plain = bytearray(data)
    plain[reg.data_end[0] + 9:reg.data_end[1]] = b"\0\0\0\0"  # CRC 0: 'not available'
    for i in range(no_data_crc_flips):
        yield f"no-data-crc-flip-chunk-{i}", flipped(bytes(plain), *pick(getattr(reg, no_data_crc_region)))


DRIVE_FLIPS = {"chunk_data": 10, "chunk_headers": 4, "message_indexes": 6, "summary": 6, "metadata": 2,
               "header": 1, "footer": 2, "data_end": 1}
ANNOTATED_FLIPS = {"chunk_data": 2, "pair_feature_chunks": 4, "message_indexes": 2, "summary": 2, "metadata": 1}


def refused_or_equal(capsys, code: int, variant, output, outputs_equal) -> str:
    """Assert the contract for one command on one variant; returns 'refused' or 'equal'."""
    err = capsys.readouterr().err.strip().splitlines()
    if code == 2:
        assert len(err) == 1 and err[0].startswith("error: ") and variant.name in err[0], err
        assert output is None or not output.exists()
        assert not list(variant.parent.glob(".*.partial*"))
        return "refused"
    assert code == 0, (code, err)
    assert outputs_equal(), f"{variant.name}: exit 0 but the output differs from the clean run's"
    return "equal"


def vpr_messages(path) -> list:
    """The annotation messages (topics under /vpr/) of a file, in order."""
    return [m for m in messages(path) if m[0].startswith("/vpr/")]


@pytest.mark.slow
def test_corrupted_drives_through_every_command_that_reads_them(drives, tmp_path, capsys):
    clean_info = _info_json(capsys, drives.a)
    assert main(["submap", str(drives.a), "-o", str(tmp_path / "clean.sub.mcap"), "-q"]) == 0
    clean_submap, clean_vpr = messages(tmp_path / "clean.sub.mcap"), vpr_messages(drives.annotated)
    variants = list(corruptions(drives.a, 7, DRIVE_FLIPS, n_truncations=8, no_data_crc_flips=6))
    assert len(variants) >= 30
    fates = []
    for name, data in variants:
        variant = tmp_path / f"{name}.mcap"
        variant.write_bytes(data)
        capsys.readouterr()
        code = main(["info", str(variant), "--json"])
        out = capsys.readouterr()
        if code == 0:
            got = {k: v for k, v in json.loads(out.out).items() if k not in ("path", "size_bytes")}
            assert got == clean_info, f"{name}: info differs"
        else:
            assert code == 2 and len(out.err.strip().splitlines()) == 1 and variant.name in out.err, out.err
        fates.append(code)
        sub = tmp_path / f"{name}.sub.mcap"
        fates.append(refused_or_equal(capsys, main(["submap", str(variant), "-o", str(sub)]), variant, sub,
                                      lambda sub=sub: messages(sub) == clean_submap))
        for query, reference in ((variant, drives.b), (drives.a, variant)):
            out_file = tmp_path / f"{name}.{'q' if query == variant else 'r'}.vpr.mcap"
            code = main(drives.annotate_args(query, reference, out_file))
            fates.append(refused_or_equal(capsys, code, variant, out_file,
                                          lambda out_file=out_file: vpr_messages(out_file) == clean_vpr))
    assert fates.count("refused") >= 3 * len(variants) - 3  # the CRCs leave (almost) nothing to luck


def test_corrupted_annotated_files_through_export(drives, tmp_path, capsys):
    clean = pq.read_table(drives.parquet).drop(["source"])  # the input's path: differs by design
    variants = list(corruptions(drives.annotated, 11, ANNOTATED_FLIPS, n_truncations=3))
    # an uncompressed copy, so that flips can land in the pair-feature messages themselves (export's input)
    plain = tmp_path / "uncompressed.vpr.mcap"
    with McapWriter(plain, compression="none") as writer:
        copy_messages(drives.annotated, writer)
    assert len(regions(plain).pair_feature_messages) == len(list(iter_pair_features(drives.annotated)))
    variants += list(corruptions(plain, 12, {"pair_feature_messages": 12}, n_truncations=0, no_data_crc_flips=6,
                                 no_data_crc_region="pair_feature_messages"))
    for name, data in variants:
        variant = tmp_path / f"{name}.vpr.mcap"
        variant.write_bytes(data)
        out = tmp_path / f"{name}.parquet"
        capsys.readouterr()
        code = main(["export", str(variant), "-o", str(out), "--list-name", "tiny"])
        refused_or_equal(capsys, code, variant, out, lambda out=out: pq.read_table(out).drop(["source"]).equals(clean))


def _info_json(capsys, path) -> dict:
    capsys.readouterr()
    assert main(["info", str(path), "--json"]) == 0
    return {k: v for k, v in json.loads(capsys.readouterr().out).items() if k not in ("path", "size_bytes")}


# ---------------------------------------------------------------- frame cache


def _damage_entry(path, how: str, rng) -> None:
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[: int(rng.integers(0, len(data)))])
    elif how == "flip":
        out = bytearray(data)
        out[int(rng.integers(0, len(out)))] ^= 1 << int(rng.integers(0, 8))
        path.write_bytes(bytes(out))
    elif how == "zero":
        path.write_bytes(b"\0" * len(data))
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "foreign":  # another frame's entry under this name
        other = sorted(p for p in path.parent.glob("*.npz") if p != path)[0]
        path.write_bytes(other.read_bytes())
    elif how == "rekeyed":  # a valid npz of the right names but other values, checksum kept
        with np.load(path) as d:
            arrays = {k: d[k] for k in d.files}
        name = next(k for k in arrays if not k.startswith("__") and arrays[k].size)
        arrays[name] = arrays[name][::-1].copy() if arrays[name].ndim else arrays[name] + 1
        np.savez(path, **arrays)


DAMAGES = ("truncate", "flip", "zero", "empty", "foreign", "rekeyed")


@pytest.mark.slow
def test_corrupted_frame_cache_entries_are_recomputed_and_change_nothing(drives, tmp_path, capsys, caplog):
    clean = [m for m in messages(drives.annotated) if m[0].startswith("/vpr/")]
    entries = sorted(drives.clean_cache.rglob("*.npz"))  # every one the clean run reads: a damage must be seen
    rng = np.random.default_rng(5)
    damaged_total = rejected_total = 0
    for run in range(3):
        cache = tmp_path / f"cache{run}"
        shutil.copytree(drives.clean_cache, cache)
        chosen = rng.choice(len(entries), size=10, replace=False)
        damaged = []
        for i in chosen:
            path = cache / entries[i].relative_to(drives.clean_cache)
            how = DAMAGES[int(rng.integers(0, len(DAMAGES)))]
            if how == "foreign" and len(list(path.parent.glob("*.npz"))) < 2:
                how = "flip"
            _damage_entry(path, how, rng)
            damaged.append(path)
        out = tmp_path / f"run{run}.vpr.mcap"
        args = drives.annotate_args(drives.a, drives.b, out)
        args[args.index("--cache-dir") + 1] = str(cache)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="vpr_mcap"):
            assert main(args) == 0
        warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        named = [p for p in damaged if any(str(p) in w for w in warned)]
        assert len(warned) == len(named) == len(set(named))  # one warning per bad entry, naming it, nothing else
        assert [m for m in messages(out) if m[0].startswith("/vpr/")] == clean
        damaged_total += len(damaged)
        rejected_total += len(named)
    assert damaged_total >= 30 and rejected_total >= 25  # a flip in zip padding may change nothing: allowed


def test_seeded_byte_damage_of_one_cache_entry(drives, tmp_path):
    """100 seeded damages of one entry: each is rejected or, where it changed nothing, read back equal."""
    from vpr_mcap.matching import FrameCache
    from vpr_mcap.matching.pipeline import check_frame_arrays

    entry = next(p for p in sorted(drives.clean_cache.rglob("*.npz")) if "depth" not in p.parent.name)
    with np.load(entry) as d:
        identity = json.loads(d["__entry__"].tobytes())
        reference = {k: d[k] for k in d.files if not k.startswith("__")}
    cache = FrameCache(tmp_path / "cache")
    target = cache.path(identity["drive"], identity["timestamp_ns"], identity["key"])
    target.parent.mkdir(parents=True)
    original = entry.read_bytes()
    rng = np.random.default_rng(3)
    rejected = 0
    for i in range(100):
        target.write_bytes(original)
        _damage_entry(target, ("truncate", "flip", "flip", "flip")[i % 4], rng)
        got = cache.get(identity["drive"], identity["timestamp_ns"], identity["key"], check_frame_arrays)
        if got is None:
            rejected += 1
        else:
            assert set(got) == set(reference) and all(np.array_equal(got[k], reference[k]) for k in reference)
    assert rejected >= 90 and cache.stats.bad == rejected


# ---------------------------------------------------------------- pair lists


def _pair_list_variants(text: str, seed: int):
    rng = np.random.default_rng(seed)
    raw = text.encode()
    yield "bom", b"\xef\xbb\xbf" + raw
    yield "crlf", raw.replace(b"\n", b"\r\n")
    yield "no-final-newline", raw.rstrip(b"\n")
    yield "latin1-byte", raw[:30] + b"\xe9" + raw[30:]
    yield "nul", raw[:40] + b"\0" + raw[40:]
    yield "empty", b""
    yield "header-only", raw.split(b"\n")[0] + b"\n"
    for i in range(12):
        out = bytearray(raw)
        out[int(rng.integers(0, len(out)))] ^= 1 << int(rng.integers(0, 7))
        yield f"flip-{i}", bytes(out)
    for i in range(6):
        yield f"truncated-{i}", raw[: int(rng.integers(1, len(raw)))]
    lines = text.splitlines()
    for i in range(4):
        j = int(rng.integers(1, len(lines)))
        yield f"line-{j}-doubled-field-{i}", "\n".join(lines[:j] + [lines[j] + ",1"] + lines[j + 1:]).encode()
    yield "huge-number", text.replace(lines[1].split(",")[0], "9" * 40, 1).encode()
    yield "negative", text.replace(lines[1].split(",")[0], "-" + lines[1].split(",")[0], 1).encode()


@pytest.mark.slow
def test_corrupted_pair_lists_are_refused_by_line_or_read_as_written(drives, tmp_path, capsys):
    from vpr_mcap.annotate.candidates import PairSelectionConfig, pairs_from_list, read_track

    pairs = list(iter_pair_features(drives.annotated))
    text = "query_timestamp,reference_timestamp,label\n" + "".join(
        f"{p.query_timestamp},{p.reference_timestamp},{p.label}\n" for p in pairs)
    q, r = read_track(drives.a), read_track(drives.b)
    cfg = PairSelectionConfig(positive_radius_m=3, negative_radius_m=10)
    variants = list(_pair_list_variants(text, 13))
    assert len(variants) >= 30
    outcomes = {}
    for name, data in variants:
        path = tmp_path / f"{name}.csv"
        path.write_bytes(data)
        try:
            resolved = pairs_from_list(read_pairs(path), q, r, cfg, path)
        except InputError as exc:
            assert str(exc).startswith(str(path)), exc
            outcomes[name] = "refused"
            continue
        listed = [line.split(",") for line in data.decode("utf-8-sig").splitlines()[1:] if line.strip()]
        assert ([(x.query_timestamp, x.reference_timestamp) for x in resolved]
                == [(int(a), int(b)) for a, b, *_ in listed])
        assert [x.label for x in resolved] == [int(c) if c.strip() in ("0", "1") else x.label
                                              for (*_, c), x in zip(listed, resolved, strict=True)]
        outcomes[name] = "read"
    assert outcomes["bom"] == outcomes["crlf"] == outcomes["no-final-newline"] == "read"
    assert outcomes["empty"] == outcomes["latin1-byte"] == outcomes["huge-number"] == "refused"
    # and through the command: a refused list is one line naming file:line, no output; a BOM list works
    for name, want in (("flip-0", None), ("bom", 0), ("nul", None)):
        out = tmp_path / f"{name}.vpr.mcap"
        capsys.readouterr()
        code = main(drives.annotate_args(drives.a, drives.b, out, "--pairs", str(tmp_path / f"{name}.csv")))
        expected = 0 if outcomes[name] == "read" else 2
        assert code == expected and (want is None or code == want)
        err = capsys.readouterr().err.strip().splitlines()
        if code == 2:
            assert len(err) == 1 and f"{name}.csv" in err[0] and not out.exists()


@pytest.mark.slow
def test_a_pair_list_out_of_time_order_keeps_its_order_through_annotate_and_export(drives, tmp_path):
    """Issue 9 item 3 through the commands: pair_index is the line of the list, whatever the times."""
    import pyarrow.parquet as pq

    pairs = sorted(iter_pair_features(drives.annotated), key=lambda p: (-p.query_timestamp, p.reference_timestamp))
    rng = np.random.default_rng(21)
    order = [pairs[i] for i in rng.permutation(len(pairs))]
    times = [p.query_timestamp for p in order]
    assert times not in (sorted(times), sorted(times, reverse=True))  # neither time order nor its reverse
    listed = tmp_path / "shuffled.csv"
    listed.write_text("query_timestamp,reference_timestamp\n"
                      + "".join(f"{p.query_timestamp},{p.reference_timestamp}\n" for p in order))
    out, table = tmp_path / "shuffled.vpr.mcap", tmp_path / "shuffled.parquet"
    assert main(drives.annotate_args(drives.a, drives.b, out, "--pairs", str(listed), "-q")) == 0
    assert main(["export", str(out), "-o", str(table), "-q"]) == 0
    rows = [r for r in pq.read_table(table).to_pylist() if r["method"] == "sift"]
    assert sorted(r["pair_index"] for r in rows) == list(range(len(order)))
    for r in rows:
        line = order[r["pair_index"]]
        assert (r["query_timestamp"], r["reference_timestamp"]) == (line.query_timestamp, line.reference_timestamp)
