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
    return hash_more(np.array([_GOLDEN], dtype=np.uint64), *keys)


def hash_more(h: np.ndarray, *keys: np.ndarray | int) -> np.ndarray:
    """Continue a hash ``h`` (from :func:`hash_u64`) with more keys: ``hash_more(hash_u64(a), b) == hash_u64(a, b)``."""
    with np.errstate(over="ignore"):
        for k in keys:
            a = np.asarray(k)
            a = a if a.dtype == np.uint64 else a.astype(np.int64).astype(np.uint64)
            h = _mix(h ^ (a + _GOLDEN))
    return h


def hash_uniform(*keys: np.ndarray | int) -> np.ndarray:
    """Hash integer keys to floats uniform in [0, 1)."""
    return to_uniform(hash_u64(*keys))


def to_uniform(h: np.ndarray) -> np.ndarray:
    """uint64 hashes to floats uniform in [0, 1)."""
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 2.0**53)


def value_noise(u: np.ndarray, v: np.ndarray, scale: float, key: np.ndarray | int) -> np.ndarray:
    """Smooth 2-D value noise in [0, 1] with lattice spacing ``scale`` metres."""
    su, sv = np.asarray(u) / scale, np.asarray(v) / scale
    iu, iv = np.floor(su), np.floor(sv)
    fu, fv = su - iu, sv - iv
    fu, fv = fu * fu * (3 - 2 * fu), fv * fv * (3 - 2 * fv)
    iu, iv = iu.astype(np.int64), iv.astype(np.int64)
    base = hash_u64(key)
    col0, col1 = hash_more(base, iu), hash_more(base, iu + 1)
    c00, c10 = to_uniform(hash_more(col0, iv)), to_uniform(hash_more(col1, iv))
    c01, c11 = to_uniform(hash_more(col0, iv + 1)), to_uniform(hash_more(col1, iv + 1))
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
