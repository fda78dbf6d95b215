"""What annotate reads and how its output plays back: reads per input, chunk overlap, hidden messages.

    python -m bench.playback [--frames 30] [--matcher sift] [--no-verify]

Annotates a synthetic day drive against a night drive (the demo's pair settings) and prints:
1. per input: how often it was opened, bytes read from it (every ``open`` of the file counted), and bytes
   read over its size (``--no-verify``: without the integrity check's own read of every file);
2. the output's chunks: how many, how many overlap another one in time, how often time goes backwards for
   a reader streaming the file in write order, and what ``rerun mcap info`` says (when installed);
3. per ``/vpr`` topic: messages, distinct log times and hidden messages (messages minus distinct times:
   a viewer shows one message per topic per instant, so the others are never seen).
"""

from __future__ import annotations

import argparse
import builtins
import contextlib
import importlib.util
import shutil
import subprocess
import tempfile
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from vpr_mcap.annotate import AnnotateConfig, annotate
from vpr_mcap.choices import Condition
from vpr_mcap.demo import DemoConfig
from vpr_mcap.io.integrity import verification
from vpr_mcap.io.plugins import convert
from vpr_mcap.io.reader import open_reader
from vpr_mcap.matching import MatchingConfig
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal


def rerun_cli() -> Path | None:
    """The ``rerun`` command: on the PATH, else in the bin folder of the environment rerun-sdk is installed in."""
    if found := shutil.which("rerun"):
        return Path(found)
    spec = importlib.util.find_spec("rerun")
    candidate = Path(spec.origin).parents[4] / "bin" / "rerun" if spec and spec.origin else None
    return candidate if candidate is not None and candidate.is_file() else None


class CountingFile:
    """A binary file that adds the bytes read from it to a counter."""

    def __init__(self, handle, counter: Counter, key: str) -> None:
        self._handle, self._counter, self._key = handle, counter, key

    def read(self, *args):
        data = self._handle.read(*args)
        self._counter[self._key] += len(data)
        return data

    def readinto(self, buffer):
        n = self._handle.readinto(buffer)
        self._counter[self._key] += n or 0
        return n

    def __getattr__(self, name):
        return getattr(self._handle, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._handle.close()
        return False

    def __iter__(self):
        return iter(self._handle)


@contextlib.contextmanager
def counting_reads(paths: dict[str, Path]) -> Iterator[tuple[Counter, Counter]]:
    """Within the block, every ``open`` of one of ``paths`` (by name) is counted: (opens, bytes read)."""
    opens, read = Counter(), Counter()
    names = {str(p.resolve()): name for name, p in paths.items()}
    real_open = builtins.open

    def counting_open(file, mode="r", *args, **kwargs):
        handle = real_open(file, mode, *args, **kwargs)
        key = names.get(str(Path(file).resolve())) if isinstance(file, (str, Path)) else None
        if key is None or "r" not in mode:
            return handle
        opens[key] += 1
        return CountingFile(handle, read, key)

    builtins.open = counting_open
    try:
        yield opens, read
    finally:
        builtins.open = real_open


def chunk_report(path: Path) -> dict[str, int]:
    """Chunks, chunks overlapping another in time, and messages stored after a later one (write order)."""
    with open_reader(path) as reader:
        summary = reader.get_summary()
        assert summary is not None, path  # annotate's output is indexed
        chunks = sorted((c.message_start_time, c.message_end_time) for c in summary.chunk_indexes)
        backwards, latest = 0, None
        for _schema, _channel, message in reader.iter_messages(log_time_order=False):
            if latest is not None and message.log_time < latest:
                backwards += 1
            latest = message.log_time if latest is None else max(latest, message.log_time)
    overlapping = sum(any(a < e and s < b for j, (s, e) in enumerate(chunks) if j != i)
                      for i, (a, b) in enumerate(chunks))
    return {"chunks": len(chunks), "overlapping": overlapping, "backwards": backwards}


def hidden_messages(path: Path) -> dict[str, tuple[int, int]]:
    """Per /vpr topic: (messages, distinct log times)."""
    times: dict[str, list[int]] = {}
    with open_reader(path) as reader:
        for _schema, channel, message in reader.iter_messages():
            if channel.topic.startswith("/vpr/"):
                times.setdefault(channel.topic, []).append(message.log_time)
    return {topic: (len(t), len(set(t))) for topic, t in sorted(times.items())}


def rerun_overlap(path: Path) -> str:
    """The 'Overlapping time ranges' line of ``rerun mcap info``, or why there is none."""
    rerun = rerun_cli()
    if rerun is None:
        return "rerun not installed"
    out = subprocess.run([str(rerun), "mcap", "info", str(path)], capture_output=True, text=True, timeout=300)
    lines = [ln.strip() for ln in out.stdout.splitlines() if "Overlapping" in ln]
    return lines[0] if lines else f"no overlap line (exit {out.returncode})"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--matcher", default="sift")
    parser.add_argument("--no-verify", action="store_true", help="turn the CRC checks of the inputs off")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        demo = DemoConfig(frames=args.frames)
        drives = {}
        for name, seed, condition, offset in (("day", demo.day_seed, "day", 0.0),
                                              ("night", demo.night_seed, "night", demo.night_lateral_offset_m)):
            folder = write_traversal(root / "src", SynthConfig(frames=args.frames, condition=Condition(condition),
                                                               seed=seed, lateral_offset=offset))
            drives[name] = root / f"{name}.mcap"
            convert(folder, drives[name])
        out = root / "day.vpr.mcap"
        cfg = AnnotateConfig(matching=MatchingConfig(matcher=args.matcher, detector="none"), pairs=demo.pairs,
                             cache_dir=root / "cache")
        with counting_reads(drives) as (opens, read), verification(not args.no_verify):
            report = annotate(drives["day"], out, drives["night"], config=cfg)
        print(f"{report.n_pairs} pairs over {report.n_frames} frames, {args.frames}-frame drives, {args.matcher}\n")
        print("| input | opens | MB read | read / size |\n|---|---:|---:|---:|")
        for name, path in drives.items():
            size = path.stat().st_size
            print(f"| {name} | {opens[name]} | {read[name] / 1e6:.1f} | {read[name] / size:.2f} |")
        c = chunk_report(out)
        print(f"\noutput: {c['chunks']} chunks, {c['overlapping']} overlap another in time, {c['backwards']} messages "
              f"stored after a later one; rerun mcap info: {rerun_overlap(out)}\n")
        print("| topic | messages | distinct log times | hidden |\n|---|---:|---:|---:|")
        for topic, (n, distinct) in hidden_messages(out).items():
            print(f"| {topic} | {n} | {distinct} | {n - distinct} |")


if __name__ == "__main__":
    main()
