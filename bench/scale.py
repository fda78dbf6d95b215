"""The cost model of annotate (issue 11 §3-4): seconds per frame and per pair, and what more workers buy.

    python bench/scale.py [--repeat 2] [--methods sift,orb,aliked-lightglue,...] [--budgets 1024,2048,4096]
                          [--pool-frames 8] [--pool-pairs 24] [--no-ray] [--skip-costs] [--skip-pool]

1. **Costs**, on the two real RobotCar frames (1280x960; the pipeline crops the bonnet, so the matcher sees
   1280x800, or 640x400 at ``--max-side 640``): per frame, ``FrameMatchingStage.process_frame`` (crop,
   resize, extract; no detector) at the largest budget; per pair, ``match_frames`` (match, dynamic filter,
   RANSAC) on the same features cut to each keypoint budget (top-k by score, as a budget would). ALIKED
   runs with detection threshold 0, so the budget is the keypoint count; SuperPoint+SuperGlue with random
   weights (the official ones are not downloadable here), which fill the budget too: its times are real
   for that many keypoints. Torch threads: all cores.
2. **Workers side by side**, in one run: the same synthetic day/night drives annotated inline (1 process,
   all cores' torch threads), by a pool of 2 processes (1 thread each) and, with ray installed, by 2 Ray
   actors on a local instance, each from a cold cache, interleaved over ``--rounds``; wall time, and the
   writer process's own CPU time per query frame (what bounds how many workers one writer can feed).
3. **Projections** from the costs: an EE5346 list (400 pairs over 800 frames at 1280x960, 4096 keypoints)
   and a 100-traversal job on N workers.

Prints markdown tables (docs/benchmarks.md, "Scale"). The machine is shared: read the ratios of one run.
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

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from matching import K, load, markdown  # noqa: E402  (bench/matching.py: the real frames, the table)

from converters.synthetic import SynthConfig, write_traversal  # noqa: E402
from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig, annotate  # noqa: E402
from vpr_mcap.annotate.executors import ExecutorConfig, available_cores, make_executor  # noqa: E402
from vpr_mcap.io.plugins import convert  # noqa: E402
from vpr_mcap.learn.export import iter_pair_features  # noqa: E402
from vpr_mcap.matching import FrameCache, FrameMatchingStage, MatchingConfig  # noqa: E402
from vpr_mcap.matching.base import Features  # noqa: E402

# options that make each method's keypoint count its budget (see the module docstring)
FILL_BUDGET = {"aliked-lightglue": {"detection_threshold": 0.0}, "disk-lightglue": {},
               "superpoint-superglue": {"random_weights": True}, "sift": {}, "orb": {}}
RESOLUTIONS = (("640x480", 640), ("1280x960", None))  # label, --max-side (after the bonnet crop)
EE5346 = {"frames": 800, "pairs": 400}
TRAVERSALS = 100  # each against one reference with an EE5346-sized list: 400 query frames and 400 pairs per row


@dataclasses.dataclass
class Cost:
    method: str
    resolution: str
    keypoints: int
    frame_s: float  # per frame at the largest budget
    pair_s: dict[int, float]  # per pair, by keypoint budget


def best(fn, repeat: int) -> float:
    """Least wall seconds of ``repeat`` calls (the least disturbed by the other jobs on the machine)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def top_k(result, k: int):
    """The frame with only its ``k`` best-scored keypoints."""
    f = result.features
    keep = np.sort(np.argsort(-f.scores, kind="stable")[:k])
    cut = Features(f.keypoints[keep], f.descriptors[keep], f.scores[keep], f.image_size)
    return dataclasses.replace(result, features=cut)


def measure_costs(method: str, budgets: list[int], repeat: int) -> list[Cost]:
    """Per-frame and per-pair seconds of ``method`` at each resolution."""
    images = [load("day0.jpg"), load("day1.jpg")]
    out = []
    for label, max_side in RESOLUTIONS:
        options = {**FILL_BUDGET.get(method, {}), "max_keypoints": max(budgets)}
        config = MatchingConfig(matcher=method, matcher_options=options, max_side=max_side, detector="none")
        stage = FrameMatchingStage(config, FrameCache(None))
        runs = iter(range(10**6))  # a new frame id per call: the in-memory cache never answers
        frames = [stage.process_frame("warm-up", 0, images[0], K)]

        def extract() -> None:
            frames[:] = [stage.process_frame(f"bench{next(runs)}", 0, im, K) for im in images]

        frame_s = best(extract, repeat) / 2
        a, b = frames
        pair_s = {}
        for k in budgets:
            if k > min(len(a.features), len(b.features)) and k != min(budgets):
                continue  # the method found fewer keypoints than this budget
            fa, fb = top_k(a, k), top_k(b, k)
            pair_s[k] = best(lambda: stage.match_frames(fa, fb), repeat if k <= 2048 else 1)
        out.append(Cost(method, label, min(len(a.features), len(b.features)), frame_s, pair_s))
        print(f"  {method} {label}: {out[-1]}", file=sys.stderr, flush=True)
    return out


def synthetic_drives(root: Path, frames: int, size: tuple[int, int]) -> tuple[Path, Path]:
    """A day and a night traversal of one street (the demo's), converted."""
    drives = []
    for name, seed, condition, offset in (("day", 1, "day", 0.0), ("night", 2, "night", 2.0)):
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
                execution: ExecutorConfig) -> dict:
    """One annotate run from a cold cache: wall, writer CPU, frames and pairs."""
    shutil.rmtree(config.cache_dir, ignore_errors=True)
    cpu0, t0 = writer_cpu_s(), time.perf_counter()
    with make_executor(execution) as passes:
        report = annotate(drives[0], root / f"{name}.vpr.mcap", drives[1], config=config, executor=passes)
    wall, cpu = time.perf_counter() - t0, writer_cpu_s() - cpu0
    return {"wall": wall, "writer_cpu": cpu, "frames": report.n_frames, "pairs": report.n_pairs,
            "extractions": report.extractions, "load": os.getloadavg()[0]}


def measure_pool(frames: int, pairs: int, rounds: int, with_ray: bool) -> tuple[list[list[str]], dict]:
    """Inline, 2 processes and 2 Ray actors on the same drives, interleaved; rows of the table and a summary."""
    root = Path(tempfile.mkdtemp(prefix="vpr-scale-"))
    try:
        drives = synthetic_drives(root, frames, (640, 480))
        config = AnnotateConfig(
            matching=MatchingConfig(matcher="aliked-lightglue", detector="none"),
            pairs=PairSelectionConfig(positive_radius_m=4.0, negative_radius_m=8.0, positives=3, hard_negatives=2,
                                      max_pairs=pairs),
            cache_dir=root / "cache")
        variants = {"inline (1 process, %d torch threads)" % available_cores(): ExecutorConfig(),
                    "pool, 2 processes x 1 thread": ExecutorConfig(workers=2)}
        if with_ray:
            import ray

            ray.init(num_cpus=available_cores(), include_dashboard=False, log_to_driver=False)
            variants["ray, 2 actors x 1 CPU (local)"] = ExecutorConfig(executor="ray", workers=2)
        runs: dict[str, list[dict]] = {v: [] for v in variants}
        for _ in range(rounds):
            for v, execution in variants.items():
                runs[v].append(run_variant(v.split()[0], drives, root, config, execution))
                print(f"  {v}: {runs[v][-1]}", file=sys.stderr, flush=True)
        counts = {p.stem: [m.n_matches_raw for m in iter_pair_features(p)] for p in root.glob("*.vpr.mcap")}
        reference = counts.pop("inline")
        agree = {name: sum(a == b for a, b in zip(reference, c)) for name, c in counts.items()}
        base = min(r["wall"] for r in runs[next(iter(variants))])
        rows = []
        for v, rs in runs.items():
            w = min(r["wall"] for r in rs)
            rows.append([v, " / ".join(f"{r['wall']:.0f}" for r in rs), f"{w:.0f}", f"{base / w:.2f}x",
                         f"{min(r['writer_cpu'] for r in rs) / rs[0]['frames']:.3f}",
                         " / ".join(f"{r['load']:.1f}" for r in rs)])
        first = runs[next(iter(variants))][0]
        summary = {"frames": first["frames"], "pairs": first["pairs"], "agree": agree, "rounds": rounds}
        return rows, summary
    finally:
        shutil.rmtree(root, ignore_errors=True)


def hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def projections(costs: list[Cost], workers: list[int], writer_s_per_frame: float) -> list[list[str]]:
    """EE5346 list and 100-traversal job at 1280x960 and 4096 keypoints, per method and worker count."""
    rows = []
    for c in costs:
        if c.resolution != "1280x960" or 4096 not in c.pair_s:
            continue
        one_list = EE5346["frames"] * c.frame_s + EE5346["pairs"] * c.pair_s[4096]
        frames, pairs = TRAVERSALS * 400 + 400, TRAVERSALS * 400  # the reference's frames once (cache)
        job = frames * c.frame_s + pairs * c.pair_s[4096]
        ceiling = one_list / (EE5346["frames"] * writer_s_per_frame)  # workers one writer can keep busy
        cells = [f"{hours(one_list / n)} / {hours(job / n)}" for n in workers]
        rows.append([c.method, f"{c.frame_s:.2f}", f"{c.pair_s[4096]:.2f}", *cells, f"{ceiling:.0f}"])
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--methods", default="sift,orb,aliked-lightglue,superpoint-superglue")
    ap.add_argument("--budgets", default="1024,2048,4096")
    ap.add_argument("--pool-frames", type=int, default=8, help="frames per synthetic drive (640x480)")
    ap.add_argument("--pool-pairs", type=int, default=24)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--workers", default="1,2,8,32,100", help="worker counts of the projection table")
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--skip-costs", action="store_true")
    ap.add_argument("--skip-pool", action="store_true")
    args = ap.parse_args(argv)
    budgets = [int(b) for b in args.budgets.split(",")]
    env = (f"{platform.machine()}, {available_cores()} cores, torch {torch.__version__} with "
           f"{torch.get_num_threads()} threads, load average {os.getloadavg()[0]:.1f} at the start")
    print(f"## Scale\n\n`python bench/scale.py` ({env}; the machine is shared with other jobs)\n")
    costs: list[Cost] = []
    if not args.skip_costs:
        for m in args.methods.split(","):
            costs += measure_costs(m, budgets, args.repeat)
        head = ["method", "image", "keypoints", "s/frame"] + [f"s/pair at {k}" for k in budgets]
        rows = [[c.method, c.resolution, str(c.keypoints), f"{c.frame_s:.3f}",
                 *[f"{c.pair_s[k]:.3f}" if k in c.pair_s else "" for k in budgets]] for c in costs]
        print(markdown(rows, head) + "\n")
    writer = 0.05
    if not args.skip_pool:
        rows, summary = measure_pool(args.pool_frames, args.pool_pairs, args.rounds, not args.no_ray)
        print(f"Workers side by side: aliked-lightglue, 2 synthetic 640x480 drives of {args.pool_frames} frames, "
              f"{summary['pairs']} pairs over {summary['frames']} frames, cold cache each run, "
              f"{summary['rounds']} rounds interleaved. Raw match counts equal to the inline run's: "
              + ", ".join(f"{n} {k}/{summary['pairs']}" for n, k in summary["agree"].items())
              + " (torch sums differ in the last bits between 2 threads and 1: docs/annotate.md, Executors)\n")
        print(markdown(rows, ["executor", "wall s per round", "best wall s", "speed-up", "writer CPU s/frame",
                              "load average after each"]) + "\n")
        writer = float(rows[1][4]) if len(rows) > 1 else writer
    if costs:
        workers = [int(n) for n in args.workers.split(",")]
        head = ["method", "s/frame", "s/pair"] + [f"{n} worker{'s' if n > 1 else ''}" for n in workers] + \
               ["workers one writer feeds"]
        print(f"Projection at 1280x960, 4096 keypoints: EE5346 list ({EE5346['pairs']} pairs, {EE5346['frames']} "
              f"frames) / {TRAVERSALS}-traversal job ({TRAVERSALS} x 400 query frames + 400 reference frames, "
              f"{TRAVERSALS} x 400 pairs); writer {writer:.3f} s/frame\n")
        print(markdown(projections(costs, workers, writer), head))
    return 0


if __name__ == "__main__":
    sys.exit(main())
