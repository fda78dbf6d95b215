"""OpenCV keypoints and descriptors as :class:`Features`: what the SIFT and ORB extractors share."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any, ClassVar

import numpy as np

from vpr_mcap.matching.base import Features, options_key, to_gray_uint8
from vpr_mcap.registry import Configured


def keypoints_to_features(
    kps: tuple, desc: np.ndarray | None, dim: int, dtype: type, shape: tuple[int, ...]
) -> Features:
    """OpenCV keypoints + descriptors -> :class:`Features` (score = detector response)."""
    xy = np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2)
    scores = np.array([k.response for k in kps], dtype=np.float32)
    if desc is None:
        desc = np.zeros((0, dim), dtype=dtype)
    return Features(xy, desc.astype(dtype), scores, (shape[1], shape[0]))


class OpenCvExtractor(Configured):
    """An OpenCV ``Feature2D`` made from the options (:meth:`detector`) run on the gray image, its descriptors
    ``descriptor`` = (length, dtype) each; the features are cached under the name, version and options."""

    version = "1"
    descriptor: ClassVar[tuple[int, type]]

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self._detector = self.detector()

    def detector(self) -> Any:
        """The OpenCV detector and descriptor for ``self.config``."""
        raise NotImplementedError

    def config_key(self) -> str:
        # self.config is the subclass's Config dataclass, which the base cannot name:
        return options_key(self.name, self.version, asdict(self.config))  # type: ignore[attr-defined]

    def extract(self, image_rgb: np.ndarray) -> Features:
        gray = to_gray_uint8(image_rgb)
        kps, desc = self._detector.detectAndCompute(gray, None)
        return keypoints_to_features(kps, desc, *self.descriptor, gray.shape)
