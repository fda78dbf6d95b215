"""Where the project's shared, read-only real data lives (``shared/`` beside the checkout).

CI lays a copy of ``shared/`` next to the clone; a developer can point elsewhere with ``VPR_MCAP_SHARED``.
"""

from __future__ import annotations

import os
from pathlib import Path


def shared_dir() -> Path:
    """``$VPR_MCAP_SHARED``, else ``<repo>/../shared``."""
    env = os.environ.get("VPR_MCAP_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared"


SHARED = shared_dir()
EE5346 = SHARED / "data" / "ee5346"
ROBOTCAR_FRAMES = SHARED / "data" / "robotcar_frames"
CHECKPOINT_MANIFEST = SHARED / "reference" / "superpoint_superglue_state_dicts.json"


def robotcar_pair(side: int) -> list:
    """The two real RobotCar frames (cross-season; RGB, stored 1280x800 with the bonnet cut) shrunk so the longer
    side is ``side``; the test is skipped when the shared data is absent."""
    import cv2
    import numpy as np
    import pytest

    from vpr_mcap.matching.preprocess import resize

    images = []
    for name in ("day0.jpg", "day1.jpg"):
        img = cv2.imread(str(ROBOTCAR_FRAMES / name))
        if img is None:
            pytest.skip("RobotCar frames not present")
        images.append(resize(np.ascontiguousarray(img[:, :, ::-1]), np.eye(3), side)[0])
    return images
