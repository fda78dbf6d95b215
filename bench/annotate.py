"""Benchmark what a user runs: ``vpr-mcap annotate`` as a whole process from cold caches, this tree beside the code
of earlier commits (their own ``git worktree``, run with PYTHONPATH pointing there), then the pair pass alone.

    python -m bench.annotate [--baselines be6b7a3,ea4ee8b] [--frames 12] [--size 640x480] [--max-pairs 16]
                             [--repeat 2] [--variants default,workers1,bf16] [--skip-steps] [--steps-repeat 3]
                             [--demo-frames 40] [--skip-demo]

1. End to end, cold caches: two synthetic drives (the demo's street by day and by night 2 m to the side,
   ``--frames`` each at ``--size``), ``vpr-mcap annotate night --reference day --matcher aliked-lightglue
   --max-pairs N`` with a new, empty frame cache each run, every code in turns (ABCABC, so the machine's load
   falls on all alike). Each baseline commit is checked out with ``git worktree add --detach`` into a temporary
   folder and removed after; every run imports ``vpr_mcap`` from its own folder (``python -P``, checked
   before the runs). This tree runs as its ``--variants``: ``default`` (no option), ``workers1``
   (``--workers 1``: inline, torch on every core, the serial reference) and ``bf16`` (``--precision bf16``).
   Reports the wall time of the whole process (imports, model loads, both passes, writing), its CPU seconds
   (and of them the system seconds, with the minor page faults: what freshly mapped memory costs), the ratio
   to each baseline and the 1-minute load average before each run.
2. The pair pass alone: the same runs again on their now warm caches (no frame is extracted).
3. Agreement: Spearman rank correlation of the per-pair match counts (LightGlue's raw matches, and after
   RANSAC) of every run against each baseline's, and the mean relative change of the raw count.
4. Steps, in this process (the dominant ones, one frame or pair at a time, the real RobotCar pair at
   640x400 as in the cost model): ALIKED per frame (the package's forward, ours), LightGlue per pair (the
   package's module, our forward in fp32 and bf16; the default budget and at most 1024 keypoints), at 1
   torch thread and at all cores: CPU seconds (on a shared machine a call's wall time is mostly the other
   jobs' share of the cores), GFLOP counted from the operators' shapes (matrix products, convolutions,
   attention; gathers and elementwise work are not counted) and the GFLOP per CPU second as a share of one
   core's peak (a large matrix product at 1 thread, same precision).
5. The demo with fp32 and bf16 (``--skip-demo`` to leave out): AP and R@100P of every method.

Prints markdown. The machine is shared: read the ratios of one run beside its load column.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from scipy.stats import spearmanr

from vpr_mcap.choices import Condition, Precision
from vpr_mcap.io.plugins import convert
from vpr_mcap.learn.export import iter_pair_features
from vpr_mcap.matching import MatchingConfig
from vpr_mcap.matching.preprocess import resize
from vpr_mcap.matching.runtime import native_bf16
from vpr_mcap.timing import Timer
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

from .timing import best_seconds

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("VPR_MCAP_SHARED", ROOT.parent / "shared"))  # as tests/shared_data.py finds it
FRAMES = SHARED / "data" / "robotcar_frames"
K = np.array([[983.044, 0, 643.646], [0, 983.044, 493.378], [0, 0, 1]])
METHOD = "aliked-lightglue"
VARIANTS = {"default": [], "workers1": ["--workers", "1"], "bf16": ["--precision", "bf16"]}
CLI = "import sys; sys.argv[0] = 'vpr-mcap'; from vpr_mcap.cli import run; run()"


def markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


# ------------------------------------------------------------------------------------------ the runs


@dataclass
class Code:
    """One code to run: a label, the folder its ``vpr_mcap`` is imported from, extra annotate options."""

    label: str
    tree: Path
    options: list[str] = field(default_factory=list)
    cold: list[Run] = field(default_factory=list)
    warm: list[Run] = field(default_factory=list)


@dataclass
class Run:
    wall_s: float
    cpu_s: float
    system_s: float  # of cpu_s, in the kernel (page faults: vpr_mcap/memory.py)
    faults: int  # minor page faults of the process
    load: float
    output: Path
    pairs_s: float  # annotate's own "pairs" seconds (work time of the pair pass), from its summary line


@contextlib.contextmanager
def worktree(commit: str, root: Path) -> Iterator[Path]:
    """``commit`` checked out (detached) into a folder under ``root``, removed afterwards."""
    path = root / f"tree-{commit}"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "--quiet", str(path), commit], check=True)
    try:
        yield path
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(path)], check=False)


def this_tree_label() -> str:
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return f"{head}{'+changes' if dirty else ''} (this tree)"


def check_imports_from(code: Code) -> None:
    """The code a run of ``code`` imports is the one in its folder (``-P``: not the current directory's)."""
    out = subprocess.run([sys.executable, "-P", "-c", "import vpr_mcap; print(vpr_mcap.__file__)"], cwd=code.tree,
                         env={**os.environ, "PYTHONPATH": str(code.tree)}, capture_output=True, text=True, check=True)
    if not Path(out.stdout.strip()).resolve().is_relative_to(code.tree.resolve()):
        raise RuntimeError(f"{code.label} would import {out.stdout.strip()}, not the code in {code.tree}")


def run_annotate(code: Code, query: Path, reference: Path, out: Path, cache: Path, max_pairs: int) -> Run:
    """One ``vpr-mcap annotate`` process of ``code``: wall and CPU seconds (user + system) as the shell would see."""
    env = {**os.environ, "PYTHONPATH": str(code.tree)}
    args = [sys.executable, "-P", "-c", CLI, "annotate", str(query), "--reference", str(reference), "-o", str(out),
            "--matcher", METHOD, "--max-pairs", str(max_pairs), "--cache-dir", str(cache), *code.options]
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with Timer() as timer:
        proc = subprocess.run(args, env=env, capture_output=True, text=True, cwd=code.tree)
    wall = timer.seconds
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{code.label}: annotate failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    found = re.search(r"pairs ([\d.]+) s", " ".join((proc.stdout + proc.stderr).split()))
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return Run(wall, cpu, after.ru_stime - before.ru_stime, after.ru_minflt - before.ru_minflt, load, out,
               float(found.group(1)) if found else math.nan)


def drives(root: Path, frames: int, size: tuple[int, int]) -> tuple[Path, Path]:
    """The demo's street: a day traversal and a night one 2 m to the side, converted."""
    out = []
    for name, seed, condition, offset in (("day", 1, Condition.DAY, 0.0), ("night", 2, Condition.NIGHT, 2.0)):
        folder = write_traversal(root / name, SynthConfig(frames=frames, condition=condition, seed=seed,
                                                          lateral_offset=offset, image_size=size))
        out.append(root / f"{name}.mcap")
        convert(folder, out[-1])
    return out[0], out[1]


def per_pair(path: Path) -> dict[tuple[int, int], tuple[int, int]]:
    """(query, reference) -> (raw matches, matches after RANSAC) of an annotated file."""
    return {(m.query_timestamp, m.reference_timestamp): (m.n_matches_raw, m.n_matches_ransac)
            for m in iter_pair_features(path)}


def end_to_end(args: argparse.Namespace, root: Path, codes: list[Code], baselines: list[Code]) -> str:
    w, h = (int(v) for v in args.size.split("x"))
    size = (w, h)
    day, night = drives(root / "drives", args.frames, size)
    for c in codes:
        check_imports_from(c)
    for r in range(args.repeat):
        for c in codes:
            tag = f"{re.sub(r'[^A-Za-z0-9]+', '-', c.label)}-{r}"
            c.cold.append(run_annotate(c, night, day, root / f"{tag}.vpr.mcap", root / f"cache-{tag}", args.max_pairs))
            print(f"  cold {c.label}: {c.cold[-1].wall_s:.1f} s (load {c.cold[-1].load:.1f})", file=sys.stderr)
    for c in codes:  # the pair pass alone: the last cold run's cache, warm
        tag = f"{re.sub(r'[^A-Za-z0-9]+', '-', c.label)}-{args.repeat - 1}"
        c.warm.append(run_annotate(c, night, day, root / f"{tag}-warm.vpr.mcap", root / f"cache-{tag}",
                                   args.max_pairs))
        print(f"  warm {c.label}: {c.warm[-1].wall_s:.1f} s (load {c.warm[-1].load:.1f})", file=sys.stderr)
    counts = {c.label: per_pair(c.cold[-1].output) for c in codes}
    n_pairs = len(counts[codes[0].label])

    def table(runs: Callable[[Code], list[Run]], extra: Callable[[Code], list[str]], extra_header: list[str]) -> str:
        rows = []
        for c in codes:
            best = min(r.wall_s for r in runs(c))
            ratios = [f"{min(r.wall_s for r in runs(b)) / best:.2f}x" for b in baselines]
            rows.append([c.label, " ".join(c.options) or "-", " / ".join(f"{r.wall_s:.1f}" for r in runs(c)),
                         f"{best:.1f}", f"{min(r.cpu_s for r in runs(c)):.1f}",
                         f"{min(r.system_s for r in runs(c)):.1f}", f"{min(r.faults for r in runs(c)) / 1e6:.2f} M",
                         *ratios, *extra(c), " / ".join(f"{r.load:.1f}" for r in runs(c))])
        return markdown(["code", "options", "wall s (each turn)", "best wall s", "CPU s", "of it system s",
                         "page faults", *[f"vs {b.label}" for b in baselines], *extra_header, "load before each"],
                        rows)

    agreement = []
    for c in codes:
        for b in baselines:
            keys = sorted(counts[b.label])
            if sorted(counts[c.label]) != keys:
                agreement.append([c.label, b.label, "other pairs", "", ""])
                continue
            raw = spearmanr([counts[b.label][k][0] for k in keys], [counts[c.label][k][0] for k in keys]).statistic  # pyright: ignore[reportAttributeAccessIssue]  # scipy stub: a tuple
            kept = spearmanr([counts[b.label][k][1] for k in keys], [counts[c.label][k][1] for k in keys]).statistic  # pyright: ignore[reportAttributeAccessIssue]  # scipy stub: a tuple
            change = np.mean([abs(counts[c.label][k][0] - counts[b.label][k][0]) / max(counts[b.label][k][0], 1)
                              for k in keys])
            agreement.append([c.label, b.label, f"{raw:.3f}", f"{kept:.3f}", f"{100 * change:.1f} %"])
    head = (f"{args.frames}-frame night and day drives at {args.size}, {n_pairs} pairs, `annotate --matcher {METHOD} "
            f"--max-pairs {args.max_pairs}`, each a new process; {os.cpu_count()} cores")
    return "\n\n".join([
        f"**End to end, cold caches** ({head}; best of {args.repeat} turns)",
        table(lambda c: c.cold, lambda c: [], []),
        "**The pair pass alone** (the same command again on each run's warm cache: no frame extracted; "
        "annotate's own pair-pass seconds are its jobs' work time, summed over its workers)",
        table(lambda c: c.warm, lambda c: [f"{c.warm[-1].pairs_s:.1f}"], ["annotate's pairs s"]),
        "**Agreement of the per-pair match counts** (Spearman rank correlation over the pairs)",
        markdown(["code", "against", "raw matches", "after RANSAC", "mean abs. change of raw matches"], agreement),
    ])


# ------------------------------------------------------------------------------------------ the steps


def register_flop_formulas() -> None:
    """FLOPs for torch's counter of the CPU flash-attention kernel (it counts only CUDA's: 2 L S (E + Ev) per
    head) and of torchvision's deformable convolution (the package's ALIKED: 2 per multiply-add of its kernel)."""
    from torch.utils.flop_counter import register_flop_formula

    @register_flop_formula(torch.ops.aten._scaled_dot_product_flash_attention_for_cpu)
    def _attention(q_shape, k_shape, v_shape, *args, out_shape=None, **kwargs) -> int:
        *batch, length, dim = q_shape
        return 2 * math.prod(batch) * length * k_shape[-2] * (dim + v_shape[-1])

    import torchvision  # noqa: F401  (registers its operators)

    @register_flop_formula(torch.ops.torchvision.deform_conv2d)
    def _deform(input_shape, weight_shape, offset_shape, *args, out_shape=None, **kwargs) -> int:
        assert out_shape is not None  # torch.utils.flop_counter passes it
        return 2 * math.prod(out_shape) * math.prod(weight_shape[1:])


def gflop(fn: Callable[[], object]) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops() / 1e9


def peak_gflops(dtype: torch.dtype, repeat: int) -> float:
    """GFLOP per CPU second of a 2048^3 matrix product at 1 torch thread: one core's reachable peak."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    a, b = torch.randn(2048, 2048, dtype=dtype), torch.randn(2048, 2048, dtype=dtype)
    _ = a @ b  # warm-up
    seconds = best_seconds(lambda: a @ b, max(repeat, 3), time.process_time)
    torch.set_num_threads(threads)
    return 2 * 2048 ** 3 / seconds / 1e9


def real_frames(side: int) -> list[np.ndarray]:
    """The two real RobotCar frames (RGB, 1280x800 as stored), longer side ``side``."""
    # cv2.imread returns None only for a file that is not there: FRAMES are the shared copies
    return [resize(np.ascontiguousarray(cv2.imread(str(FRAMES / n))[:, :, ::-1]), K, side)[0]  # pyright: ignore[reportOptionalSubscript]
            for n in ("day0.jpg", "day1.jpg")]


def steps(args: argparse.Namespace) -> str:
    from vpr_mcap.matching import get_method

    register_flop_formulas()
    images = real_frames(640)
    cores = os.cpu_count() or 1
    peak = {torch.float32: peak_gflops(torch.float32, args.steps_repeat),
            torch.bfloat16: peak_gflops(torch.bfloat16, args.steps_repeat)}
    rows = []
    for threads in sorted({1, cores}):
        torch.set_num_threads(threads)

        def row(step: str, fn: Callable[[], object], dtype: torch.dtype = torch.float32, base: float | None = None,
                threads: int = threads):
            seconds = best_seconds(fn, args.steps_repeat, time.process_time)
            work = gflop(fn)
            rate = work / seconds
            rows.append([str(threads), step, f"{seconds:.3f}", f"{base / seconds:.2f}x" if base else "",
                         f"{work:.2f}", f"{rate:.1f}", f"{100 * rate / peak[dtype]:.0f} %"])
            return seconds

        package = get_method(METHOD, {"fast": False}, runtime={"device": "cpu"})
        ours = get_method(METHOD, runtime={"device": "cpu"})
        base = row("ALIKED, the package's forward, 640x400 frame", lambda package=package: package.extract(images[0]))
        row("ALIKED, ours (default)", lambda ours=ours: ours.extract(images[0]), base=base)
        for budget in (None, 1024):
            options = {} if budget is None else {"max_keypoints": budget}
            method = get_method(METHOD, options, runtime={"device": "cpu"})
            feats = [method.extract(im) for im in images]
            label = f"{len(feats[0])}+{len(feats[1])} keypoints"
            pkg = get_method(METHOD, {**options, "fast": False}, runtime={"device": "cpu"})
            torch.backends.cuda.enable_flash_sdp(True)  # the package switches it off when built with flash=False
            base = row(f"LightGlue, the package's module (fused cross-attention: ea4ee8b), {label}",
                       lambda pkg=pkg, feats=feats: pkg.match(*feats))
            row("LightGlue, ours fp32 (default)", lambda method=method, feats=feats: method.match(*feats), base=base)
            bf16 = get_method(METHOD, options, runtime={"device": "cpu", "precision": "bf16"})
            row("LightGlue, ours bf16 (--precision bf16)", lambda bf16=bf16, feats=feats: bf16.match(*feats),
                torch.bfloat16, base=base)
    torch.set_num_threads(cores)
    head = ("**Steps** (the real RobotCar pair, bonnet cut, 640x400; LightGlue on ALIKED's features at the default "
            f"budget and at 1024 keypoints; CPU seconds of this process, best of {args.steps_repeat}; % of peak = "
            "counted GFLOP per CPU second over one core's peak, a 2048^3 matrix product at 1 thread: fp32 "
            f"{peak[torch.float32]:.0f}, bf16 {peak[torch.bfloat16]:.0f} GFLOP per CPU second)")
    return head + "\n\n" + markdown(["torch threads", "step", "CPU s", "vs the package", "GFLOP",
                                     "GFLOP per CPU s", "% of one core's peak"], rows)


def demo_section(args: argparse.Namespace, root: Path) -> str:
    from vpr_mcap.demo import TEST_LIST, DemoConfig, run_demo

    rows = {}
    for precision in ("fp32", "bf16"):
        result = run_demo(root / "demo", DemoConfig(
            frames=args.demo_frames, matching=MatchingConfig(matcher=METHOD, precision=Precision(precision))))
        for r in result.evaluation.results[TEST_LIST]:
            rows.setdefault(r.method, {})[precision] = r.scores
    table = [[m, f"{100 * s['fp32'].ap:.1f}", f"{100 * s['bf16'].ap:.1f}", f"{100 * s['fp32'].r_at_100p:.1f}",
              f"{100 * s['bf16'].r_at_100p:.1f}"] for m, s in rows.items()]
    return (f"**The demo** ({args.demo_frames} frames per drive at 320x240, held-out pairs)\n\n"
            + markdown(["method", "AP fp32", "AP bf16", "R@100P fp32", "R@100P bf16"], table))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--baselines", default="be6b7a3,ea4ee8b", help="commits to run beside this tree ('' for none)")
    ap.add_argument("--variants", default="default,workers1,bf16", help=f"this tree's runs: {', '.join(VARIANTS)}")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--max-pairs", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--steps-repeat", type=int, default=3)
    ap.add_argument("--demo-frames", type=int, default=40)
    ap.add_argument("--skip-e2e", action="store_true")
    ap.add_argument("--skip-steps", action="store_true")
    ap.add_argument("--skip-demo", action="store_true")
    args = ap.parse_args(argv)
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, native "
          f"bf16: {native_bf16(torch.device('cpu'))}, CUDA: {torch.cuda.is_available()}; load average "
          f"{' '.join(f'{v:.1f}' for v in os.getloadavg())} at the start\n", flush=True)
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        root = Path(tmp)
        if not args.skip_e2e:
            commits = [c for c in args.baselines.split(",") if c]
            baselines = [Code(c, stack.enter_context(worktree(c, root))) for c in commits]
            mine = [Code(f"{this_tree_label()}" + ("" if v == "default" else f" {v}"), ROOT, VARIANTS[v])
                    for v in args.variants.split(",") if v]
            print(end_to_end(args, root, baselines + mine, baselines) + "\n", flush=True)
        if not args.skip_steps:
            print(steps(args) + "\n", flush=True)
        if not args.skip_demo:
            print(demo_section(args, root) + "\n", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
