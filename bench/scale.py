"""The cost model of annotate (issue 11 §3-4): seconds per frame and per pair, and what more workers buy.

    python -m bench.scale [--repeat 2] [--methods sift,orb,aliked-lightglue,...] [--budgets 1024,2048,4096]
                          [--pool-frames 8] [--pool-pairs 12] [--pool-keypoints 1024] [--no-ray]
                          [--skip-costs] [--skip-pool]

1. **Costs**, on the two real RobotCar frames (1280x960; the pipeline crops the bonnet, so the matcher sees
   1280x800, or 640x400 at ``--max-side 640``): per frame, ``FrameMatchingStage.process_frame`` (crop,
   resize, extract; no detector) at the largest budget; per pair, ``match_frames`` (match, dynamic filter,
   RANSAC) on the same features cut to each keypoint budget (top-k by score, as a budget would). ALIKED
   runs with detection threshold 0, so the budget is the keypoint count; SuperPoint+SuperGlue with random
   weights (the official ones are not downloadable here), which fill the budget too: its times are real
   for that many keypoints. Torch (and OpenCV) threads: ``--threads``, default 1, so a row is the cost of
   one core, the unit a worker of the pool gets here (1 thread is also the least disturbed by other jobs on
   a shared machine: 2 threads on 2 busy cores wait on each other). Each pair is timed after one untimed
   warm-up match.
2. **Workers side by side**, in one run: the same synthetic day/night drives annotated inline (1 process,
   all cores' torch threads, and 1 thread), by the threads of one process (annotate's default: a job per
   core at 1 torch thread), by a pool of 2 processes (1 thread each) and, with ray
   installed, by 2 Ray actors on a local instance, each from a cold cache, interleaved over ``--rounds``;
   wall time, the writer process's own CPU time per frame (what bounds how many workers one writer can
   feed), and whether each output has the bytes of the inline run at 1 thread.
3. **Projections** from the costs: an EE5346 list (400 pairs over 800 frames) and a 100-traversal job on
   N workers, per method and resolution at its largest budget measured: the work divided by N, or the
   single writer's own time (its CPU per frame, from 2.) when that is longer.

Prints markdown tables (docs/benchmarks.md, "Scale"); about 8 minutes on 2 idle cores. The machine is
shared: read the ratios of one run, and the load column.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig, annotate
from vpr_mcap.annotate.config import ExecutorConfig
from vpr_mcap.annotate.executor_choice import make_executor
from vpr_mcap.annotate.executors import available_cores
from vpr_mcap.annotate.worker import set_threads
from vpr_mcap.choices import Condition, Executor
from vpr_mcap.io.plugins import convert
from vpr_mcap.matching import FrameCache, FrameMatchingStage, MatchingConfig
from vpr_mcap.matching.base import Features
from vpr_mcap.timing import Timer
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

from .matching import K, load, markdown  # the real frames, the table
from .timing import best_seconds

# options that make each method's keypoint count its budget (see the module docstring)
FILL_BUDGET = {"aliked-lightglue": {"detection_threshold": 0.0}, "disk-lightglue": {},
               "superpoint-superglue": {"random_weights": True}, "sift": {}, "orb": {}}
RESOLUTIONS = (("640x480", 640), ("1280x960", None))  # label, --max-side (after the bonnet crop)
EE5346 = {"frames": 800, "pairs": 400}
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}  # --clock
TRAVERSALS = 100  # each against one reference with an EE5346-sized list: 400 query frames and 400 pairs per row


@dataclasses.dataclass
class Cost:
    method: str
    resolution: str
    keypoints: int
    frame_s: float  # per frame at the largest budget
    pair_s: dict[int, float]  # per pair, by keypoint budget
    load: float  # 1-minute load average after the measurement (the machine is shared)


def top_k(result, k: int):
    """The frame with only its ``k`` best-scored keypoints."""
    f = result.features
    keep = np.sort(np.argsort(-f.scores, kind="stable")[:k])
    cut = Features(f.keypoints[keep], f.descriptors[keep], f.scores[keep], f.image_size)
    return dataclasses.replace(result, features=cut)


def measure_costs(method: str, budgets: list[int], repeat: int, clock=time.perf_counter) -> list[Cost]:
    """Per-frame and per-pair seconds of ``method`` at each resolution, on ``clock`` (wall, or CPU time)."""
    images = [load("day0.jpg"), load("day1.jpg")]
    out = []
    for label, max_side in RESOLUTIONS:
        options = {**FILL_BUDGET.get(method, {}), "max_keypoints": max(budgets)}
        config = MatchingConfig(matcher=method, matcher_options=options, max_side=max_side, detector="none")
        stage = FrameMatchingStage(config, FrameCache(None))
        runs = iter(range(10**6))  # a new frame id per call: the in-memory cache never answers
        frames = [stage.process_frame("warm-up", 0, images[0], K)]

        def extract(frames=frames, stage=stage, runs=runs) -> None:
            frames[:] = [stage.process_frame(f"bench{next(runs)}", 0, im, K) for im in images]

        frame_s = best_seconds(extract, repeat, clock) / 2
        a, b = frames
        stage.match_frames(top_k(a, min(budgets)), top_k(b, min(budgets)))  # warm-up: first-call set-up untimed
        pair_s = {}
        for k in budgets:
            if k > min(len(a.features), len(b.features)) and k != min(budgets):
                continue  # the method found fewer keypoints than this budget
            fa, fb = top_k(a, k), top_k(b, k)
            pair_s[k] = best_seconds(lambda fa=fa, fb=fb, stage=stage: stage.match_frames(fa, fb),
                                     repeat if k <= 2048 else 1, clock)
        out.append(Cost(method, label, min(len(a.features), len(b.features)), frame_s, pair_s, os.getloadavg()[0]))
        print(f"  {method} {label}: {out[-1]}", file=sys.stderr, flush=True)
    return out


def synthetic_drives(root: Path, frames: int, size: tuple[int, int]) -> tuple[Path, Path]:
    """A day and a night traversal of one street (the demo's), converted."""
    drives = []
    for name, seed, condition, offset in (("day", 1, Condition.DAY, 0.0), ("night", 2, Condition.NIGHT, 2.0)):
        folder = write_traversal(root / "src", SynthConfig(frames=frames, condition=condition, seed=seed,
                                                           lateral_offset=offset, image_size=size), overwrite=True)
        drives.append(root / f"{name}.mcap")
        convert(folder, drives[-1])
    return drives[0], drives[1]


def writer_cpu_s() -> float:
    """CPU seconds of this process alone (children excluded): the writer's own work."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run_variant(name: str, drives: tuple[Path, Path], root: Path, config: AnnotateConfig,
                execution: ExecutorConfig, threads: int | None) -> dict:
    """One annotate run from a cold cache (this process at ``threads`` torch threads): wall, writer CPU, counts."""
    assert config.cache_dir is not None  # a cold cache needs a folder of its own
    shutil.rmtree(config.cache_dir, ignore_errors=True)
    before = torch.get_num_threads()
    set_threads(threads)
    try:
        cpu0 = writer_cpu_s()
        with Timer() as timer, make_executor(execution) as passes:
            report = annotate(drives[0], root / f"{name}.vpr.mcap", drives[1], config=config, executor=passes)
        wall, cpu = timer.seconds, writer_cpu_s() - cpu0
    finally:
        set_threads(before)
    return {"wall": wall, "writer_cpu": cpu, "frames": report.n_frames, "pairs": report.n_pairs,
            "extractions": report.extractions, "load": os.getloadavg()[0]}


POOL = "pool"  # the variant whose writer CPU per frame caps the projections


def measure_pool(frames: int, pairs: int, keypoints: int, rounds: int, with_ray: bool) -> tuple[list[list[str]], dict]:
    """Inline at all cores' and at 1 torch thread, 2 processes and 2 Ray actors of 1 thread on the same drives,
    interleaved; rows of the table and a summary (writer CPU, which outputs have the bytes of inline at 1 thread)."""
    root = Path(tempfile.mkdtemp(prefix="vpr-scale-"))
    os.environ["SOURCE_DATE_EPOCH"] = "1700000000"  # one provenance time: outputs compare byte for byte
    try:
        drives = synthetic_drives(root, frames, (640, 480))
        config = AnnotateConfig(
            matching=MatchingConfig(matcher="aliked-lightglue", detector="none",
                                    matcher_options={"max_keypoints": keypoints}),
            pairs=PairSelectionConfig(positive_radius_m=4.0, negative_radius_m=8.0, positives=3, hard_negatives=2,
                                      max_pairs=pairs),
            cache_dir=root / "cache")
        cores = available_cores()
        variants = {"inline": (f"inline, 1 process x {cores} torch threads (--workers 1; the default before issue 17)",
                               ExecutorConfig(workers=1), cores),
                    "inline1": ("inline, 1 process x 1 thread (--workers 1 of 1 core)", ExecutorConfig(workers=1), 1),
                    "threads": (f"threads, 1 process: {cores} jobs x 1 torch thread (annotate's default)",
                                ExecutorConfig(), None),
                    POOL: ("pool, --workers 2: 2 processes x 1 thread", ExecutorConfig(workers=2), None)}
        if with_ray:
            import ray

            ray.init(num_cpus=cores, include_dashboard=False, log_to_driver=False)
            variants["ray"] = ("ray, 2 actors x 1 CPU (local instance)",
                               ExecutorConfig(executor=Executor.RAY, workers=2), None)
        runs: dict[str, list[dict]] = {v: [] for v in variants}
        for _ in range(rounds):
            for name, (label, execution, threads) in variants.items():
                runs[name].append(run_variant(name, drives, root, config, execution, threads))
                print(f"  {label}: {runs[name][-1]}", file=sys.stderr, flush=True)
        reference = (root / "inline1.vpr.mcap").read_bytes()
        same = {name: (root / f"{name}.vpr.mcap").read_bytes() == reference for name in variants}
        base = min(r["wall"] for r in runs["inline"])
        rows = []
        for name, rs in runs.items():
            w = min(r["wall"] for r in rs)
            rows.append([variants[name][0], " / ".join(f"{r['wall']:.0f}" for r in rs), f"{w:.0f}", f"{base / w:.2f}x",
                         f"{min(r['writer_cpu'] for r in rs) / rs[0]['frames']:.3f}",
                         "yes" if same[name] else "no", " / ".join(f"{r['load']:.1f}" for r in rs)])
        first = runs["inline"][0]
        writer = min(r["writer_cpu"] for r in runs[POOL]) / first["frames"]
        summary = {"frames": first["frames"], "pairs": first["pairs"], "rounds": rounds, "writer": writer}
        return rows, summary
    finally:
        os.environ.pop("SOURCE_DATE_EPOCH", None)
        shutil.rmtree(root, ignore_errors=True)


def hours(seconds: float) -> str:
    """A duration the way a person reads it: seconds, minutes or hours."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def projections(costs: list[Cost], workers: list[int], writer_s_per_frame: float) -> list[list[str]]:
    """EE5346 list and 100-traversal job per method and resolution (at its largest keypoint budget measured),
    by worker count: the work divided by N, or the writer's own time when that is longer."""
    rows = []
    for c in costs:
        k = max(c.pair_s)
        jobs = [(EE5346["frames"], EE5346["pairs"]),  # the list
                (TRAVERSALS * 400 + 400, TRAVERSALS * 400)]  # 100 query drives, the reference's frames once
        work = [(f * c.frame_s + p * c.pair_s[k], f * writer_s_per_frame) for f, p in jobs]
        cells = [" / ".join(hours(max(w / n, writer)) for w, writer in work) for n in workers]
        ceiling = work[0][0] / work[0][1]  # workers one writer can keep busy
        rows.append([c.method, c.resolution, str(k), f"{c.frame_s:.2f}", f"{c.pair_s[k]:.2f}", *cells,
                     f"{ceiling:.0f}"])
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1, help="torch and OpenCV threads of the cost rows")
    ap.add_argument("--clock", choices=list(CLOCKS), default="wall",
                    help="cost rows in wall seconds, or in this process's CPU seconds (on a loaded machine the work "
                         "itself, where wall time is mostly the other jobs' share of the cores)")
    ap.add_argument("--methods", default="sift,orb,aliked-lightglue,superpoint-superglue")
    ap.add_argument("--budgets", default="1024,2048,4096")
    ap.add_argument("--pool-frames", type=int, default=8, help="frames per synthetic drive (640x480)")
    ap.add_argument("--pool-pairs", type=int, default=12)
    ap.add_argument("--pool-keypoints", type=int, default=1024, help="ALIKED budget of the side-by-side runs")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--workers", default="1,2,8,32,100", help="worker counts of the projection table")
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--skip-costs", action="store_true")
    ap.add_argument("--skip-pool", action="store_true")
    ap.add_argument("--writer-s", type=float, default=0.104,
                    help="the writer's CPU s/frame for the projection when --skip-pool measures none (default: "
                         "the idle-machine pool run in docs/benchmarks.md)")
    args = ap.parse_args(argv)
    budgets = [int(b) for b in args.budgets.split(",")]
    threads = torch.get_num_threads()
    set_threads(args.threads)
    env = (f"{platform.machine()}, {available_cores()} cores, torch {torch.__version__}, cost rows at "
           f"{args.threads} torch thread(s) in {args.clock} seconds, load average {os.getloadavg()[0]:.1f} at the "
           "start")
    print(f"## Scale\n\n`python -m bench.scale` ({env}; the machine is shared with other jobs)\n")
    costs: list[Cost] = []
    if not args.skip_costs:
        for m in args.methods.split(","):
            costs += measure_costs(m, budgets, args.repeat, CLOCKS[args.clock])
        head = ["method", "image", "keypoints", "s/frame"] + [f"s/pair at {k}" for k in budgets] + ["load"]
        rows = [[c.method, c.resolution, str(c.keypoints), f"{c.frame_s:.3f}",
                 *[f"{c.pair_s[k]:.3f}" if k in c.pair_s else "" for k in budgets], f"{c.load:.1f}"] for c in costs]
        print(markdown(rows, head) + "\n")
    set_threads(threads)  # the inline run of the side-by-side table uses every core, as annotate does
    writer, writer_source = args.writer_s, "given with --writer-s"
    if not args.skip_pool:
        rows, summary = measure_pool(args.pool_frames, args.pool_pairs, args.pool_keypoints, args.rounds,
                                     not args.no_ray)
        print(f"Workers side by side: aliked-lightglue at {args.pool_keypoints} keypoints at most, 2 synthetic "
              f"640x480 drives of {args.pool_frames} frames, {summary['pairs']} pairs over {summary['frames']} "
              f"query frames, cold cache each run, {summary['rounds']} rounds interleaved. Speed-up: against the "
              "first row's best wall time. Same bytes: the output equals inline at 1 thread's byte for byte (torch "
              "sums depend on the thread count: docs/annotate.md, Executors)\n")
        print(markdown(rows, ["executor", "wall s per round", "best wall s", "speed-up", "writer CPU s/frame",
                              "same bytes", "load average after each"]) + "\n")
        writer, writer_source = summary["writer"], "measured in the pool runs at 640x480"
    if costs:
        workers = [int(n) for n in args.workers.split(",")]
        head = ["method", "image", "keypoints", "s/frame", "s/pair"] + \
               [f"{n} worker{'s' if n > 1 else ''}" for n in workers] + ["workers one writer feeds"]
        print(f"Projection: EE5346 list ({EE5346['pairs']} pairs, {EE5346['frames']} frames) / {TRAVERSALS}-traversal "
              f"job ({TRAVERSALS} x 400 query frames + 400 reference frames, {TRAVERSALS} x 400 pairs). Model: time = "
              f"max((frames x s/frame + pairs x s/pair) / N, frames x writer s/frame), a worker being the "
              f"{args.threads} core(s) of this CPU measured above, and the writer (one process: reads, caches, "
              f"draws, writes) taking {writer:.3f} s of its own CPU per frame ({writer_source})"
              f"; workers one writer feeds = work / writer time\n")
        print(markdown(projections(costs, workers, writer), head))
    return 0


if __name__ == "__main__":
    sys.exit(main())
