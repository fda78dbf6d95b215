"""Hand-made, tiny RobotCar traversal folders for converter tests (known values, easy to break)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from vpr_mcap_converters.robotcar.files import INS_HEADER
from vpr_mcap_converters.synthetic import mosaic_gbrg

T0_US = 1418132462000000  # 2014-12-09 13:41:02 UTC
CAMERA_HZ, LMS_HZ, INS_HZ = 16, 50, 50
FX, FY, CX, CY = 40.0, 41.0, 16.0, 12.0
EXTRINSICS = {
    "stereo": "0 0 0 0 0 0",
    "ins": "-1.7132 0.1181 1.1948 -0.0125 0.0400 0.0050",
    "lms_front": "1.7589 0.2268 1.0411 -0.0437 -1.4572 0.0356",
    "ldmrs": "1.5349 0.0090 1.3777 0.0205 0.0767 -0.0299",
}


def stamps(hz: float, seconds: float, offset_us: int = 0) -> list[int]:
    """Timestamps (µs) at ``hz`` over ``seconds``, starting ``offset_us`` after T0."""
    return [T0_US + offset_us + round(i * 1e6 / hz) for i in range(int(seconds * hz))]


def ins_row(ts: int, i: int, status: str = "INS_SOLUTION_GOOD") -> str:
    """A plausible ins.csv row: driving north at 10 m/s with a slow yaw."""
    north, east = 5735000.0 + 0.2 * i, 620000.0 + 0.01 * i
    return (
        f"{ts},{status},51.76{i:04d},-1.25{i:04d},110.5,{north:.4f},{east:.4f},-110.5,30U,"
        f"10.0,0.1,0.0,0.01,-0.02,{0.1 + 0.001 * i:.6f}"
    )


def make_traversal(root: Path, seconds: float = 0.5, width: int = 32, height: int = 24, seed: int = 0) -> Path:
    """Write a RobotCar-layout folder: centre camera, lms_front, ldmrs, INS, models, extrinsics."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    (root / "stereo" / "centre").mkdir(parents=True)
    cam = stamps(CAMERA_HZ, seconds, 1000)
    for ts in cam:
        rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        cv2.imwrite(str(root / "stereo" / "centre" / f"{ts}.png"), mosaic_gbrg(rgb))
    (root / "stereo.timestamps").write_text("".join(f"{ts} 1\n" for ts in cam))
    for name, n in (("lms_front", 181), ("ldmrs", 60)):
        (root / name).mkdir()
        ts_list = stamps(LMS_HZ, seconds, 300 if name == "lms_front" else 700)
        for ts in ts_list:
            rng.normal(size=(n, 3)).astype("<f8").tofile(root / name / f"{ts}.bin")
        (root / f"{name}.timestamps").write_text("".join(f"{ts} 1\n" for ts in ts_list))
    (root / "gps").mkdir()
    rows = [ins_row(ts, i, "INS_SOLUTION_GOOD" if i % 7 else "INS_ALIGNMENT_COMPLETE")
            for i, ts in enumerate(stamps(INS_HZ, seconds))]
    (root / "gps" / "ins.csv").write_text(INS_HEADER + "\n" + "\n".join(rows) + "\n")
    (root / "models").mkdir()
    (root / "models" / "stereo_narrow_left.txt").write_text(
        f"{FX} {FY} {CX} {CY}\n0 0 1 0\n1 0 0 0\n0 1 0 0\n0 0 0 1\n"
    )
    (root / "extrinsics").mkdir()
    for name, line in EXTRINSICS.items():
        (root / "extrinsics" / f"{name}.txt").write_text(line + "\n")
    return root
