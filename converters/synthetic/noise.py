"""Integer hashing and value noise: procedural texture as a pure function of world coordinates.

Everything here is stateless, so the same world point gets the same value in every traversal and
from every viewpoint.
"""

from __future__ import annotations

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MUL1 = np.uint64(0xBF58476D1CE4E5B9)
_MUL2 = np.uint64(0x94D049BB133111EB)


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser: a cheap, well-spread bijection of uint64."""
    x = x ^ (x >> np.uint64(30))
    x = x * _MUL1
    x = x ^ (x >> np.uint64(27))
    x = x * _MUL2
    return x ^ (x >> np.uint64(31))


def hash_u64(*keys: np.ndarray | int) -> np.ndarray:
    """Hash integer keys (broadcast together) to uint64; order matters."""
    with np.errstate(over="ignore"):
        arrays = [np.atleast_1d(np.asarray(k)).astype(np.int64).astype(np.uint64) for k in keys]
        h = np.full(np.broadcast_shapes(*(a.shape for a in arrays)), _GOLDEN, dtype=np.uint64)
        for a in arrays:
            h = _mix(h ^ (a + _GOLDEN))
    return h


def hash_uniform(*keys: np.ndarray | int) -> np.ndarray:
    """Hash integer keys to floats uniform in [0, 1)."""
    return (hash_u64(*keys) >> np.uint64(11)).astype(np.float64) * (1.0 / 2.0**53)


def value_noise(u: np.ndarray, v: np.ndarray, scale: float, key: np.ndarray | int) -> np.ndarray:
    """Smooth 2-D value noise in [0, 1] with lattice spacing ``scale`` metres."""
    su, sv = np.asarray(u) / scale, np.asarray(v) / scale
    iu, iv = np.floor(su), np.floor(sv)
    fu, fv = su - iu, sv - iv
    fu, fv = fu * fu * (3 - 2 * fu), fv * fv * (3 - 2 * fv)
    iu, iv = iu.astype(np.int64), iv.astype(np.int64)
    c00 = hash_uniform(key, iu, iv)
    c10 = hash_uniform(key, iu + 1, iv)
    c01 = hash_uniform(key, iu, iv + 1)
    c11 = hash_uniform(key, iu + 1, iv + 1)
    return (c00 * (1 - fu) + c10 * fu) * (1 - fv) + (c01 * (1 - fu) + c11 * fu) * fv


def band_weight(scale: float, footprint: np.ndarray) -> np.ndarray:
    """Weight of a texture octave of ``scale`` metres seen with pixels of ``footprint`` metres.

    Octaves smaller than about two pixels fade to their mean, a cheap anti-aliasing that keeps
    distant surfaces from flickering between viewpoints.
    """
    return np.clip((scale / np.maximum(footprint, 1e-6) - 1.0) / 2.0, 0.0, 1.0)


def fbm(
    u: np.ndarray, v: np.ndarray, scales: tuple[float, ...], key: np.ndarray | int, footprint: np.ndarray
) -> np.ndarray:
    """Sum of value-noise octaves, zero mean, roughly in [-0.5, 0.5], band-limited by ``footprint``."""
    total = np.zeros(np.broadcast_shapes(np.shape(u), np.shape(v)))
    norm = 0.0
    for i, s in enumerate(scales):
        amp = 1.0 / (i + 1)
        total += amp * band_weight(s, footprint) * (value_noise(u, v, s, hash_u64(key, i)) - 0.5)
        norm += amp
    return total / norm
