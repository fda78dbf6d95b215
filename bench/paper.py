"""The paper's setting on this CPU: SuperPoint + SuperGlue at 1280x960, step by step and end to end, against a
previous commit's code, with the share of the machine's peak each step reaches.

    python -m bench.paper [--base ea4ee8b] [--threads N] [--repeat 1] [--frames 3] [--max-pairs 4]
                          [--e2e-repeat 1] [--skip-steps] [--skip-e2e] [--skip-demo] [--demo-frames 30] [--keep DIR]
                          [--official-weights DIR]

The setting: SuperPoint with 4096 keypoints at most, SuperGlue outdoor (18 layers), 100 Sinkhorn iterations,
1280x960 frames (the matcher sees 1280x800: annotate cuts the bonnet). The official checkpoints cannot be
downloaded here, so random weights are written as ``superpoint_v1.pth`` and ``superglue_outdoor.pth`` (the
official names and shapes, ``shared/reference``) and found through ``$VPR_MCAP_WEIGHTS``, as a user's would
be; they are scaled so that SuperGlue still finds matches (its residual updates damped, its final
projection near the identity, as in tests/test_matching_superpoint_reference.py), so match counts mean
something to compare (``--official-weights DIR`` uses the real ones). The cost does not depend on the weights
beyond the keypoint count, which they fill. With random weights the demo's AP sits near chance (the match
counts carry no place information), so its AP and R@100P compare precisions, not methods.

1. **Machine**: lscpu's cores and flags, the theoretical peak (cores x clock x 64 fp32 FLOP a cycle for two
   AVX-512 FMA units, x 1024 bf16 FLOP a cycle for AMX), and the measured one at ``--threads`` (a 4096^3
   matrix product in fp32 and in bf16, a 256 MB copy, a matrix-vector product on 4097^2 floats).
2. **Steps**, on the two real RobotCar frames (1280x800, the bonnet already cut): every step of the frame
   pass (extract) and of the pair pass (match), timed inside the real ``extract``/``match`` of each code
   by wrapping its functions by name: ``--base`` (a ``git archive`` of that commit, in a child process
   whose PYTHONPATH points there), this tree in fp32 and in bf16, each child with the memory settings its
   code's commands run with (``vpr_mcap.memory``, where the code has it). Each step's FLOPs and memory traffic are
   estimated from the shapes; GFLOP/s or GB/s and the % of the measured peak follow.
3. **End to end**: ``vpr-mcap annotate --matcher superpoint-superglue`` on two synthetic 1280x960 drives
   (``vpr-mcap synth --image-size 1280x960``, day and night), each code from an empty cache in its own
   process, in turns: wall and CPU seconds, the ratio to ``--base``, and per-pair match counts compared
   (equal at fp32, the agreement at bf16).
4. **Projection**: one EE5346 list (400 pairs over 800 frames) on this CPU, from the steps' per-frame and
   per-pair totals.
5. **bf16 parity on the demo**: ``vpr-mcap demo --matcher superpoint-superglue`` (320x240 street, day and
   night) in fp32 and bf16: AP and R@100P of every method, and the agreement of per-pair match counts.

Prints markdown. The machine may be shared: every table states the load average it saw; read ratios
within one run (the children run in turns on the same inputs).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .timing import best_seconds

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("VPR_MCAP_SHARED", ROOT.parent / "shared"))
FRAMES = SHARED / "data" / "robotcar_frames"
MANIFEST = SHARED / "reference" / "superpoint_superglue_state_dicts.json"
CHECKPOINTS = ("superpoint_v1.pth", "superglue_outdoor.pth")
SIZE = (1280, 960)
STEPS = {  # step -> (pass, what it is)
    "encoder": ("frame", "SuperPoint shared encoder (8 convolutions, 3 poolings)"),
    "detector head": ("frame", "convPa, convPb, softmax, depth-to-space"),
    "descriptor head": ("frame", "convDa, convDb, L2 normalisation of the dense map"),
    "NMS + top-k": ("frame", "two-round NMS at full resolution, threshold, border, top-k"),
    "descriptor sampling": ("frame", "bilinear sampling at the keypoints, L2 normalisation"),
    "keypoint encoder": ("pair", "MLP on (x, y, score), both images"),
    "GNN (18 layers)": ("pair", "9 self + 9 cross attentional propagation layers"),
    "projection + scores": ("pair", "final projection, the M x N score matrix"),
    "Sinkhorn (100 iterations)": ("pair", "optimal transport with dustbins"),
    "mutual assignment": ("pair", "mutual arg-max, threshold"),
}


def markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def load_average() -> str:
    return "/".join(f"{v:.1f}" for v in os.getloadavg())


# ------------------------------------------------------------------------------------------ random checkpoints


def official_shapes(file: str) -> dict[str, list[int]]:
    """Parameter names and shapes of an official checkpoint: the shared manifest, else this tree's modules
    (tests/test_matching_superpoint_superglue.py pins them equal)."""
    if MANIFEST.is_file():
        return json.loads(MANIFEST.read_text())[file]
    from vpr_mcap.matching.extractors.superpoint import SuperPoint
    from vpr_mcap.matching.matchers.superglue import SuperGlue

    net = SuperPoint() if file.startswith("superpoint") else SuperGlue()
    return {k: list(v.shape) for k, v in net.state_dict().items()}


def he_state(shapes: dict[str, list[int]], g: Any) -> dict[str, Any]:
    """Random tensors of these names and shapes (a ``torch.Generator`` draws them), scaled so that activations
    neither vanish nor explode: He-scaled matrices, small vectors, BatchNorm running variances around 1."""
    import torch

    state = {}
    for name, shape in shapes.items():
        if name.endswith("num_batches_tracked"):
            state[name] = torch.tensor(3)
        elif name.endswith("running_var"):
            state[name] = torch.rand(shape, generator=g) + 0.5
        elif len(shape) >= 2:
            state[name] = torch.randn(shape, generator=g) * math.sqrt(2.0 / math.prod(shape[1:]))
        else:
            state[name] = torch.randn(shape, generator=g) * 0.05
    return state


def write_random_checkpoints(folder: Path, seed: int = 0) -> Path:
    """Random weights under the official file names: He-scaled matrices (SuperPoint's filters zero-mean), small
    vectors; SuperGlue's residual updates damped and its final projection near 32 x the identity, so that it
    finds tens of mutual matches on neighbouring synthetic frames, most of them right (60-70 % within 20 px),
    as the official weights would, rather than none (plain He-initialised descriptors are all alike)."""
    import torch

    folder.mkdir(parents=True, exist_ok=True)
    g = torch.Generator().manual_seed(seed)
    for file in CHECKPOINTS:
        state = he_state(official_shapes(file), g)
        for weight in state.values():
            if weight.dim() == 4 and math.prod(weight.shape[1:]) > 1:  # SuperPoint: zero-mean filters respond to
                weight -= weight.mean(dim=(1, 2, 3), keepdim=True)  # texture, so descriptors differ
        if file.startswith("superglue"):
            for name in state:
                if name.endswith("mlp.3.weight") or name == "kenc.encoder.12.weight":
                    state[name] = state[name] * 0.2
            state["final_proj.weight"] = state["final_proj.weight"] + 32 * torch.eye(256)[:, :, None]
            state["bin_score"] = torch.tensor(0.3)
        torch.save(state, folder / file)
    return folder


# --------------------------------------------------------------------------------------------------- machine


def lscpu() -> dict[str, str]:
    out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    return {k.strip(): v.strip() for k, v in (line.split(":", 1) for line in out.splitlines() if ":" in line)}


def clock_ghz() -> float:
    """The CPU clock: lscpu's max MHz where the machine tells it, else /proc/cpuinfo's current MHz."""
    info = lscpu()
    if info.get("CPU max MHz"):
        return float(info["CPU max MHz"]) / 1000
    text = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").is_file() else ""
    found = re.findall(r"cpu MHz\s*:\s*([\d.]+)", text)
    return float(found[0]) / 1000 if found else float("nan")


def measure_peaks(threads: int) -> dict[str, float | int | str | bool]:
    """Measured: fp32 and bf16 4096^3 matrix products (GFLOP/s), a 256 MB copy and a matrix-vector product on
    4097^2 floats (GB/s), best of 3, at ``threads`` torch threads; theoretical from lscpu."""
    import torch

    torch.set_num_threads(threads)

    def best(fn, repeat: int = 3) -> float:
        fn()  # warm-up: oneDNN picks and caches its kernels on the first call
        return best_seconds(fn, repeat)

    n = 4096
    a, b = torch.randn(n, n), torch.randn(n, n)
    ab, bb = a.bfloat16(), b.bfloat16()
    x = torch.empty(64 << 20)
    y = torch.empty_like(x)
    k, v = torch.rand(4097, 4097), torch.rand(4097)
    info = lscpu()
    cores = int(info.get("Core(s) per socket", "1")) * int(info.get("Socket(s)", "1"))
    flags = info.get("Flags", "").split()
    ghz = clock_ghz()
    fp32_per_cycle = 64 if "avx512f" in flags else 32 if "avx2" in flags else 8
    return {
        "fp32 GFLOP/s": 2 * n**3 / best(lambda: a @ b) / 1e9,
        "bf16 GFLOP/s": 2 * n**3 / best(lambda: ab @ bb) / 1e9,
        "copy GB/s": 2 * x.numel() * 4 / best(lambda: y.copy_(x)) / 1e9,
        "mat-vec GB/s": k.numel() * 4 / best(lambda: torch.mv(k, v), 10) / 1e9,
        "theoretical fp32 GFLOP/s": min(threads, cores) * ghz * fp32_per_cycle,
        "theoretical bf16 GFLOP/s": min(threads, cores) * ghz * (1024 if "amx_bf16" in flags else 2 * fp32_per_cycle),
        "cores": cores, "used cores": min(threads, cores), "GHz": ghz,
        "model": info.get("Model name", platform.processor()),
        "amx": "amx_bf16" in flags, "avx512": "avx512f" in flags,
    }


def machine_section(peaks: dict) -> str:
    rows = [
        ["fp32 matrix product (4096^3)", f"{peaks['fp32 GFLOP/s']:.0f} GFLOP/s",
         f"{peaks['theoretical fp32 GFLOP/s']:.0f} GFLOP/s ({peaks['used cores']} core(s) x {peaks['GHz']:.2f} GHz x "
         "64: two AVX-512 FMA units)" if peaks["avx512"] else f"{peaks['theoretical fp32 GFLOP/s']:.0f} GFLOP/s"],
        ["bf16 matrix product (4096^3)", f"{peaks['bf16 GFLOP/s']:.0f} GFLOP/s",
         f"{peaks['theoretical bf16 GFLOP/s']:.0f} GFLOP/s (AMX-BF16: 1024 FLOP a cycle a core)" if peaks["amx"]
         else f"{peaks['theoretical bf16 GFLOP/s']:.0f} GFLOP/s"],
        ["memory copy (256 MB, read + write)", f"{peaks['copy GB/s']:.1f} GB/s", ""],
        ["matrix-vector product (4097^2 floats, 67 MB)", f"{peaks['mat-vec GB/s']:.1f} GB/s", ""],
    ]
    return (f"{peaks['model']}, {peaks['cores']} cores; the % of peak below is of the measured rows\n\n"
            + markdown(["peak", "measured", "theoretical"], rows))


# ---------------------------------------------------------------------------------------- the steps (child)


def instrument(times: dict[str, list[float]]) -> None:
    """Wrap the steps of whatever vpr_mcap is imported (this tree or the base commit's: the same names) so each
    call adds its wall seconds to ``times[step]`` and its process CPU seconds to ``times[step + " (CPU)"]``."""
    from vpr_mcap.matching.extractors import superpoint as sp
    from vpr_mcap.matching.matchers import superglue as sg

    def wrap(owner: object, attribute: str, step: str) -> None:
        original = getattr(owner, attribute)

        def timed(*args, **kwargs):
            t0, c0 = time.perf_counter(), time.process_time()
            out = original(*args, **kwargs)
            times.setdefault(step, []).append(time.perf_counter() - t0)
            times.setdefault(f"{step} (CPU)", []).append(time.process_time() - c0)
            return out

        setattr(owner, attribute, timed)

    for owner, attribute, step in (
        (sp.SuperPoint, "encode", "encoder"), (sp.SuperPoint, "heatmap", "detector head"),
        (sp.SuperPoint, "dense_descriptors", "descriptor head"), (sp, "select_keypoints", "NMS + top-k"),
        (sp, "sample_descriptors", "descriptor sampling"), (sp.SuperPoint, "forward", "frame total"),
        (sg.KeypointEncoder, "forward", "keypoint encoder"), (sg.AttentionalGNN, "forward", "GNN (18 layers)"),
        (sg, "log_optimal_transport", "Sinkhorn (100 iterations)"), (sg, "mutual_assignment", "mutual assignment"),
        (sg.SuperGlue, "forward", "pair total"),
    ):
        wrap(owner, attribute, step)


def steps_child(args: argparse.Namespace) -> int:
    """In a child process: extract the two real frames and match them ``--repeat`` times with the imported code;
    print a JSON line of the best seconds per step, the keypoint counts and the matches."""
    import cv2
    import torch

    from vpr_mcap.matching import get_method

    try:  # the process settings the code's own commands run with (older code has none: it ran without them)
        from vpr_mcap.memory import tune_for_batch_job
    except ImportError:
        pass
    else:
        tune_for_batch_job()
    torch.set_num_threads(args.threads)
    times: dict[str, list[float]] = {}
    method = get_method("superpoint-superglue", {"weights_dir": args.weights, "download": False},
                        runtime={"precision": args.precision, "device": "cpu"})
    # cv2.imread returns None only for a file that is not there: FRAMES are the shared copies
    images = [np.ascontiguousarray(cv2.imread(str(FRAMES / f))[:, :, ::-1]) for f in ("day0.jpg", "day1.jpg")]  # pyright: ignore[reportOptionalSubscript]
    method.match(*(method.extract(im[:64, :96].copy()) for im in images))  # warm-up: allocator, lazy init
    instrument(times)
    best: dict[str, float] = {}
    for _ in range(args.repeat):
        times.clear()
        features = [method.extract(im) for im in images]
        matches = method.match(*features)
        for step, values in times.items():
            name = step.removesuffix(" (CPU)")
            per = sum(values) / (2 if STEPS.get(name, ("pair",))[0] == "frame" or name == "frame total" else 1)
            best[step] = min(best.get(step, math.inf), per)
    import vpr_mcap

    out = {"code": str(Path(vpr_mcap.__file__).resolve().parents[1]), "seconds": best,
           "keypoints": [len(f) for f in features], "size": list(features[0].image_size),
           "matches": sorted(map(tuple, matches.indices.tolist())),
           "matched points": sorted(tuple(features[0].keypoints[i].tolist() + features[1].keypoints[j].tolist())
                                    for i, j in matches.indices.tolist())}
    print(json.dumps(out))
    return 0


def run_child(code: Path, argv: list[str], env: dict[str, str]) -> tuple[dict, float, float]:
    """This script as a child (``-m bench.paper``) timing the ``vpr_mcap`` of ``code``: its JSON line, wall and CPU
    seconds. The child's path holds this benchmark's own package (a link to it) and then ``code``, so the harness
    and its step names are this tree's whichever commit's code it times."""
    with tempfile.TemporaryDirectory(prefix="paper-child-") as links:
        (Path(links) / "bench").symlink_to(Path(__file__).resolve().parent, target_is_directory=True)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-P", "-m", "bench.paper", *argv], capture_output=True, text=True,
                              env={**os.environ, **env, "PYTHONPATH": f"{links}{os.pathsep}{code}"}, check=False)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"child {argv[:2]} with {code} failed:\n{done.stderr[-3000:]}")
    line = json.loads([ln for ln in done.stdout.splitlines() if ln.startswith("{")][-1])
    if Path(line["code"]) != code.resolve():
        raise SystemExit(f"child ran the code in {line['code']}, not {code}")
    return line, wall, (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def step_costs(h: int, w: int, m: int, n: int) -> dict[str, tuple[float, float]]:
    """(FLOPs, bytes of fp32 memory traffic) per step, estimated from the shapes: frame steps for one h x w
    image with ``m`` keypoints, pair steps for ``m`` and ``n`` keypoints. A convolution or matrix product
    reads its input and writes its output once; the transport reads the (m+1)(n+1) kernel twice an iteration."""
    def conv(cin: int, cout: int, k: int, hh: int, ww: int) -> tuple[float, float]:
        return 2 * hh * ww * cin * cout * k * k, 4 * hh * ww * (cin + 2 * cout)  # in, out, ReLU in place

    enc = [conv(1, 64, 3, h, w), conv(64, 64, 3, h, w), conv(64, 64, 3, h // 2, w // 2),
           conv(64, 64, 3, h // 2, w // 2), conv(64, 128, 3, h // 4, w // 4), conv(128, 128, 3, h // 4, w // 4),
           conv(128, 128, 3, h // 8, w // 8), conv(128, 128, 3, h // 8, w // 8)]
    pools = 4 * (64 * h * w * 1.25 + 64 * h * w / 4 * 1.25 + 128 * h * w / 16 * 1.25)
    hc, wc = h // 8, w // 8
    det = [conv(128, 256, 3, hc, wc), conv(256, 65, 1, hc, wc)]
    desc = [conv(128, 256, 3, hc, wc), conv(256, 256, 1, hc, wc)]
    total = lambda parts: (sum(p[0] for p in parts), sum(p[1] for p in parts))
    d, t = 256, m + n
    layer_flops = 2 * t * d * 3 * d + 2 * t * d * d + 2 * t * 2 * d * 2 * d + 2 * t * 2 * d * d  # qkv, merge, mlp
    layer_bytes = 4 * t * (d + 3 * d + d + d + 2 * d + 2 * d + d)
    attention_flops = 2 * (2 * m * n * d + 2 * n * m * d)  # 9 cross layers: QK^T and PV, both directions
    self_flops = 2 * (2 * m * m * d + 2 * n * n * d)
    kernel = (m + 1) * (n + 1)
    return {
        "encoder": (total(enc)[0], total(enc)[1] + pools),
        "detector head": (total(det)[0] + 5 * 65 * hc * wc, total(det)[1] + 4 * 2 * 64 * hc * wc),
        "descriptor head": (total(desc)[0] + 3 * 256 * hc * wc, total(desc)[1] + 4 * 2 * 256 * hc * wc),
        "NMS + top-k": (22 * h * w, 4 * 24 * h * w),  # 10 window passes and about 12 element-wise passes
        "descriptor sampling": (m * 256 * 12, 4 * m * 256 * 6),
        "keypoint encoder": (2 * t * (3 * 32 + 32 * 64 + 64 * 128 + 128 * 256 + 256 * 256), 4 * t * 1000),
        "GNN (18 layers)": (18 * layer_flops + 9 * attention_flops + 9 * self_flops, 18 * layer_bytes),
        "projection + scores": (2 * t * d * d + 2 * m * n * d, 4 * (2 * t * d + m * n)),
        "Sinkhorn (100 iterations)": (100 * 4 * kernel, 100 * 2 * 4 * kernel),
        "mutual assignment": (3 * kernel, 4 * 4 * kernel),
    }


def rate(step: str, seconds: float, costs: dict, peaks: dict, bf16: bool) -> str:
    """GFLOP/s and its % of the measured matrix-product peak (and of the theoretical one), or GB/s and % of the
    measured copy bandwidth, whichever share is larger (the step's bound)."""
    flops, traffic = costs[step]
    traffic = traffic / 2 if bf16 and step in ("encoder", "GNN (18 layers)") else traffic
    gflops, gbs = flops / seconds / 1e9, traffic / seconds / 1e9
    kind = "bf16" if bf16 and step in ("encoder", "detector head", "descriptor head", "GNN (18 layers)",
                                        "keypoint encoder") else "fp32"
    fpeak, theoretical = peaks[f"{kind} GFLOP/s"], peaks[f"theoretical {kind} GFLOP/s"]
    share_f, share_m = gflops / fpeak, gbs / peaks["copy GB/s"]
    if share_f >= share_m:
        return (f"{gflops:.0f} GFLOP/s, {100 * share_f:.0f} % of {fpeak:.0f} "
                f"({100 * gflops / theoretical:.0f} % of {theoretical:.0f})")
    return f"{gbs:.1f} GB/s, {100 * share_m:.0f} % of {peaks['copy GB/s']:.1f}"


def steps_section(args: argparse.Namespace, base: Path, weights: Path, peaks: dict) -> tuple[str, dict]:
    results, loads = {}, []
    variants = {f"{args.base} (fp32)": (base, "fp32"), "this tree, fp32": (ROOT, "fp32"),
                "this tree, bf16": (ROOT, "bf16")}
    for name, (code, precision) in variants.items():
        argv = ["--child-steps", "--precision", precision, "--weights", str(weights), "--threads", str(args.threads),
                "--repeat", str(args.repeat)]
        results[name], _, _ = run_child(code, argv, {})
        loads.append(load_average())
    first = results[f"{args.base} (fp32)"]
    w, h = first["size"]
    m, n = first["keypoints"]
    costs = step_costs(h, w, m, n)
    rows = []
    for step, (kind, what) in [*STEPS.items(), ("frame total", ("frame", "")), ("pair total", ("pair", ""))]:
        base_s = first["seconds"].get(step, math.nan)
        if step.endswith("total"):
            what = "per frame (extract)" if kind == "frame" else "per pair (match)"
            cells = [f"**{base_s:.2f}**"]
            for name in list(variants)[1:]:
                value = results[name]["seconds"][step]
                cells += [f"**{value:.2f}**", f"**{base_s / value:.1f}x**"]
            cpu = [results[name]["seconds"][f"{step} (CPU)"] for name in variants]
            rows.append([f"**{kind} total**", what, *cells, "CPU s: " + " / ".join(f"{c:.2f}" for c in cpu)
                         + f" ({cpu[0] / cpu[1]:.1f}x, {cpu[0] / cpu[2]:.1f}x)"])
            continue
        if kind == "pair" and step == "projection + scores":
            for r in results.values():  # the remainder of the pair: final projection and score matrix
                s = r["seconds"]
                s[step] = s["pair total"] - sum(s.get(x, 0.0) for x, (k, _) in STEPS.items() if k == "pair"
                                                and x != step)
            base_s = first["seconds"][step]
        cells = [f"{base_s:.3f}"]
        for name in list(variants)[1:]:
            value = results[name]["seconds"].get(step, math.nan)
            cells += [f"{value:.3f}", f"{base_s / value:.1f}x"]
        peak_cells = " / ".join(rate(step, results[name]["seconds"][step], costs, peaks, "bf16" in name)
                                for name in list(variants)[1:])
        rows.append([step, what, *cells, peak_cells])
    same = first["matches"] == results["this tree, fp32"]["matches"]
    bf = results["this tree, bf16"]["matches"]
    points = [set(map(tuple, r["matched points"])) for r in (results["this tree, fp32"], results["this tree, bf16"])]
    shared = len(points[0] & points[1]) / max(len(points[0]), 1)  # by keypoint position: bf16 moves keypoints
    head = (f"The two real RobotCar frames ({w}x{h}, {m} and {n} keypoints), {args.threads} torch thread(s), best of "
            f"{args.repeat}; seconds per frame (frame steps) and per pair; load average after each code: "
            f"{', '.join(loads)}. Matches: {args.base} {len(first['matches'])}, this tree fp32 "
            f"{len(results['this tree, fp32']['matches'])} ({'identical' if same else 'DIFFERENT'}), bf16 {len(bf)} "
            f"({100 * shared:.1f} % of the fp32 matches)")
    table = markdown(["step", "what", f"{args.base} s", "fp32 s", "fp32 vs base", "bf16 s", "bf16 vs base",
                      "rate: % of the measured (theoretical) peak, fp32 / bf16"], rows)
    return head + "\n\n" + table, results


def projection_section(results: dict, threads: int) -> str:
    rows = []
    for name, r in results.items():
        s = r["seconds"]
        wall = 800 * s["frame total"] + 400 * s["pair total"]
        cpu = 800 * s["frame total (CPU)"] + 400 * s["pair total (CPU)"]
        rows.append([name, f"{s['frame total']:.2f}", f"{s['pair total']:.2f}", f"{wall / 3600:.2f} h",
                     f"{s['frame total (CPU)']:.2f}", f"{s['pair total (CPU)']:.2f}", f"{cpu / 3600:.2f} h"])
    return (f"One EE5346 list: 800 frames x s/frame + 400 pairs x s/pair, from the step totals above ({threads} "
            "torch thread(s)): at the wall seconds this run saw, and at the process's CPU seconds (what the list "
            "costs in core-hours, and its wall time on that many idle cores when the threads scale). The writer, "
            "depth and RANSAC add about 0.1-0.3 s a frame (docs/benchmarks.md, 'Scale').\n\n"
            + markdown(["code", "s/frame", "s/pair", "one list (wall)", "CPU s/frame", "CPU s/pair",
                        "one list (CPU)"], rows))


# ------------------------------------------------------------------------------------------------ end to end


def synthetic_drives(root: Path, frames: int, env: dict[str, str]) -> tuple[Path, Path]:
    """``vpr-mcap synth --image-size 1280x960`` day and night (2 m to the side), then ``vpr-mcap convert``."""
    out = []
    for name, seed, condition, offset in (("day", 1, "day", "0"), ("night", 2, "night", "2")):
        src = root / f"src-{name}"
        cli(ROOT, ["synth", "-o", str(src), "--frames", str(frames), "--condition", condition, "--seed", str(seed),
                   "--lateral-offset", offset, "--image-size", f"{SIZE[0]}x{SIZE[1]}", "-q"], env)
        out.append(root / f"{name}.mcap")
        cli(ROOT, ["convert", str(next(p for p in src.iterdir() if p.is_dir())), "-o", str(out[-1]), "-q"], env)
    return out[0], out[1]


def cli(code: Path, argv: list[str], env: dict[str, str]) -> tuple[float, float, str]:
    """``vpr-mcap ARGV`` with ``code`` first on the path, as its own process: wall and CPU seconds, stdout."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # -P: no current directory on the path, so PYTHONPATH alone says whose vpr_mcap runs
    done = subprocess.run([sys.executable, "-P", "-c", "import sys; from vpr_mcap.cli import main; sys.exit(main())",
                           *argv], capture_output=True, text=True, check=False,
                          env={**os.environ, **env, "PYTHONPATH": str(code)})
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"vpr-mcap {' '.join(argv[:3])} ({code}) failed:\n{done.stderr[-3000:]}")
    return wall, (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime), done.stdout


def pair_counts(path: Path) -> dict[tuple[int, int], tuple[int, int]]:
    """(query, reference) -> (raw matches, after RANSAC) of an annotated file."""
    from vpr_mcap.learn.export import iter_pair_features

    return {(p.query_timestamp, p.reference_timestamp): (p.n_matches_raw, p.n_matches_ransac)
            for p in iter_pair_features(path)}


def found(report: object, key: str) -> object:
    """The first value of ``key`` anywhere in a JSON object (annotate's report may sit one level down)."""
    if isinstance(report, dict):
        if key in report:
            return report[key]
        for value in report.values():
            hit = found(value, key)
            if hit is not None:
                return hit
    return None


def e2e_section(args: argparse.Namespace, base: Path, weights: Path, root: Path) -> str:
    env = {"VPR_MCAP_WEIGHTS": str(weights), "OMP_NUM_THREADS": str(args.threads)}
    query, reference = synthetic_drives(root, args.frames, env)
    variants = {args.base: (base, "fp32"), "this tree, fp32": (ROOT, "fp32"), "this tree, bf16": (ROOT, "bf16")}
    for name, (code, _) in variants.items():
        runs = subprocess.run([sys.executable, "-P", "-c", "import vpr_mcap; print(vpr_mcap.__file__)"], text=True,
                              capture_output=True, env={**os.environ, "PYTHONPATH": str(code)}, check=True).stdout
        if Path(runs.strip()).resolve().parents[1] != code.resolve():
            raise SystemExit(f"the {name} run would import {runs.strip()}, not the code in {code}")
    rows: list[list[str]] = []
    counts: dict[str, dict] = {}
    turns: dict[str, list[tuple[float, float, dict, str]]] = {name: [] for name in variants}
    for turn in range(args.e2e_repeat):  # the codes in turns, so that a slow spell of the machine hits each
        for i, (name, (code, precision)) in enumerate(variants.items()):
            cache, out = root / f"cache-{i}-{turn}", root / f"out-{i}-{turn}.vpr.mcap"
            wall, cpu, stdout = cli(code, ["annotate", str(query), "--reference", str(reference), "-o", str(out),
                                           "--matcher", "superpoint-superglue", "--precision", precision,
                                           "--max-pairs", str(args.max_pairs), "--cache-dir", str(cache),
                                           "--device", "cpu", "--json"], env)
            counts[name] = pair_counts(out)
            turns[name].append((wall, cpu, json.loads(stdout), load_average()))
    info = {name: min(runs, key=lambda r: r[0]) for name, runs in turns.items()}  # each code's fastest turn
    base_wall, base_cpu = info[args.base][0], info[args.base][1]
    keys = sorted(counts[args.base])
    for name in variants:
        wall, cpu, report, load = info[name]
        raw = [counts[name][k][0] for k in keys]
        ref = [counts[args.base][k][0] for k in keys]
        equal = sum(a == b for a, b in zip(raw, ref, strict=True))
        change = np.mean([abs(a - b) / max(b, 1) for a, b in zip(raw, ref, strict=True)])
        each = " / ".join(f"{r[0]:.0f}" for r in turns[name])
        rows.append([name, each, f"{wall:.0f}", f"{cpu:.0f}", f"**{base_wall / wall:.2f}x**", f"{base_cpu / cpu:.2f}x",
                     f"{equal}/{len(keys)}", f"{100 * change:.1f} %", f"{sum(raw)}", load])
    frames, pairs = found(info[args.base][2], "n_frames"), found(info[args.base][2], "n_pairs")
    head = (f"`vpr-mcap annotate --matcher superpoint-superglue` on two synthetic {SIZE[0]}x{SIZE[1]} drives of "
            f"{args.frames} frames (day, and night 2 m to the side), {pairs} pairs over {frames} frames, each code "
            f"from an empty cache in its own process, OMP_NUM_THREADS={args.threads}; {args.e2e_repeat} turn(s), "
            f"the best of each code compared")
    return head + "\n\n" + markdown(["code", "wall s (each turn)", "best wall s", "CPU s", "wall vs base",
                                     "CPU vs base",
                                     "pairs with the base's raw match count", "mean abs. change of raw matches",
                                     "raw matches, all pairs", "load average after"], rows)


# ---------------------------------------------------------------------------------------------- demo parity


def demo_section(args: argparse.Namespace, weights: Path, root: Path) -> str:
    from scipy.stats import spearmanr

    from vpr_mcap.choices import Precision
    from vpr_mcap.demo import TEST_LIST, DemoConfig, run_demo
    from vpr_mcap.matching import MatchingConfig

    os.environ["VPR_MCAP_WEIGHTS"] = str(weights)
    scores, counts, speed = {}, {}, {}
    for precision in ("fp32", "bf16"):
        result = run_demo(root / f"demo-{precision}", DemoConfig(frames=args.demo_frames, matching=MatchingConfig(
                                                                 matcher="superpoint-superglue",
                                                                 precision=Precision(precision))))
        for r in result.evaluation.results[TEST_LIST]:
            scores.setdefault(r.method, {})[precision] = r.scores
        speed[precision] = result.annotate_report.pairs_per_s
        counts[precision] = {}
        for path in sorted((root / f"demo-{precision}").rglob("*.vpr.mcap")):
            counts[precision].update({(path.name, *k): v for k, v in pair_counts(path).items()})
    keys = sorted(counts["fp32"])
    raw = [[counts[p][k][0] for k in keys] for p in ("fp32", "bf16")]
    rho = spearmanr(raw[0], raw[1]).statistic  # pyright: ignore[reportAttributeAccessIssue]  # scipy stub: a tuple
    change = np.mean([abs(b - a) / max(a, 1) for a, b in zip(*raw, strict=True)])
    table = [[m, f"{100 * s['fp32'].ap:.1f}", f"{100 * s['bf16'].ap:.1f}", f"{100 * s['fp32'].r_at_100p:.1f}",
              f"{100 * s['bf16'].r_at_100p:.1f}"] for m, s in scores.items()]
    return (f"`vpr-mcap demo --matcher superpoint-superglue`, {args.demo_frames} frames per drive at 320x240 "
            f"(random weights as above), held-out pairs; {len(keys)} pairs: Spearman of raw match counts bf16 vs fp32 "
            f"{rho:.3f}, mean abs. change {100 * change:.1f} %; annotate pairs/s fp32 {speed['fp32']:.2f}, bf16 "
            f"{speed['bf16']:.2f}; load average after: {load_average()}\n\n"
            + markdown(["method", "AP fp32", "AP bf16", "R@100P fp32", "R@100P bf16"], table))


# ---------------------------------------------------------------------------------------------------- main


def base_code(commit: str, root: Path) -> Path:
    """A ``git archive`` of ``commit`` (its real code, untouched) unpacked under ``root``."""
    target = root / f"base-{commit}"
    target.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(target)], input=archive, check=True)
    return target


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--base", default="ea4ee8b", help="the commit to compare against")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch threads (default: the cores)")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each step table (best)")
    ap.add_argument("--e2e-repeat", type=int, default=1, help="turns of the end-to-end runs (best of each code)")
    ap.add_argument("--frames", type=int, default=3, help="frames per synthetic drive (end to end)")
    ap.add_argument("--max-pairs", type=int, default=4)
    ap.add_argument("--demo-frames", type=int, default=30)
    ap.add_argument("--skip-steps", action="store_true")
    ap.add_argument("--skip-e2e", action="store_true")
    ap.add_argument("--skip-demo", action="store_true")
    ap.add_argument("--keep", type=Path, help="work in this folder and keep it (default: a temporary one)")
    ap.add_argument("--official-weights", type=Path, help="a folder with the official superpoint_v1.pth and "
                    "superglue_outdoor.pth to use instead of random ones (parity on real weights)")
    ap.add_argument("--child-steps", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--precision", default="fp32", help=argparse.SUPPRESS)
    ap.add_argument("--weights", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child_steps:
        return steps_child(args)
    print(f"python {platform.python_version()}, {args.threads} torch thread(s), load average at start: "
          f"{load_average()}\n", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        if args.keep:
            shutil.rmtree(root, ignore_errors=True)
        root.mkdir(parents=True, exist_ok=True)
        weights = args.official_weights or write_random_checkpoints(root / "weights")
        base = base_code(args.base, root)
        peaks = measure_peaks(args.threads)
        print(machine_section(peaks) + "\n", flush=True)
        if not args.skip_steps:
            table, results = steps_section(args, base, weights, peaks)
            print(table + "\n", flush=True)
            print(projection_section(results, args.threads) + "\n", flush=True)
        if not args.skip_e2e:
            print(e2e_section(args, base, weights, root) + "\n", flush=True)
        if not args.skip_demo:
            print(demo_section(args, weights, root) + "\n", flush=True)
    print(f"load average at the end: {load_average()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
