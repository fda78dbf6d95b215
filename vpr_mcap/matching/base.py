"""The matching interface: features of one image (an :class:`Extractor`, per frame), matches between two
(a :class:`Matcher`, per pair), and the image conversions extractors share.

Extractors live in ``matching/extractors/``, matchers in ``matching/matchers/``, each registered as a plugin
(:mod:`vpr_mcap.registry`); a method (:mod:`vpr_mcap.matching.methods`) is one of each. A plugin class that sets
``thread_safe = True`` (its calls change no state of the instance) is called from several threads of one
process at once by annotate's default executor; any other is called one thread at a time.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass
class Features:
    """Keypoints (N,2) pixel xy, descriptors (N,D), scores (N,) of one image of size (W, H)."""

    keypoints: np.ndarray
    descriptors: np.ndarray
    scores: np.ndarray
    image_size: tuple[int, int]

    def __post_init__(self) -> None:
        self.keypoints = np.asarray(self.keypoints, dtype=np.float32).reshape(-1, 2)
        self.scores = np.asarray(self.scores, dtype=np.float32).reshape(-1)
        self.descriptors = np.asarray(self.descriptors)
        if self.descriptors.dtype != np.uint8:
            self.descriptors = self.descriptors.astype(np.float32)
        if self.descriptors.ndim != 2 or len(self.descriptors) != len(self.keypoints):
            raise ValueError(f"{len(self.keypoints)} keypoints but descriptors of shape {self.descriptors.shape}")
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        if len(self.scores) != len(self.keypoints):
            raise ValueError(f"{len(self.keypoints)} keypoints but {len(self.scores)} scores")

    def __len__(self) -> int:
        return len(self.keypoints)

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """Flat arrays for an ``.npz`` (the per-frame cache stores these)."""
        return {
            f"{prefix}keypoints": self.keypoints,
            f"{prefix}descriptors": self.descriptors,
            f"{prefix}scores": self.scores,
            f"{prefix}image_size": np.asarray(self.image_size, dtype=np.int64),
        }

    @classmethod
    def from_arrays(cls, arrays: Any, prefix: str = "") -> Features:
        """Inverse of :meth:`to_arrays`."""
        return cls(
            keypoints=arrays[f"{prefix}keypoints"],
            descriptors=arrays[f"{prefix}descriptors"],
            scores=arrays[f"{prefix}scores"],
            image_size=(int(arrays[f"{prefix}image_size"][0]), int(arrays[f"{prefix}image_size"][1])),
        )

    def save(self, path: str | Path) -> None:
        """Write to ``path`` (``.npz``), atomically."""
        from vpr_mcap.io.atomic import atomic_output

        with atomic_output(path) as (_, handle):
            # numpy's stub matches **arrays against allow_pickle:
            np.savez(handle, **self.to_arrays())  # pyright: ignore[reportArgumentType]

    @classmethod
    def load(cls, path: str | Path) -> Features:
        """Read a file written by :meth:`save`."""
        with np.load(path) as arrays:
            return cls.from_arrays(arrays)


@dataclass
class Matches:
    """Index pairs (M,2) into features a and b, with a confidence per match (M,)."""

    indices: np.ndarray
    scores: np.ndarray

    def __post_init__(self) -> None:
        self.indices = np.asarray(self.indices, dtype=np.int64).reshape(-1, 2)
        self.scores = np.asarray(self.scores, dtype=np.float32).reshape(-1)

    def __len__(self) -> int:
        return len(self.indices)


@runtime_checkable
class Extractor(Protocol):
    """Keypoints and descriptors of one RGB image (per frame: cached under :meth:`config_key`)."""

    name: str

    def config_key(self) -> str:
        """A string that changes whenever the extracted features would change."""
        ...

    def extract(self, image_rgb: np.ndarray) -> Features: ...


@runtime_checkable
class Matcher(Protocol):
    """Matches between two feature sets (per pair)."""

    name: str

    def match(self, a: Features, b: Features) -> Matches: ...


def options_key(name: str, version: str, options: dict[str, Any]) -> str:
    """``name-version-hash(options)``: a short, stable cache key for a configuration."""
    blob = json.dumps(options, sort_keys=True, default=str).encode()
    return f"{name}-{version}-{hashlib.sha1(blob).hexdigest()[:10]}"


def no_matches() -> Matches:
    """The empty match set (a feature set without keypoints matches nothing)."""
    return Matches(np.zeros((0, 2)), np.zeros(0))


def to_gray_float(image_rgb: np.ndarray) -> np.ndarray:
    """(H,W,3) uint8 RGB or (H,W) gray -> (H,W) float32 in [0, 1]: OpenCV's uint8 gray / 255.

    Rounded to uint8 first because that is the tensor the authors' SuperPoint code is given
    (an OpenCV grayscale image divided by 255).
    """
    return to_gray_uint8(image_rgb).astype(np.float32) / 255.0


def to_gray_uint8(image_rgb: np.ndarray) -> np.ndarray:
    """(H,W,3) uint8 RGB or (H,W) gray -> (H,W) uint8 gray (OpenCV's weights)."""
    import cv2

    image = check_image(image_rgb)
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


def to_rgb_uint8(image_rgb: np.ndarray) -> np.ndarray:
    """(H,W,3) uint8 RGB or (H,W) gray -> (H,W,3) uint8 RGB (gray copied into each channel)."""
    image = check_image(image_rgb)
    return np.repeat(image[:, :, None], 3, axis=2) if image.ndim == 2 else image


def check_image(image: np.ndarray) -> np.ndarray:
    """Accept (H,W) or (H,W,3) uint8 images only; anything else is a caller bug."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"expected an (H,W,3) RGB or (H,W) uint8 image, got {image.dtype} {image.shape}")
    return np.ascontiguousarray(image)
