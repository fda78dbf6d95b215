"""OpenCV keypoints and descriptors as :class:`Features`: what the SIFT and ORB extractors share."""

from __future__ import annotations

import numpy as np

from vpr_mcap.matching.base import Features


def keypoints_to_features(
    kps: tuple, desc: np.ndarray | None, dim: int, dtype: type, shape: tuple[int, ...]
) -> Features:
    """OpenCV keypoints + descriptors -> :class:`Features` (score = detector response)."""
    xy = np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2)
    scores = np.array([k.response for k in kps], dtype=np.float32)
    if desc is None:
        desc = np.zeros((0, dim), dtype=dtype)
    return Features(xy, desc.astype(dtype), scores, (shape[1], shape[0]))
