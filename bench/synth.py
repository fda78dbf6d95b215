"""Time ``write_traversal`` (20 and 200 frames at 320x240) and one 1280x960 render, wall and CPU.

Run: ``python -m bench.synth``. CPU time is the number to compare on a shared machine.
"""

from __future__ import annotations

import argparse
import resource
import tempfile

import numpy as np

from vpr_mcap.timing import Timer
from vpr_mcap_converters.synthetic import SynthConfig, SyntheticWorld, camera_matrix, trajectory, write_traversal


def _timed(fn) -> tuple[float, float]:
    with Timer() as timer:
        fn()
    return timer.seconds, timer.cpu_seconds


def main() -> None:
    argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0]).parse_args()  # --help; no options
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for frames in (20, 200):
            cfg = SynthConfig(frames=frames)
            wall, cpu = _timed(lambda cfg=cfg: write_traversal(tmp, cfg, overwrite=True))
            rows.append((f"write_traversal {frames} frames 320x240", wall, cpu, frames / wall))
    world = SyntheticWorld(0, seed=0)
    traj = trajectory(SynthConfig())
    T = traj.vehicle_poses(np.array([traj.t_ref_us]))[0]
    for size in ((320, 240), (1280, 960)):
        for condition in ("day", "night"):
            wall, cpu = _timed(lambda size=size, condition=condition:
                               world.render(T, camera_matrix(size), size, condition, 1))
            rows.append((f"render {size[0]}x{size[1]} {condition}", wall, cpu, 1 / wall))
    print("| work | wall s | CPU s | frames/s (wall) |\n|---|---|---|---|")
    for name, wall, cpu, rate in rows:
        print(f"| {name} | {wall:.2f} | {cpu:.2f} | {rate:.1f} |")
    print(f"\npeak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
