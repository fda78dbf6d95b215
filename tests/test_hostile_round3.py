"""Issue 29, the third hostile round: nothing destroyed, memory bounded, no silent wrong result.

Each class is pinned by several variants through the real commands on real files the tests make (drives converted
from the synthetic street, MCAP files written by the mcap library's own writer, real FIFOs, sockets, sparse files,
PNG and JPEG headers): exit 2 and one ``error:`` line (or a warning and a run that goes on, where a message is
skipped), inputs byte-identical afterwards, no special file replaced, no partial file left, no traceback, and
memory under an address-space limit (``RLIMIT_AS``, as ``prlimit --as`` sets it) a few hundred MB above the run's
own need.

1. inputs registered as they are opened (``vpr_mcap.io.inputs``), refused by the final step of every output
2. ``--overwrite`` replaces regular files only (``vpr_mcap.io.outputs.not_replaceable``)
3. bounded reads, pixel limits, option limits
4. plugin options checked where they are built; unusable pair features skipped; repeated pairs refused
5. the final step never replaces what appeared after the run's checks
6. one line for each of ten tracebacks (MCAP channels, log times, names, environment, cache folder, signals)
7. duplicate JSON keys, an image at int64 max, batch outputs outside -o, image libraries' stderr
"""

from __future__ import annotations

import hashlib
import io
import os
import resource
import shutil
import signal
import socket
import stat
import struct
import subprocess
import sys
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from mcap.writer import Writer

from tests.test_bad_messages import decoded, digest, tampered, the_error, with_data
from tests.tiny_drives import drives, model  # noqa: F401 (fixtures)
from vpr_mcap import messages
from vpr_mcap.cli import main
from vpr_mcap.contract import TOPIC_PAIR_FEATURES
from vpr_mcap.errors import InputError, UnusableMessage
from vpr_mcap.io.atomic import atomic_folder, atomic_output
from vpr_mcap.io.codecs import MAX_IMAGE_PIXELS, decode_image, encode_image
from vpr_mcap.io.inputs import read_input, reading_once
from vpr_mcap.io.outputs import OutputAppeared, OutputRun, command_outputs, declare
from vpr_mcap.io.reader import iter_raw_messages, list_metadata

ROOT = Path(__file__).resolve().parents[1]
IMAGE, LIDAR = "/stereo/centre/image", "/lms_front/points"
TIMEOUT_S = 300


def run_cli(*args: str, env: dict[str, str] | None = None, limit_bytes: int | None = None,
            timeout: float = TIMEOUT_S) -> subprocess.CompletedProcess:
    """The CLI in a process of its own (``limit_bytes``: its address space, as ``prlimit --as`` sets it)."""
    def limit() -> None:
        if limit_bytes is not None:
            resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))

    return subprocess.run([sys.executable, "-c", "from vpr_mcap.cli import run; run()", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout, preexec_fn=limit,
                          env={**os.environ, **(env or {})})


def one_line(done: subprocess.CompletedProcess) -> str:
    """The one ``error:`` line a failed process printed, and nothing like a traceback."""
    assert done.returncode == 2, (done.returncode, done.stderr[-3000:])
    return the_error(done.stderr)


def no_partials(folder: Path) -> None:
    assert not [p for p in folder.rglob("*") if ".partial" in p.name or p.name.endswith(".lock")], folder


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def annotate_args(drives, query: Path, out: Path, *extra: str) -> list[str]:
    args = drives.annotate_args(query, drives.b, out, *extra)
    args[args.index("--cache-dir") + 1] = str(out.parent / "cache")
    return args


# ================================================================ 1. an input is never replaced by an output


def dataset_with_linked_folder(drives, tmp_path: Path, folder: str) -> tuple[Path, Path]:
    """A copy of drive a's RobotCar folder whose ``folder`` is a symlink to a folder outside it."""
    ds = tmp_path / "DS"
    shutil.copytree(drives.src_a, ds)
    outside = tmp_path / "elsewhere" / folder.replace("/", "_")
    outside.parent.mkdir(exist_ok=True)
    shutil.move(ds / folder, outside)
    (ds / folder).symlink_to(outside, target_is_directory=True)
    return ds, outside


@pytest.mark.parametrize("folder", ["gps", "stereo/centre", "extrinsics"],
                         ids=["ins-read-in-the-main-thread", "images-read-by-the-pool", "a-small-text-file"])
def test_convert_never_replaces_a_file_it_read_through_a_symlinked_folder(drives, tmp_path, capsys, folder):
    ds, outside = dataset_with_linked_folder(drives, tmp_path, folder)
    target = sorted(outside.iterdir())[-1]
    before = sha(target)
    assert main(["convert", str(ds), "-o", str(target), "--overwrite"]) == 2
    line = the_error(capsys.readouterr().err)
    assert line.startswith(f"error: {target}: output is the input ") and "which this run read" in line
    assert sha(target) == before
    no_partials(outside)


def test_convert_never_replaces_a_file_it_read_through_a_hard_link(drives, tmp_path, capsys):
    ds = tmp_path / "DS"
    shutil.copytree(drives.src_a, ds)
    link = tmp_path / "same-inode.csv"
    os.link(ds / "gps" / "ins.csv", link)  # outside DS by name, the input by inode
    before = sha(link)
    assert main(["convert", str(ds), "-o", str(link), "--overwrite"]) == 2
    assert "output is the input" in the_error(capsys.readouterr().err)
    assert sha(link) == before and os.stat(link).st_nlink == 2


@pytest.mark.parametrize("name", ["dotdot", "symlinked-folder", "hard-link"])
def test_the_final_step_refuses_any_input_the_run_read_however_it_is_named(tmp_path, name):
    (tmp_path / "in").mkdir()
    source = tmp_path / "in" / "pairs.csv"
    source.write_text("query_timestamp,reference_timestamp\n1,2\n")
    (tmp_path / "other").mkdir()
    target = {"dotdot": tmp_path / "other" / ".." / "in" / "pairs.csv",
              "symlinked-folder": tmp_path / "linked" / "pairs.csv",
              "hard-link": tmp_path / "other" / "pairs.csv"}[name]
    if name == "symlinked-folder":
        (tmp_path / "linked").symlink_to(tmp_path / "in", target_is_directory=True)
    if name == "hard-link":
        os.link(source, target)
    with reading_once(), command_outputs(overwrite=True):
        read_input(source, "pair list")
        declare(tmp_path / "other" / "anything")  # the command's output check passed: only the final step is left
        with pytest.raises(InputError, match="output is the input"), atomic_output(target) as (_tmp, handle):
            handle.write(b"the output")
    assert source.read_text() == "query_timestamp,reference_timestamp\n1,2\n"
    no_partials(tmp_path)


def test_a_folder_output_holding_an_input_the_run_read_is_not_swapped_in(tmp_path):
    folder = tmp_path / "street"
    folder.mkdir()
    (folder / "world.json").write_text("{}")
    with reading_once(), command_outputs(overwrite=True):
        read_input(folder / "world.json", "configuration file")
        declare(folder)
        with pytest.raises(InputError, match="holds the input"), atomic_folder(folder) as tmp:
            (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in folder.iterdir()) == ["world.json"]


# ================================================================ 2. --overwrite replaces regular files only


def special(kind: str, tmp_path: Path) -> Path:
    """A special file in the test's own folder (never the machine's /dev/stdout or /dev/null)."""
    path = tmp_path / f"out-{kind}"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "socket":
        server = socket.socket(socket.AF_UNIX)
        server.bind(str(path))
        server.close()
    elif kind == "device":
        try:
            os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # what /dev/null is, made here
        except PermissionError:
            pytest.skip("no permission to make a device node here")
    elif kind == "link-to-null":
        path.symlink_to("/dev/null")  # a link of ours: were it replaced, only the link would be gone
    elif kind == "link-to-stdout":
        path.symlink_to("/proc/self/fd/1")
    elif kind == "link-to-file":
        (tmp_path / "real.parquet").write_bytes(b"keep me")
        path.symlink_to(tmp_path / "real.parquet")
    return path


SPECIALS = ["fifo", "socket", "device", "link-to-null", "link-to-stdout", "link-to-file"]


@pytest.mark.parametrize("kind", SPECIALS)
@pytest.mark.parametrize("command", ["export", "train", "evaluate"])
def test_overwrite_never_replaces_what_is_not_a_regular_file(drives, model, tmp_path, kind, command):
    target = special(kind, tmp_path)
    before = os.lstat(target)
    args = {"export": ["export", str(drives.annotated)], "train": ["train", str(drives.parquet), "--method", "sift"],
            "evaluate": ["evaluate", str(drives.parquet), "--model", str(model), "--in-sample"]}[command]
    done = run_cli(*args, "-o", str(target), "--overwrite", timeout=120)  # a FIFO opened for writing would hang
    line = one_line(done)
    assert line.startswith(f"error: {target}: is ") and ("not a regular file" in line or "a file; the output" in line)
    after = os.lstat(target)
    assert (after.st_ino, after.st_mode) == (before.st_ino, before.st_mode)
    if kind == "link-to-file":
        assert (tmp_path / "real.parquet").read_bytes() == b"keep me"
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    no_partials(tmp_path)


def test_dash_is_no_stdout_and_makes_no_file_called_dash(drives, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["export", str(drives.annotated), "-o", "-"]) == 2
    assert "standard output is no output here" in the_error(capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


def test_a_special_file_that_appears_at_the_output_during_the_run_is_not_replaced(tmp_path):
    target = tmp_path / "out.parquet"
    with command_outputs(overwrite=True):
        declare(target)
        with pytest.raises(InputError, match="a pipe"), atomic_output(target) as (_tmp, handle):
            handle.write(b"result")
            os.mkfifo(target)  # after the checks at the start, before the final step
    assert stat.S_ISFIFO(os.lstat(target).st_mode)
    no_partials(tmp_path)


# ================================================================ 3. memory bounded


def endless_fifo(path: Path, line: bytes = b"y\n") -> subprocess.Popen:
    """A FIFO at ``path`` fed without end by a writer process (``yes``), killed by the caller."""
    os.mkfifo(path)
    return subprocess.Popen([sys.executable, "-c", "import sys\nwith open(sys.argv[1], 'wb') as f:\n"
                             f"    block = {line!r} * 65536\n    while True: f.write(block)", str(path)],
                            stderr=subprocess.DEVNULL)


@pytest.mark.parametrize("case", ["pairs", "model", "table", "manifest", "config"])
def test_a_device_is_refused_where_a_file_or_pipe_is_read(drives, model, tmp_path, capsys, case):
    zero = tmp_path / "zero.toml"
    zero.symlink_to("/dev/zero")  # read only: nothing is ever written to it
    args = {"pairs": annotate_args(drives, drives.a, tmp_path / "o.vpr.mcap", "--pairs", "/dev/zero"),
            "model": ["evaluate", str(drives.parquet), "--model", "/dev/zero", "-o", str(tmp_path / "r")],
            "table": ["train", "/dev/zero", "-o", str(tmp_path / "m.json")],
            "manifest": ["batch", "/dev/zero", "-o", str(tmp_path)],
            "config": annotate_args(drives, drives.a, tmp_path / "o.vpr.mcap", "--config", str(zero))}[case]
    assert main(args) == 2
    assert "is a device (a terminal, /dev/zero, a disk)" in the_error(capsys.readouterr().err)


# a reader of each kind, in a process whose address space is limited, once its imports are done, to what it has
# mapped then (its own need: torch alone maps gigabytes) plus a few hundred MB; without a bound each would read
# the endless pipe until MemoryError
BOUNDED_READERS = {
    "pair list": ("from vpr_mcap.pairs import read_pairs as read", "64 MiB a pair list"),
    "model": ("from vpr_mcap.verifier import load_verifier as read", "256 MiB a vpr-mcap model file"),
    "configuration": ("from vpr_mcap.io.config_file import read_config_file as read", "4 MiB a configuration file"),
    "manifest": ("from vpr_mcap.annotate.batch import read_manifest as read", "16 MiB a manifest"),
    "piped table": ("from vpr_mcap.learn.schema import read_table as read", "256 MiB a Parquet file"),
}
HEADROOM_BYTES = 400 << 20  # over the mapped size after the imports; the largest bound is 256 MiB
LIMITED_READ = """{imports}
import resource, sys
from vpr_mcap.errors import InputError
mapped = next(int(line.split()[1]) << 10 for line in open("/proc/self/status") if line.startswith("VmSize:"))
resource.setrlimit(resource.RLIMIT_AS, (mapped + {headroom}, mapped + {headroom}))
try:
    read(sys.argv[1])
except InputError as exc:
    print(exc)
"""


@pytest.mark.parametrize("kind", list(BOUNDED_READERS))
def test_an_input_that_never_ends_is_one_error_at_its_limit_within_bounded_memory(tmp_path, kind):
    imports, words = BOUNDED_READERS[kind]
    fifo = tmp_path / ("endless.toml" if kind == "configuration" else "endless")
    writer = endless_fifo(fifo)
    code = LIMITED_READ.format(imports=imports, headroom=HEADROOM_BYTES)
    try:
        done = subprocess.run([sys.executable, "-c", code, str(fifo)], capture_output=True, text=True, timeout=120)
    finally:
        writer.kill()
        writer.wait()
    assert done.returncode == 0 and not done.stderr, done.stderr[-2000:]
    assert done.stdout.strip() == f"{fifo}: is larger than the {words} may hold (read stopped there)"


@pytest.mark.slow
def test_annotate_with_a_pair_list_that_never_ends_stops_at_its_limit_under_prlimit(drives, tmp_path):
    limit = 5 << 30  # what annotate (torch) maps, plus a few hundred MB; a clean run passes under it first
    pairs = tmp_path / "pairs.csv"
    rows = pq.read_table(drives.parquet).to_pylist()[:4]
    pairs.write_text("query_timestamp,reference_timestamp,label\n"
                     + "".join(f"{r['query_timestamp']},{r['reference_timestamp']},{r['label']}\n" for r in rows))
    clean = run_cli(*annotate_args(drives, drives.a, tmp_path / "clean.vpr.mcap", "--pairs", str(pairs)),
                    limit_bytes=limit)
    assert clean.returncode == 0, clean.stderr[-2000:]
    writer = endless_fifo(tmp_path / "endless")
    try:
        done = run_cli(*annotate_args(drives, drives.a, tmp_path / "o.vpr.mcap", "--pairs",
                                      str(tmp_path / "endless")), limit_bytes=limit)
    finally:
        writer.kill()
        writer.wait()
    assert one_line(done) == (f"error: {tmp_path / 'endless'}: is larger than the 64 MiB a pair list may hold (read "
                              "stopped there)")
    assert not (tmp_path / "o.vpr.mcap").exists()


@pytest.mark.parametrize("case", ["one-50-MB-line", "a-sparse-65-MiB-file", "an-open-quote-in-a-manifest"])
def test_a_huge_line_or_file_is_one_line_of_error(drives, tmp_path, capsys, case):
    path = tmp_path / ("jobs.csv" if "manifest" in case else "pairs.csv")
    if case == "one-50-MB-line":
        path.write_text("query_timestamp,reference_timestamp\n" + "1" * 50_000_000 + ",2\n")
        expected = f"error: {path}:2: line of 50,000,002 characters: a pair list line is at most 4,096"
    elif case == "a-sparse-65-MiB-file":
        with open(path, "wb") as f:
            f.truncate(65 << 20)  # no block written: refused by its size, never read
        expected = f"error: {path}: is 65 MiB, larger than the 64 MiB a pair list may hold"
    else:
        path.write_text("query,output\n" + '"' + "x" * 200_000 + ",o.vpr.mcap\n")
        expected = f"error: {path}:2: not a CSV line (field larger than field limit (131072))"
    args = (["batch", str(path), "-o", str(tmp_path / "out")] if "manifest" in case else
            annotate_args(drives, drives.a, tmp_path / "o.vpr.mcap", "--pairs", str(path)))
    assert main(args) == 2
    line = the_error(capsys.readouterr().err)
    assert line.startswith(expected), line
    assert len(line) < 400


def png_declaring(width: int, height: int) -> bytes:
    """A PNG whose header declares ``width`` x ``height`` RGB, with the first rows of its data: what a 934 KB file
    that decodes to 31000 x 31000 begins with (every CRC right, so only its size is wrong)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    rows = zlib.compress(b"\x00" * (1 + 3 * width) * 4)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", rows) + chunk(b"IEND", b""))


def jpeg_declaring(width: int, height: int) -> bytes:
    """A real JPEG with its frame header (SOF0) rewritten to declare ``width`` x ``height``."""
    data = bytearray(cv2.imencode(".jpg", np.zeros((16, 16, 3), np.uint8))[1].tobytes())
    at = data.index(b"\xff\xc0")
    data[at + 5:at + 9] = struct.pack(">HH", height, width)
    return bytes(data)


def declared_words(width: int, height: int) -> str:
    """How a refused image's size is named: by its sides, or by its pixel count where Pillow refuses to open it
    (more than twice its own 89-megapixel limit) before the sides are known."""
    sides = f"{width}x{height} px ({width * height:,} pixels)" if width * height <= 2 * 89_478_485 else \
        f"{width * height:,} pixels"
    return f"declares {sides}, more than the {MAX_IMAGE_PIXELS:,} an image may have: not decoded"


@pytest.mark.parametrize("data, side", [(png_declaring(31000, 31000), 31000), (jpeg_declaring(65000, 65000), 65000),
                                        (png_declaring(8193, 8193), 8193), (jpeg_declaring(8200, 8200), 8200)],
                         ids=["png-31000", "jpeg-65000", "png-just-over", "jpeg-just-over"])
def test_an_image_claiming_too_many_pixels_is_refused_before_it_is_decoded(data, side):
    msg = messages.CompressedImage(data=data, format="png")
    code = LIMITED_READ.format(imports="from vpr_mcap import messages\nfrom vpr_mcap.io.codecs import decode_image\n"
                               "from vpr_mcap.errors import UnusableMessage", headroom=HEADROOM_BYTES)
    decode = "decode_image(messages.CompressedImage.FromString(sys.stdin.buffer.read()))"
    code = code.replace("read(sys.argv[1])", decode).replace("except InputError", "except UnusableMessage")
    done = subprocess.run([sys.executable, "-c", code], input=msg.SerializeToString(), capture_output=True, timeout=120)
    assert done.returncode == 0 and not done.stderr, done.stderr[-2000:]
    assert done.stdout.decode().strip() == f"'png' image {declared_words(side, side)}"


def test_annotate_skips_an_image_claiming_31000_by_31000_with_a_warning(drives, tmp_path, capsys):
    drive = tampered(drives.a, tmp_path / "a.mcap", {IMAGE: lambda i, raw, m: [with_data(raw, messages.CompressedImage(
        frame_id=m.frame_id, format="png", data=png_declaring(31000, 31000), timestamp=m.timestamp))] if i == 2
        else None})
    assert main(annotate_args(drives, drive, tmp_path / "o.vpr.mcap")) == 0
    err = capsys.readouterr().err
    assert f"'png' image {declared_words(31000, 31000)}; skipped" in err and "Traceback" not in err


def test_convert_refuses_a_camera_png_claiming_31000_by_31000(drives, tmp_path, capsys):
    ds = tmp_path / "DS"
    shutil.copytree(drives.src_a, ds)
    image = sorted((ds / "stereo" / "centre").iterdir())[2]
    image.write_bytes(png_declaring(31000, 31000))
    assert main(["convert", str(ds), "-o", str(tmp_path / "x.mcap")]) == 2
    assert the_error(capsys.readouterr().err) == f"error: {image}: PNG image {declared_words(31000, 31000)}"
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("args, words", [
    (["synth", "--image-size", "100000x100000"], "image_size: must be at most 4096 pixels a side"),
    (["synth", "--frames", "10000000"], "frames: must be at most 100000"),
    (["demo", "--frames", "10000000"], "frames: must be at most 10000"),
], ids=["synth-image-size", "synth-frames", "demo-frames"])
def test_an_option_that_sizes_an_allocation_has_an_upper_limit(tmp_path, capsys, args, words):
    assert main([*args, "-o", str(tmp_path / "o")]) == 2
    assert words in the_error(capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("table, key, words", [
    ("", "frame_lru_size = 100000000", "frame_lru_size: must be at most 4096"),
    ("", "submap_max_points = 100000000000", "submap_max_points: must be at most 10000000"),
    ("[sync]", "submap_radius_m = 1e9", "sync.submap_radius_m: must be at most 1000"),
    ("[depth]", "max_side_px = 100001", "depth.max_side_px: must be at most 1001"),
])
def test_a_configuration_value_that_sizes_an_allocation_has_an_upper_limit(drives, tmp_path, capsys, table, key,
                                                                            words):
    config = tmp_path / "run.toml"
    config.write_text(f"{table}\n{key}\n")
    assert main(annotate_args(drives, drives.a, tmp_path / "o.vpr.mcap", "--config", str(config))) == 2
    assert words in the_error(capsys.readouterr().err)


# ================================================================ 4. no silently wrong result


@pytest.mark.parametrize("options, words", [
    ('matcher = "sift"\nmatcher_options = { ratio = nan }', "option ratio: must be a finite number, not nan"),
    ('matcher = "sift"\nmatcher_options = { ratio = -1.0 }', "option ratio: must be > 0, not -1.0"),
    ('matcher = "sift"\nmatcher_options = { ratio = 0 }', "option ratio: must be > 0, not 0.0"),
    ('matcher = "sift"\nmatcher_options = { ratio = 5.0 }', "option ratio: must be at most 1, not 5.0"),
    ('matcher = "sift"\nmatcher_options = { ratio = "high" }', "option ratio: expected a number, got str 'high'"),
    ('matcher = "sift"\nextractor_options = { max_keypoints = -5 }', "option max_keypoints: must be at least 0"),
    ('matcher = "orb"\nextractor_options = { scale_factor = 1.0 }', "option scale_factor: must be > 1, not 1.0"),
    ('extractor = "sift"\nmatcher = "nn-ratio"\nmatcher_options = { ratio = inf }',
     "option ratio: must be a finite number, not inf"),
    ('matcher = "sift"\ndetector = "yolo"\ndetector_options = { confidence = 1.5 }',
     "option confidence: must be at most 1, not 1.5"),
    ('matcher = "sift"\ndetector = "yolo"\ndetector_options = { classes = ["cow"] }', "unknown detector classes"),
], ids=["ratio-nan", "ratio-negative", "ratio-zero", "ratio-5", "ratio-text", "sift-keypoints", "orb-scale",
        "plugin-pair-ratio-inf", "yolo-confidence", "yolo-class"])
def test_every_plugin_option_is_checked_where_its_configuration_is_built(drives, tmp_path, capsys, options, words):
    config = tmp_path / "run.toml"
    config.write_text(f"[matching]\n{options}\n")
    args = annotate_args(drives, drives.a, tmp_path / "o.vpr.mcap", "--config", str(config))
    del args[args.index("--matcher"):args.index("--matcher") + 2]  # the configuration's matcher
    assert main(args) == 2
    line = the_error(capsys.readouterr().err)
    assert line.startswith("error: matching: ") and words in line, line
    assert not (tmp_path / "o.vpr.mcap").exists()


def pair_features_changed(drives, tmp_path: Path, change: Callable[[object], bytes]) -> tuple[Path, int]:
    """A copy of the annotated file whose first pair-features message is replaced by ``change(message)``'s bytes,
    and that message's log time."""
    first: list[int] = []

    def replace(i, raw, msg):
        if i:
            return None
        first.append(raw.log_time_ns)
        return [with_data(raw, data=change(msg))]

    return tampered(drives.annotated, tmp_path / "a.vpr.mcap", {TOPIC_PAIR_FEATURES: replace}), first[0]


@pytest.mark.parametrize("change, reason", [
    (lambda m: b"", "pair features without method and query_timestamp and reference_timestamp (an empty message)"),
    (lambda m: messages.PairFeatures(method="sift").SerializeToString(),
     "pair features without query_timestamp and reference_timestamp"),
    (lambda m: messages.PairFeatures(method="", query_timestamp=m.query_timestamp,
                                     reference_timestamp=m.reference_timestamp).SerializeToString(),
     "pair features without method"),
], ids=["empty", "method-only", "no-method"])
def test_export_skips_an_unusable_pair_features_message_never_a_made_up_row(drives, tmp_path, capsys, change,
                                                                           reason):
    path, t = pair_features_changed(drives, tmp_path, change)
    out = tmp_path / "f.parquet"
    assert main(["export", str(path), "-o", str(out), "--list-name", "tiny"]) == 0
    err = capsys.readouterr().err
    assert f"warning: {path}: {TOPIC_PAIR_FEATURES} at {t} ns: {reason}: no pair to make a row of; skipped" in err
    clean, rows = pq.read_table(drives.parquet).to_pylist(), pq.read_table(out).to_pylist()
    first = decoded(next(iter_raw_messages(drives.annotated, [TOPIC_PAIR_FEATURES])))
    kept = [r for r in clean if r["pair_index"] != first.pair_index]  # the source column names the file exported
    assert [{**r, "source": ""} for r in rows] == [{**r, "source": ""} for r in kept] and len(rows) < len(clean)
    assert all(r["method"] and r["query_timestamp"] > 0 for r in rows)
    assert main(["export", str(path), "-o", str(tmp_path / "g.parquet"), "--strict"]) == 2
    assert reason in the_error(capsys.readouterr().err)


@pytest.mark.parametrize("how", ["every-row-twice", "one-pair-twice"])
@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_a_feature_table_that_repeats_a_pair_is_refused_by_train_and_evaluate(drives, model, tmp_path, capsys,
                                                                            how, command):
    table = pq.read_table(drives.parquet)
    repeated = pa.concat_tables([table, table if how == "every-row-twice" else table.slice(3, 1)])
    path = tmp_path / "twice.parquet"
    pq.write_table(repeated, path)
    args = (["train", str(path), "-o", str(tmp_path / "m.json"), "--method", "sift+icp"] if command == "train" else
            ["evaluate", str(path), "--model", str(model), "-o", str(tmp_path / "r"), "--in-sample"])
    assert main(args) == 2
    row = table.slice(0 if how == "every-row-twice" else 3, 1).to_pylist()[0]
    assert the_error(capsys.readouterr().err).startswith(
        f"error: {path}: pair {row['pair_index']} of pair list 'tiny' ({row['method']}) has 2 rows")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["twice.parquet"]


def test_the_same_pair_in_two_pair_lists_is_no_repeat(drives, tmp_path):
    table = pq.read_table(drives.parquet)
    other = table.set_column(table.column_names.index("pair_list"), table.schema.field("pair_list"),
                             pa.array(["tiny2"] * table.num_rows))
    path = tmp_path / "two-lists.parquet"
    pq.write_table(pa.concat_tables([table, other]), path)
    assert main(["train", str(path), "-o", str(tmp_path / "m.json"), "--method", "sift+icp", "-q"]) == 0


# ================================================================ 5. the final step never replaces what appeared


@pytest.mark.parametrize("when", ["after-the-lock", "while-writing"])
def test_a_file_that_appears_at_a_new_output_is_never_replaced(tmp_path, when):
    target = tmp_path / "out.parquet"
    with command_outputs(overwrite=False):
        declare(target)  # the output checks passed and the lock is held: nothing is there
        if when == "after-the-lock":
            target.write_bytes(b"another run's")
        with pytest.raises(OutputAppeared), atomic_output(target) as (_tmp, handle):
            handle.write(b"this run's")
            if when == "while-writing":
                target.write_bytes(b"another run's")
    assert target.read_bytes() == b"another run's"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.parquet"]


def test_a_file_that_appears_in_a_folder_output_is_never_replaced(tmp_path):
    report = tmp_path / "report"
    with command_outputs(overwrite=False):
        declare(report)
        report.mkdir()
        (report / "results.json").write_text("another run's")
        with pytest.raises(OutputAppeared), atomic_output(report / "results.json", "w") as (_tmp, handle):
            handle.write("this run's")
    assert (report / "results.json").read_text() == "another run's"


def test_a_folder_that_appears_at_a_new_folder_output_is_never_replaced(tmp_path):
    street = tmp_path / "street"
    with command_outputs(overwrite=False):
        declare(street)
        street.mkdir()
        (street / "theirs.txt").write_text("another run's")
        with pytest.raises(OutputAppeared), atomic_folder(street) as tmp:
            (tmp / "ours.txt").write_text("this run's")
    assert sorted(p.name for p in street.iterdir()) == ["theirs.txt"]


def test_with_overwrite_it_is_replaced_and_a_run_may_rewrite_its_own_output(tmp_path):
    target = tmp_path / "out.json"
    with command_outputs(overwrite=False):
        declare(target)
        for text in ("first", "second"):  # the second replaces the run's own first
            with atomic_output(target, "w") as (_tmp, handle):
                handle.write(text)
    assert target.read_text() == "second"
    with command_outputs(overwrite=True):
        declare(target)
        with atomic_output(target, "w") as (_tmp, handle):
            handle.write("third")
    assert target.read_text() == "third"


# ================================================================ 6. one line where a traceback was


def hostile_drive(src: Path, dst: Path, case: str) -> Path:
    """A copy of ``src`` written with the mcap library's writer, its image topic made hostile: ``schema-name`` (a
    schema named foxglove.RawImage holding CompressedImage's descriptors), ``second-channel`` (a PointCloud channel
    beside the images), ``point-clouds`` (PointCloud messages instead of images), ``time-max`` (an image at log time
    2^64 - 1), ``time-int64-max`` (an image at 2^63 - 1)."""
    from mcap_protobuf.schema import build_file_descriptor_set

    cloud_schema = build_file_descriptor_set(messages.PointCloud).SerializeToString()
    cloud = messages.PointCloud(frame_id="stereo_centre", point_stride=12).SerializeToString()
    with open(dst, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        schemas: dict[tuple[str, bytes], int] = {}
        channels: dict[tuple[str, int], int] = {}

        def channel(topic: str, name: str, data: bytes) -> int:
            schema = schemas.setdefault((name, data), writer.register_schema(name, "protobuf", data)
                                        if (name, data) not in schemas else 0)
            return channels.setdefault((topic, schema), writer.register_channel(topic, "protobuf", schema)
                                       if (topic, schema) not in channels else 0)

        n = 0
        for raw in iter_raw_messages(src):
            assert raw.schema is not None
            name, schema, data, t = raw.schema.name, raw.schema.data, raw.data, raw.log_time_ns
            if raw.topic == IMAGE:
                n += 1
                if case == "schema-name":
                    name = "foxglove.RawImage"
                elif case == "point-clouds":
                    name, schema, data = "foxglove.PointCloud", cloud_schema, cloud
                elif case == "time-max" and n == 3:
                    t = 2**64 - 1
                elif case == "time-int64-max" and n == 3:
                    t = 2**63 - 1
            writer.add_message(channel(raw.topic, name, schema), log_time=t, publish_time=min(t, 2**63 - 1),
                               data=data, sequence=0)
            if case == "second-channel" and raw.topic == IMAGE and n == 2:
                writer.add_message(channel(IMAGE, "foxglove.PointCloud", cloud_schema), log_time=t + 1,
                                   publish_time=t + 1, data=cloud, sequence=0)
        for name, record in list_metadata(src).items():
            writer.add_metadata(name, record)
        writer.finish()
    return dst


CHANNEL_CASES = {  # case -> what the warning says of the message
    "schema-name": "its foxglove.RawImage schema does not parse (its foxglove.RawImage descriptors do not load",
    "time-max": "log time 18446744073709551615 ns is beyond the int64 nanoseconds",
    "time-int64-max": "no pose: its stamp ",
}
# an image topic no message of which can be read as one: the whole drive is refused, one line, before any work
TOPIC_CASES = {
    "second-channel": f"{IMAGE} carries messages of 2 types (foxglove.CompressedImage (protobuf), foxglove.PointCloud "
                      "(protobuf)): it cannot be read as one topic",
    "point-clouds": "no topic for the image role",
}


@pytest.mark.parametrize("case", list(CHANNEL_CASES))
def test_a_hostile_image_channel_is_skipped_with_a_warning_or_with_strict_one_line(drives, tmp_path, capsys, case):
    drive = hostile_drive(drives.a, tmp_path / "h.mcap", case)
    before = digest(drive, drives.b)
    capsys.readouterr()
    assert main(annotate_args(drives, drive, tmp_path / "o.vpr.mcap")) == 0
    err = capsys.readouterr().err
    assert f"warning: {drive}: {IMAGE} at " in err and CHANNEL_CASES[case] in err and "Traceback" not in err
    out_images = [r for r in iter_raw_messages(tmp_path / "o.vpr.mcap", [IMAGE])]
    assert len(out_images) == len([r for r in iter_raw_messages(drive, [IMAGE])])  # the input copied whole
    assert main(annotate_args(drives, drive, tmp_path / "s.vpr.mcap", "--strict")) == 2
    assert CHANNEL_CASES[case] in the_error(capsys.readouterr().err)
    assert not (tmp_path / "s.vpr.mcap").exists() and digest(drive, drives.b) == before


@pytest.mark.parametrize("case", list(TOPIC_CASES))
@pytest.mark.parametrize("command", ["annotate", "submap"])
def test_an_image_topic_of_other_messages_is_one_line(drives, tmp_path, capsys, case, command):
    drive = hostile_drive(drives.a, tmp_path / "h.mcap", case)
    out = tmp_path / "o.vpr.mcap"
    capsys.readouterr()
    args = annotate_args(drives, drive, out) if command == "annotate" else ["submap", str(drive), "-o", str(out)]
    assert main(args) == 2
    line = the_error(capsys.readouterr().err)
    assert line.startswith(f"error: {drive}: ") and TOPIC_CASES[case] in line
    assert not out.exists()


@pytest.mark.parametrize("case", ["schema-name", "second-channel", "point-clouds", "time-max"])
def test_view_skips_a_hostile_image_channel_with_a_warning(drives, tmp_path, capsys, case):
    pytest.importorskip("rerun")
    drive = hostile_drive(drives.a, tmp_path / "h.mcap", case)
    capsys.readouterr()
    assert main(["view", str(drive), "-o", str(tmp_path / "v.rrd")]) == 0
    err = capsys.readouterr().err
    assert f"warning: {drive}: {IMAGE} at " in err and "Traceback" not in err
    assert "1 message skipped" in err or "6 messages skipped" in err


@pytest.mark.parametrize("name, words", [
    ("x" * 300 + ".parquet", "the file name is 308 bytes long; here it may have at most"),
    ("y" * 250 + ".parquet", "the file name is 258 bytes long"),
    (os.fsdecode(b"\xff\xfe.parquet"), "the name holds bytes that are not UTF-8 text (0xff)"),
], ids=["300-characters", "over-the-room-the-partial-needs", "not-utf-8"])
def test_an_output_name_the_file_system_or_utf_8_cannot_hold_is_one_line(drives, tmp_path, capsys, name, words):
    assert main(["export", str(drives.annotated), "-o", str(tmp_path / name)]) == 2
    line = the_error(capsys.readouterr().err)
    assert words in line and "\\xff" in line if "utf" in words else words in line
    assert list(tmp_path.iterdir()) == []


def test_an_input_name_that_is_not_utf_8_is_one_line(drives, tmp_path, capsys):
    odd = tmp_path / os.fsdecode(b"drive-\xe9.vpr.mcap")
    shutil.copy(drives.annotated, odd)
    assert main(["export", str(odd), "-o", str(tmp_path / "f.parquet")]) == 2
    assert the_error(capsys.readouterr().err) == (f"error: {tmp_path}/drive-\\xe9.vpr.mcap: the name holds bytes that "
                                                  "are not UTF-8 text (0xe9); file names are recorded as UTF-8 text: "
                                                  "rename it")


@pytest.mark.parametrize("variable, value, words", [
    ("VPR_MCAP_PROGRESS_SECONDS", "abc", "expected a number, not 'abc'"),
    ("VPR_MCAP_PROGRESS_SECONDS", "0", "must be > 0, not 0.0"),
    ("VPR_MCAP_PROGRESS_SECONDS", "-1", "must be > 0, not -1.0"),
    ("VPR_MCAP_PROGRESS_SECONDS", "nan", "must be a finite number, not nan"),
    ("SOURCE_DATE_EPOCH", "yesterday", "expected an integer, not 'yesterday'"),
    ("SOURCE_DATE_EPOCH", "-5", "must be at least 0, not -5"),
])
def test_every_environment_variable_is_checked_like_an_option(drives, tmp_path, capsys, monkeypatch, variable,
                                                              value, words):
    monkeypatch.setenv(variable, value)
    assert main(["export", str(drives.annotated), "-o", str(tmp_path / "f.parquet")]) == 2
    assert the_error(capsys.readouterr().err) == f"error: ${variable}: {words}"
    assert list(tmp_path.iterdir()) == []


def test_an_empty_environment_variable_is_an_unset_one(drives, tmp_path, monkeypatch):
    for variable in ("VPR_MCAP_PROGRESS_SECONDS", "SOURCE_DATE_EPOCH", "VPR_MCAP_WEIGHTS", "XDG_CACHE_HOME"):
        monkeypatch.setenv(variable, "")
    assert main(["export", str(drives.annotated), "-o", str(tmp_path / "f.parquet"), "-q"]) == 0


@pytest.mark.parametrize("where", ["under-proc", "under-a-file"])
def test_a_cache_folder_that_cannot_be_made_is_one_line(drives, tmp_path, capsys, where):
    (tmp_path / "a-file").write_text("")
    cache = Path("/proc/vpr-mcap-nowhere/cache") if where == "under-proc" else tmp_path / "a-file" / "cache"
    args = annotate_args(drives, drives.a, tmp_path / "o.vpr.mcap")
    args[args.index("--cache-dir") + 1] = str(cache)
    assert main(args) == 2
    assert the_error(capsys.readouterr().err).startswith(f"error: {cache}: the frame cache folder cannot be made (")
    assert not (tmp_path / "o.vpr.mcap").exists()


def test_any_os_error_a_command_meets_is_one_line_naming_the_path(drives, capsys):
    assert main(["export", str(drives.annotated), "-o", "/proc/vpr-mcap-nowhere/f.parquet"]) == 2
    line = the_error(capsys.readouterr().err)
    assert line == "error: /proc/vpr-mcap-nowhere: No such file or directory"  # the path, and the system's reason


@pytest.fixture(scope="module")
def big_table(drives, tmp_path_factory) -> Path:
    """The tiny drives' table repeated as 40 000 pairs (other indexes, other times): a gbm fit of some seconds."""
    table = pq.read_table(drives.parquet)
    parts = []
    for k in range(1250):
        part = table.set_column(table.column_names.index("pair_index"), "pair_index",
                                pa.compute.add(table.column("pair_index"), k * 1000))
        parts.append(part.set_column(part.column_names.index("query_timestamp"), "query_timestamp",
                                     pa.compute.add(part.column("query_timestamp"), k)))
    path = tmp_path_factory.mktemp("big") / "big.parquet"
    pq.write_table(pa.concat_tables(parts), path)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_during_train_gbm_is_its_exit_status_and_one_line(big_table, tmp_path, signum):
    out = tmp_path / "m.json"
    for delay in (0.3, 1.0, 2.0, 3.5, 5.0):  # imports, reading, folds, the final fit
        out.unlink(missing_ok=True)  # an earlier run that finished first left its model (put back by --overwrite)
        process = subprocess.Popen([sys.executable, "-c", "from vpr_mcap.cli import run; run()", "train",
                                    str(big_table), "-o", str(out), "--method", "sift+icp", "--kind", "gbm",
                                    "--overwrite"], cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                   text=True)
        time.sleep(delay)
        process.send_signal(signum)
        _, err = process.communicate(timeout=TIMEOUT_S)
        assert "Traceback" not in err and "Exception ignored" not in err, (delay, err[-3000:])
        if process.returncode != 0:  # finished before the signal came: nothing to say
            assert process.returncode == 128 + signum, (delay, process.returncode, err[-2000:])
            kept = f"error: interrupted by {signum.name} once the command had finished; its output is complete and " \
                   "was kept"  # the signal came after the model was in place (CI, a loaded machine)
            removed = f"error: interrupted by {signum.name}; the output being written was removed"
            assert err.strip().splitlines()[-1] == (kept if out.exists() else removed), (delay, err[-2000:])
        no_partials(tmp_path)
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], list(tmp_path.iterdir())


@pytest.mark.parametrize("before", ["new", "replaced"])
def test_a_signal_once_the_output_is_in_place_keeps_it_and_says_so(drives, tmp_path, capsys, monkeypatch, before):
    """A signal that comes as the command finishes (the output renamed into place, the backup of the one it replaces
    being dropped) leaves the new output, no backup beside it, and a line that says so: it once said the output was
    removed while it stayed (CI: SIGTERM 3.5 s into train)."""
    out = tmp_path / "f.parquet"
    if before == "replaced":
        out.write_bytes(b"an earlier table")
    finish = OutputRun.finish

    def signalled_finish(self):
        os.kill(os.getpid(), signal.SIGTERM)  # held until the backups are gone, then ends the run
        finish(self)

    monkeypatch.setattr(OutputRun, "finish", signalled_finish)
    assert main(["export", str(drives.annotated), "-o", str(out), "--overwrite", "-q"]) == 128 + signal.SIGTERM
    assert the_error(capsys.readouterr().err) == ("error: interrupted by SIGTERM once the command had finished; its "
                                                  "output is complete and was kept")
    assert pq.read_table(out).num_rows == pq.read_table(drives.parquet).num_rows
    assert [p.name for p in tmp_path.iterdir()] == ["f.parquet"]  # no backup of the earlier table, no lock


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_while_the_command_still_loads_is_its_exit_status_and_one_line(signum):
    """0.15 s in, the command is still importing its modules (torch, OpenCV): before, a SIGINT there was a
    KeyboardInterrupt traceback from inside an import (seen in CI on a fresh clone)."""
    process = subprocess.Popen([sys.executable, "-c", "from vpr_mcap.cli import run; run()", "info", "/nonexistent"],
                               cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    time.sleep(0.15)
    process.send_signal(signum)
    _, err = process.communicate(timeout=TIMEOUT_S)
    assert "Traceback" not in err, err[-3000:]
    assert process.returncode == 128 + signum, (process.returncode, err)
    assert err.strip().splitlines()[-1] == f"error: interrupted by {signum.name}; the output being written was removed"


def test_an_interrupt_a_destructor_swallowed_still_ends_the_run():
    code = """
import os, signal, gc
from vpr_mcap.cli_support import Interrupted, signals_interrupt

class Slow:
    def __del__(self):  # the signal's handler runs in here: what it raises goes to sys.unraisablehook
        os.kill(os.getpid(), signal.SIGTERM)
        sum(range(100000))

with signals_interrupt():
    try:
        Slow()
        gc.collect()
        for _ in range(10_000_000):
            pass
        print("went on")
    except Interrupted as exc:
        print("interrupted", exc.signum)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.stdout.strip() == f"interrupted {int(signal.SIGTERM)}" and "Exception ignored" not in done.stderr, \
        (done.stdout, done.stderr)


def test_an_interrupt_a_library_turned_into_its_own_error_is_still_an_interrupt(capsys):
    import typer

    from vpr_mcap.cli_support import Interrupted, run_app

    app = typer.Typer()

    @app.command()
    def fit() -> None:  # what a library that wraps whatever stops it does
        try:
            raise Interrupted(signal.SIGTERM)
        except BaseException as exc:
            raise RuntimeError("fit failed") from exc

    assert run_app(app, []) == 128 + signal.SIGTERM
    assert the_error(capsys.readouterr().err) == "error: interrupted by SIGTERM; the output being written was removed"


# ================================================================ 7. smaller things


@pytest.mark.parametrize("text, key", [
    ('{"pairs": {"max_pairs": 3, "max_pairs": 4}}', "max_pairs"),
    ('{"frame_lru_size": 8, "frame_lru_size": 9}', "frame_lru_size"),
    ('{"matching": {"matcher_options": {"ratio": 0.7, "ratio": 0.9}}}', "ratio"),
], ids=["nested", "top-level", "plugin-options"])
def test_a_json_configuration_naming_a_key_twice_is_one_line_naming_it(drives, tmp_path, capsys, text, key):
    config = tmp_path / "run.json"
    config.write_text(text)
    assert main(annotate_args(drives, drives.a, tmp_path / "o.vpr.mcap", "--config", str(config))) == 2
    assert the_error(capsys.readouterr().err) == (f"error: {config}: not valid JSON: the key {key!r} is given twice "
                                                  "in one object (which one is meant?)")


def test_a_model_naming_a_key_twice_is_one_line(drives, model, tmp_path, capsys):
    text = model.read_text()
    twice = tmp_path / "m.json"
    twice.write_text(text.replace('"threshold":', '"threshold": 0.5, "threshold":', 1))
    assert main(["evaluate", str(drives.parquet), "--model", str(twice), "-o", str(tmp_path / "r")]) == 2
    assert "the key 'threshold' is given twice in one object" in the_error(capsys.readouterr().err)


@pytest.mark.parametrize("output", ["../x.vpr.mcap", "sub/../../x.vpr.mcap", "/tmp/vpr-mcap-elsewhere.vpr.mcap"],
                         ids=["dotdot", "dotdot-deeper", "absolute-elsewhere"])
def test_a_batch_row_writing_outside_its_output_folder_is_refused(drives, tmp_path, capsys, output):
    manifest = tmp_path / "jobs.csv"
    manifest.write_text(f"query,reference,output\n{drives.a},{drives.b},{output}\n")
    (tmp_path / "out").mkdir()
    assert main(["batch", str(manifest), "-o", str(tmp_path / "out")]) == 2
    assert the_error(capsys.readouterr().err) == (f"error: {manifest}:2: output {output!r} lies outside the output "
                                                  f"folder {tmp_path / 'out'}: a row's output goes into it (give -o a "
                                                  "folder that holds them all)")
    assert not (tmp_path / "x.vpr.mcap").exists() and not Path("/tmp/vpr-mcap-elsewhere.vpr.mcap").exists()


def test_a_batch_row_inside_its_output_folder_is_read(drives, tmp_path):
    from vpr_mcap.annotate.batch import read_manifest

    manifest = tmp_path / "jobs.csv"
    manifest.write_text(f"query,reference,output\n{drives.a},{drives.b},sub/../x.vpr.mcap\n")
    (rows,) = read_manifest(manifest, tmp_path / "out")
    assert rows.output == (tmp_path / "out" / "x.vpr.mcap").resolve()


def png_with_bad_text_chunk(rgb: np.ndarray) -> bytes:
    """A PNG of ``rgb`` with a tEXt chunk whose CRC is wrong: libpng decodes it and prints a warning on stderr."""
    data = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes()
    bad = struct.pack(">I", 3) + b"tEXta\x00b" + struct.pack(">I", 0)
    return data[:33] + bad + data[33:]


def test_a_damaged_png_is_skipped_naming_the_file_topic_and_time_with_nothing_raw_on_stderr(drives, tmp_path, capfd):
    times: list[int] = []

    def damage(i, raw, m):
        if i != 2:
            return None
        times.append(raw.log_time_ns)
        pixels = decode_image(m)
        return [with_data(raw, messages.CompressedImage(frame_id=m.frame_id, format="png", timestamp=m.timestamp,
                                                        data=png_with_bad_text_chunk(pixels)))]

    drive = tampered(drives.a, tmp_path / "a.mcap", {IMAGE: damage})
    capfd.readouterr()
    assert main(annotate_args(drives, drive, tmp_path / "o.vpr.mcap")) == 0
    err = capfd.readouterr().err  # the process's file descriptor 2: what libpng would print there too
    assert (f"warning: {drive}: {IMAGE} at {times[0]} ns: damaged 'png' image: CRC error in its 'tEXt' chunk at byte "
            "33; skipped") in err
    assert "libpng" not in err


@pytest.mark.parametrize("case", ["extraneous-bytes", "truncated"])
def test_libjpeg_never_prints_raw_on_stderr(capfd, case):
    rgb = (np.arange(48 * 64 * 3) % 251).astype(np.uint8).reshape(48, 64, 3)
    data = encode_image(rgb, 1, "cam", lossless=False).data
    data = data[:-2] + b"\x00\x00\x00" + data[-2:] if case == "extraneous-bytes" else data[: len(data) * 2 // 3]
    capfd.readouterr()
    try:
        pixels = decode_image(messages.CompressedImage(data=data, format="jpeg"))
        assert pixels.shape == (48, 64, 3)
    except UnusableMessage as exc:
        assert "cannot decode 'jpeg' image" in str(exc)
    err = capfd.readouterr().err
    assert "JPEG" not in err and "Corrupt" not in err and "Premature" not in err, err


@pytest.mark.parametrize("mode", ["RGB", "RGBA", "L", "LA", "P", "1"])
def test_a_png_decodes_to_the_pixels_opencv_gives_in_every_mode_pillow_decodes(mode):
    from PIL import Image

    rgb = (np.random.default_rng(3).random((30, 40, 3)) * 255).astype(np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(rgb).convert(mode).save(buffer, "PNG")
    data = buffer.getvalue()
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert bgr is not None
    opencv = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    assert np.array_equal(decode_image(messages.CompressedImage(data=data, format="png")), opencv)


def test_an_image_at_int64_max_is_warned_not_silently_dropped(drives, tmp_path, capsys):
    drive = hostile_drive(drives.a, tmp_path / "h.mcap", "time-int64-max")
    assert main(["submap", str(drive), "-o", str(tmp_path / "s.mcap")]) == 0
    err = capsys.readouterr().err
    assert (f"warning: {drive}: {IMAGE} at {2**63 - 1} ns: no pose: its stamp "
            in err)
    assert "1 message skipped" in err.strip().splitlines()[-1]


def test_the_checks_leave_a_clean_run_as_it_was(drives, tmp_path):
    """The checks change nothing for good inputs: export of the clean file gives the clean table, every pair once,
    and every input it read is unchanged."""
    before = sha(drives.annotated)
    out = tmp_path / "f.parquet"
    assert main(["export", str(drives.annotated), "-o", str(out), "--list-name", "tiny", "-q"]) == 0
    table = pq.read_table(out)
    assert table.drop(["source"]).equals(pq.read_table(drives.parquet).drop(["source"]))
    keys = list(zip(*(table.column(c).to_pylist() for c in ("pair_list", "pair_index", "method")), strict=True))
    assert len(keys) == len(set(keys)) > 0 and sha(drives.annotated) == before
