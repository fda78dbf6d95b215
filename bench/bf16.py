"""What bfloat16 costs against float32 on this CPU, natively and with the CPU capped at AVX2 (no native bf16).

    python -m bench.bf16 [--repeat 3] [--side 640]

Each setting runs in its own process (the caps are read when torch loads): the machine as it is, and under
the AVX2 emulation of ``tests/cpu_emulation.py`` (an AVX2-only CPU such as AMD EPYC family 23 has neither
AVX512-BF16 nor AMX). In each: ALIKED+LightGlue's match of the real cross-season RobotCar pair and a SuperPoint
extraction (random weights: the cost does not depend on them), in fp32 and bf16 alternately, best of
``--repeat``, one torch thread; and what ``--precision auto`` chose there. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def measure(repeat: int, side: int) -> dict:
    """ms per match and per extraction in fp32 and bf16, in this process's environment."""
    import cv2
    import numpy as np
    import torch

    from vpr_mcap.matching import get_method
    from vpr_mcap.matching.preprocess import resize
    from vpr_mcap.matching.runtime import bf16_emulated_because
    from vpr_mcap.timing import Timer

    torch.set_num_threads(1)
    frames = Path(os.environ.get("VPR_MCAP_SHARED", ROOT.parent / "shared")) / "data" / "robotcar_frames"
    images = []
    for name in ("day0.jpg", "day1.jpg"):
        bgr = cv2.imread(str(frames / name))
        if bgr is None:
            raise SystemExit(f"{frames / name}: not present (the shared RobotCar frames)")
        images.append(resize(np.ascontiguousarray(bgr[:, :, ::-1]), np.eye(3), side)[0])
    methods = {p: get_method("aliked-lightglue", runtime={"device": "cpu", "precision": p}) for p in ("fp32", "bf16")}
    features = [methods["fp32"].extract(im) for im in images]  # ALIKED stays float32 under every precision
    points = {p: get_method("superpoint-superglue", {"random_weights": True, "max_keypoints": 2048},
                            runtime={"device": "cpu", "precision": p}) for p in ("fp32", "bf16")}
    times: dict[str, dict[str, list[float]]] = {"match": {"fp32": [], "bf16": []},
                                                "superpoint": {"fp32": [], "bf16": []}}
    for p in ("fp32", "bf16"):  # warm-up: lazy initialisation, oneDNN's primitive cache
        methods[p].match(*features)
        points[p].extract(images[0])
    for _ in range(repeat):
        for p in ("fp32", "bf16"):  # alternating: a load that comes and goes hits both alike
            with Timer() as t:
                methods[p].match(*features)
            times["match"][p].append(t.seconds)
            with Timer() as t:
                points[p].extract(images[0])
            times["superpoint"][p].append(t.seconds)
    auto = get_method("aliked-lightglue", runtime={"device": "cpu", "precision": "auto"}).runtime()
    return {"emulated_because": bf16_emulated_because("cpu"), "auto": auto["matcher_precision"],
            "ms": {part: {p: 1000 * min(v) for p, v in by.items()} for part, by in times.items()},
            "keypoints": len(features[0])}


def run_child(env: dict[str, str], repeat: int, side: int) -> dict:
    out = subprocess.run([sys.executable, "-m", "bench.bf16", "--child", "--repeat", str(repeat), "--side", str(side)],
                         cwd=ROOT, env={**os.environ, **env}, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description="what bfloat16 costs against float32, natively and capped at AVX2")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--side", type=int, default=640)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args.repeat, args.side)))
        return
    sys.path.insert(0, str(ROOT))
    from tests.cpu_emulation import avx2_environment

    rows = []
    for setting, env in (("this CPU", {}), ("capped at AVX2", avx2_environment())):
        r = run_child(env, args.repeat, args.side)
        native = "no: " + r["emulated_because"] if r["emulated_because"] else "yes"
        for part, what in (("match", f"LightGlue match ({r['keypoints']} ALIKED keypoints)"),
                           ("superpoint", "SuperPoint extraction (2048 keypoints)")):
            ms = r["ms"][part]
            rows.append(f"| {setting} | {native} | {r['auto']} | {what} | {ms['fp32']:.0f} | {ms['bf16']:.0f} | "
                        f"{ms['bf16'] / ms['fp32']:.2f} |")
    load = os.getloadavg()[0]
    print(f"{args.side} px, best of {args.repeat}, 1 torch thread; load average {load:.1f} at the end\n")
    print("| CPU | native bf16 | auto chose | part | fp32 ms | bf16 ms | bf16 / fp32 |")
    print("|---|---|---|---|---:|---:|---:|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
