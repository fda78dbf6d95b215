"""The public API per loop-closure candidate (issue 30, docs/api.md): ``Verifier.verify`` against the pair pass
inside ``annotate`` on the same pairs, and the memory of a long run.

    python -m bench.api [--rounds 2] [--settings aliked,paper] [--memory 10000] [--memory-frames 500]
                        [--workdir DIR]

Two settings: ALIKED+LightGlue on 640x480 frames (the matcher sees 640x400), and the paper's, SuperPoint+SuperGlue
on 1280x960 (1280x800), with random weights under the official names (``bench.paper``'s: the official ones
cannot be downloaded here; the cost does not depend on them beyond the keypoint count, which they fill). For
each: a synthetic night and day drive (2 Hz, so frames are 4 m apart), a pair list of each night frame against
the day frame of its place and one 2 frames away, ``annotate`` once (it fills the frame cache), ``export`` and
``train`` (the model of the full variant), then in rounds, alternating:

* **annotate**: ``annotate --model`` inline (one process, torch at its default threads, as the API's calls), on
  the warm cache: only the pair pass runs; each pair's :func:`~vpr_mcap.annotate.verify.verify_pair` is timed
  inside the run (the function the executor calls, wrapped).
* **API**: per pair, ``verify`` with both frames new (**cold**: the frame cache emptied), with the reference
  cached (**reference cached**: a candidate keyframe seen before, the query new), and with both cached
  (**warm**: the current keyframe verified against a further candidate).

p50 and p95 over all pairs and rounds; the ratio of each to annotate's per-pair cost at the same percentile.
It then checks that nothing was imported and no network or model loaded after the first ``verify`` (new
modules in ``sys.modules``; calls of the functions that build methods and detectors and load models).

``--memory N``: N candidates (SIFT, 320x240, ``--memory-frames`` distinct frame ids cycling, far more than the
64 the LRU holds, so most candidates prepare a frame and every one evicts another), the process's resident
size every N/20 candidates. Prints markdown; the machine may be shared, each table says the load it saw.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .paper import load_average, write_random_checkpoints

RADII = (3.0, 6.0)  # positive, negative (m): frames 4 m apart, the negatives 8 m on


@dataclass(frozen=True)
class Setting:
    name: str
    matcher: str
    size: tuple[int, int]
    frames: int


SETTINGS = {
    "aliked": Setting("ALIKED+LightGlue 640x480", "aliked-lightglue", (640, 480), 4),
    "paper": Setting("SuperPoint+SuperGlue 1280x960 (paper)", "superpoint-superglue", (1280, 960), 3),
}


def resident_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def drives(root: Path, setting: Setting) -> tuple[Path, Path]:
    """A night and a day drive of the street at the setting's size (made once per work folder)."""
    from vpr_mcap.choices import Condition
    from vpr_mcap.io.plugins import convert
    from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

    out = []
    for name, seed, offset in (("night", 2, 0.5), ("day", 1, 0.0)):
        path = root / f"{name}-{setting.size[0]}.mcap"
        if not path.exists():
            folder = write_traversal(root / f"src-{name}-{setting.size[0]}",
                                     SynthConfig(frames=setting.frames, seed=seed, condition=Condition(name),
                                                 lateral_offset=offset, image_size=setting.size, camera_hz=2.0))
            convert(folder, path)
        out.append(path)
    return out[0], out[1]


def pair_list(path: Path, night: Path, day: Path) -> list[tuple[int, int]]:
    """Each night frame against the day frame of its place and one 2 frames (8 m) away where there is one (a
    negative), as a CSV."""
    from vpr_mcap import Frame

    q, r = Frame.log_times(night), Frame.log_times(day)
    n = min(len(q), len(r))
    away = [[i + 2] if i + 2 < n else [i - 2] if i >= 2 else [] for i in range(n)]
    pairs = [(int(q[i]), int(r[j])) for i in range(n) for j in (i, *away[i])]
    path.write_text("query_timestamp,reference_timestamp\n" + "".join(f"{a},{b}\n" for a, b in pairs))
    return pairs


class Counted:
    """``module.name`` wrapped to count its calls (the functions that build networks and load models)."""

    def __init__(self, targets: list[tuple[Any, str]]) -> None:
        self.calls = 0
        for module, name in targets:
            original = getattr(module, name)

            @functools.wraps(original)
            def counted(*args: Any, _original: Callable = original, **kwargs: Any) -> Any:
                self.calls += 1
                return _original(*args, **kwargs)

            setattr(module, name, counted)


def timed_pair_pass(times: list[float]) -> Callable[[], None]:
    """Time every ``verify_pair`` the inline executor calls (appended to ``times``); returns the undo."""
    from vpr_mcap.annotate import executors

    original = executors.verify_pair

    def timed(*args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return original(*args)
        finally:
            times.append(time.perf_counter() - t0)

    executors.verify_pair = timed
    return lambda: setattr(executors, "verify_pair", original)


def percentiles(values: list[float]) -> tuple[float, float]:
    return float(np.percentile(values, 50)), float(np.percentile(values, 95))


def latency(root: Path, setting: Setting, rounds: int) -> tuple[list[list[str]], list[str]]:
    """The setting's table rows and its notes."""
    from vpr_mcap import Frame, Verifier
    from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig, annotate
    from vpr_mcap.annotate.executors import PassExecutor
    from vpr_mcap.api import verifier as api_verifier
    from vpr_mcap.learn.export import export
    from vpr_mcap.learn.train import train_models
    from vpr_mcap.matching import MatchingConfig, pipeline
    from vpr_mcap.verifier import model as verifier_model

    night, day = drives(root, setting)
    pairs = pair_list(root / f"pairs-{setting.matcher}.csv", night, day)
    config = AnnotateConfig(matching=MatchingConfig(matcher=setting.matcher),
                            pairs=PairSelectionConfig(positive_radius_m=RADII[0], negative_radius_m=RADII[1]),
                            cache_dir=root / f"cache-{setting.matcher}")
    pairs_file = root / f"pairs-{setting.matcher}.csv"
    annotated = root / f"{setting.matcher}.vpr.mcap"
    with PassExecutor() as inline:
        annotate(night, annotated, day, pairs_file, config=config, executor=inline)  # fills the frame cache
    export([annotated], root / f"{setting.matcher}.parquet")
    variant = f"{setting.matcher}+icp+yolo+ransac"
    model = root / f"{variant}.json"
    train_models(root / f"{setting.matcher}.parquet", model, method=variant)

    loads = Counted([(pipeline, "get_method"), (pipeline, "get_detector"), (verifier_model, "load_verifier"),
                     (api_verifier, "load_verifier"), (api_verifier, "load_models")])
    verifier = Verifier.load(model)
    at_load = loads.calls
    queries = dict(zip(sorted({q for q, _ in pairs}), Frame.from_mcap_times(night, sorted({q for q, _ in pairs})),
                       strict=True))
    references = dict(zip(sorted({r for _, r in pairs}), Frame.from_mcap_times(day, sorted({r for _, r in pairs})),
                          strict=True))
    candidates = [(queries[q], references[r]) for q, r in pairs]
    verifier.verify(*candidates[0])  # the first call (not timed)
    first_loads = loads.calls - at_load

    times: dict[str, list[float]] = {"annotate": [], "cold": [], "reference cached": [], "warm": []}
    loads_seen, later_loads, new_modules = [load_average()], 0, set()
    for i in range(rounds):
        undo = timed_pair_pass(times["annotate"])
        try:
            with PassExecutor() as inline:  # annotate builds its own stage: its loads are not the API's
                annotate(night, root / f"{setting.matcher}-{i}.vpr.mcap", day, pairs_file, model, config=config,
                         executor=inline)
        finally:
            undo()
        modules, calls = set(sys.modules), loads.calls
        for q, r in candidates:
            verifier.forget()
            t0 = time.perf_counter()
            verifier.verify(q, r)
            times["cold"].append(time.perf_counter() - t0)
            verifier.forget()
            verifier.prepared(r)
            t0 = time.perf_counter()
            verifier.verify(q, r)
            times["reference cached"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            verifier.verify(q, r)
            times["warm"].append(time.perf_counter() - t0)
        later_loads += loads.calls - calls
        new_modules |= set(sys.modules) - modules
        loads_seen.append(load_average())
    listed = f" ({', '.join(sorted(new_modules)[:5])})" if new_modules else ""
    base = percentiles(times["annotate"])
    rows = []
    for mode, values in times.items():
        p50, p95 = percentiles(values)
        rows.append([setting.name, "annotate's pair pass (verify_pair inside annotate)" if mode == "annotate" else
                     f"API {mode}", str(len(values)), f"{p50:.3f}", f"{p95:.3f}", f"{p50 / base[0]:.2f}x",
                     f"{p95 / base[1]:.2f}x"])
    notes = [f"{setting.name}: {len(pairs)} pairs x {rounds} rounds; load average (1/5/15 min) "
             f"{' -> '.join(loads_seen)}; the API's network and model loads: {at_load} in Verifier.load, "
             f"{first_loads} in its first verify, {later_loads} in the {3 * rounds * len(candidates)} verifies timed "
             f"after it, which imported {len(new_modules)} modules{listed}"]
    return rows, notes


def memory(root: Path, candidates: int, distinct: int) -> tuple[list[list[str]], str]:
    """RSS every candidates/20 candidates of one long run (SIFT, 320x240)."""
    from vpr_mcap import Frame, Verifier
    from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig, annotate
    from vpr_mcap.annotate.executors import PassExecutor
    from vpr_mcap.learn.export import export
    from vpr_mcap.learn.train import train_models
    from vpr_mcap.matching import MatchingConfig

    setting = Setting("sift 320x240", "sift", (320, 240), 8)
    night, day = drives(root, setting)
    pairs_file = root / "pairs-memory.csv"
    pair_list(pairs_file, night, day)
    config = AnnotateConfig(matching=MatchingConfig(matcher="sift"),
                            pairs=PairSelectionConfig(positive_radius_m=RADII[0], negative_radius_m=RADII[1]),
                            cache_dir=root / "cache-memory")
    with PassExecutor() as inline:
        annotate(night, root / "memory.vpr.mcap", day, pairs_file, config=config, executor=inline)
    export([root / "memory.vpr.mcap"], root / "memory.parquet")
    train_models(root / "memory.parquet", root / "memory.json", method="sift+icp+yolo+ransac")
    verifier = Verifier.load(root / "memory.json")
    q, r = Frame.from_mcap_times(night, Frame.log_times(night)), Frame.from_mcap_times(day, Frame.log_times(day))
    rows, step, start = [], max(1, candidates // 20), time.perf_counter()
    first = None
    for i in range(candidates):
        a, b = q[i % len(q)], r[(i * 7) % len(r)]
        query = Frame(a.image, a.K, points=a.points, id=f"q{i % distinct}", bonnet_rows=40)
        reference = Frame(b.image, b.K, points=b.points, id=f"r{(i * 7) % distinct}", bonnet_rows=40)
        verifier.verify(query, reference)
        if (i + 1) % step == 0:
            rss = resident_mb()
            first = first if first is not None else rss
            rows.append([str(i + 1), f"{rss:.0f}", f"{rss - first:+.0f}", str(verifier.cache_info()["misses"]),
                         f"{time.perf_counter() - start:.0f}"])
    return rows, (f"load average {load_average()}; {distinct} distinct frame ids, LRU of "
                  f"{verifier.cache_info()['size']}")


def markdown(header: list[str], rows: list[list[str]]) -> str:
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
                      *("| " + " | ".join(r) + " |" for r in rows)])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--settings", default="aliked,paper")
    parser.add_argument("--memory", type=int, default=0, help="candidates of the memory run (0: none)")
    parser.add_argument("--memory-frames", type=int, default=500)
    parser.add_argument("--workdir", type=Path, default=None, help="keep drives and caches here")
    args = parser.parse_args(argv)
    root = args.workdir or Path(tempfile.mkdtemp(prefix="bench-api-"))
    root.mkdir(parents=True, exist_ok=True)
    import torch

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} cores, "
          f"load average {load_average()}\n")
    names = [s for s in args.settings.split(",") if s]
    if "paper" in names and "VPR_MCAP_WEIGHTS" not in os.environ:
        os.environ["VPR_MCAP_WEIGHTS"] = str(write_random_checkpoints(root / "weights"))
    rows, notes = [], []
    for name in names:
        r, n = latency(root, SETTINGS[name], args.rounds)
        rows += r
        notes += n
    if rows:
        print(markdown(["setting", "what", "n", "p50 s", "p95 s", "p50 / annotate", "p95 / annotate"], rows))
        print("\n" + "\n".join(f"- {n}" for n in notes))
    if args.memory:
        mem, note = memory(root, args.memory, args.memory_frames)
        print("\n" + markdown(["candidates", "RSS MB", "since the first row", "frames prepared", "s"], mem))
        print(f"\n- {note}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
