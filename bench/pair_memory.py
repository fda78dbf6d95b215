"""Peak memory of ``vpr-mcap annotate`` against the length of its pair list: the previous commit and this tree.

    python -m bench.pair_memory [--previous REV] [--query-frames 20] [--reference-frames 5000] [--lines 100000]
                                [--size 128x96] [--cap-gib 5] [--workdir DIR] [--trees previous,this]

Two synthetic drives (``--size`` px, frames 0.5 m apart) and a CSV pair list of ``--lines`` lines, every
reference frame paired with each query frame in turn (so each query frame has ``--reference-frames`` pairs:
the worst case for what is held per query frame; a list longer than query x reference frames starts again,
repeating pairs, as a long list over a short drive does), then ``annotate --matcher sift --pairs`` as a whole
process for the previous commit (``git archive REV``, default ``main``) and for this tree, in turns, each with
its own cold frame cache. Peak RSS is the child's ``ru_maxrss``; a run whose RSS passes ``--cap-gib`` is
killed there (the machine is shared) and reported as such. Prints a markdown table. ``--workdir`` keeps the
drives and the list there and reuses them on the next run (building 5,000 frames takes minutes);
``--trees`` runs only some of the two.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from vpr_mcap.io.index import topic_log_times
from vpr_mcap.io.plugins import convert
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

ROOT = Path(__file__).resolve().parents[1]


def drives(root: Path, query_frames: int, reference_frames: int, size: tuple[int, int]) -> tuple[Path, Path]:
    out = []
    for name, frames, seed, offset in (("q", query_frames, 1, 0.0), ("r", reference_frames, 3, 0.5)):
        folder = write_traversal(root / "src" / name, SynthConfig(frames=frames, seed=seed, lateral_offset=offset,
                                                                  image_size=size, camera_hz=16.0, margin_m=10.0))
        convert(folder, root / f"{name}.mcap")
        out.append(root / f"{name}.mcap")
    return out[0], out[1]


def pair_list(path: Path, query: Path, reference: Path, lines: int) -> int:
    """``lines`` pairs, query frame by query frame (again from the first when the drives run out); returns how
    many of them are distinct."""
    q, r = topic_log_times(query, "/stereo/centre/image"), topic_log_times(reference, "/stereo/centre/image")
    with open(path, "w") as f:
        f.write("query_timestamp,reference_timestamp\n")
        for k in range(lines):
            f.write(f"{q[k // len(r) % len(q)]},{r[k % len(r)]}\n")
    return min(lines, len(q) * len(r))


def tree_of(rev: str, into: Path) -> Path:
    """The files of commit ``rev`` (``git archive``), for its real code."""
    into.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def rss_bytes(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except FileNotFoundError:
        pass
    return 0


def run(tree: Path, args: list[str], cap: int) -> tuple[int, float, int, bool]:
    """(exit status, wall s, peak RSS bytes, killed at the cap) of ``vpr-mcap ARGS`` with ``tree`` first."""
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    start = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-c", "import sys; from vpr_mcap.cli import run; sys.argv[0] = "
                              "'vpr-mcap'; run()", *args], env=env, cwd=tree, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
    killed = False
    while True:
        pid, status, usage = os.wait4(child.pid, os.WNOHANG)  # reaps it here, with its resource usage
        if pid:
            break
        if not killed and rss_bytes(child.pid) > cap:
            os.kill(child.pid, signal.SIGKILL)
            killed = True
        time.sleep(0.2)
    child.returncode = os.waitstatus_to_exitcode(status)
    assert child.stderr is not None  # started with stderr=PIPE
    err = child.stderr.read().decode(errors="replace").strip().splitlines()
    if err and not killed:
        print(f"  ({tree.name}) {err[-1][:200]}", file=sys.stderr)
    return child.returncode, time.perf_counter() - start, usage.ru_maxrss * 1024, killed


def main() -> None:
    p = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    p.add_argument("--previous", default="main")
    p.add_argument("--query-frames", type=int, default=20)
    p.add_argument("--reference-frames", type=int, default=5000)
    p.add_argument("--lines", type=int, default=100_000)
    p.add_argument("--size", default="128x96", help="WxH of the synthetic cameras")
    p.add_argument("--cap-gib", type=float, default=5.0)
    p.add_argument("--workdir", type=Path, default=None, help="keep (and reuse) the drives and the list here")
    p.add_argument("--trees", default="previous,this", help="which code to run: previous, this or both")
    a = p.parse_args()
    cap = int(a.cap_gib * 2**30)
    with tempfile.TemporaryDirectory(prefix="pair-memory-") as tmp:
        root = a.workdir or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        width, height = (int(v) for v in a.size.split("x"))
        if (root / "q.mcap").exists() and (root / "r.mcap").exists():
            query, reference = root / "q.mcap", root / "r.mcap"
        else:
            query, reference = drives(root, a.query_frames, a.reference_frames, (width, height))
        distinct = pair_list(root / "pairs.csv", query, reference, a.lines)
        print(f"{a.query_frames} query and {a.reference_frames} reference frames of {a.size} px, a list of {a.lines} "
              f"lines ({distinct} distinct pairs; {a.lines // a.query_frames} lines on each query frame), made in "
              f"{time.perf_counter() - t0:.0f} s; load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores\n")
        wanted = set(a.trees.split(","))
        trees = {}
        if "previous" in wanted:
            trees[f"previous ({a.previous})"] = tree_of(a.previous, Path(tmp) / "previous")
        if "this" in wanted:
            trees["this tree"] = ROOT
        print("| code | lines | exit | peak RSS | wall |\n|---|---:|---:|---:|---:|")
        for name, tree in trees.items():
            out = Path(tmp) / f"{tree.name}.vpr.mcap"
            args = ["annotate", str(query), "--reference", str(reference), "-o", str(out), "--pairs",
                    str(root / "pairs.csv"), "--matcher", "sift", "--cache-dir", str(Path(tmp) / f"cache-{tree.name}"),
                    "--positive-radius", "3", "--negative-radius", "10", "-q"]
            code, wall, peak, killed = run(tree, args, cap)
            rss = f"> {a.cap_gib:g} GiB (killed)" if killed else f"{peak / 2**30:.2f} GiB"
            print(f"| {name} | {a.lines} | {'-' if killed else code} | {rss} | {wall:.0f} s |", flush=True)


if __name__ == "__main__":
    main()
