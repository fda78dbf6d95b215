"""Surface codes, albedo and LiDAR reflectance of the street, as functions of local world coordinates.

Facades get a per-building palette, noise, a shop front with a lettered sign (unique per building) and
a grid of windows (a repeated motif: hard negatives) whose curtains and reflections vary per window.
The road has asphalt noise, repair patches, dashed centre line, lane lines and zebra crossings.
"""

from __future__ import annotations

import numpy as np

from .noise import fbm, hash_u64, hash_uniform, value_noise

SKY, ROAD, MARKING, SIDEWALK, FACADE, VEHICLE, POLE = range(7)
SURFACE_NAMES = ("sky", "road", "marking", "sidewalk", "facade", "vehicle", "pole")

_WALLS = np.array(
    [
        [0.42, 0.17, 0.11],  # red brick
        [0.60, 0.50, 0.33],  # sandstone
        [0.74, 0.69, 0.56],  # cream render
        [0.48, 0.48, 0.46],  # grey stone
        [0.28, 0.14, 0.09],  # dark brick
        [0.80, 0.80, 0.77],  # white render
        [0.47, 0.55, 0.62],  # pale blue
        [0.55, 0.40, 0.25],  # ochre
    ]
)
_VIVID = np.array(
    [
        [0.70, 0.05, 0.05],
        [0.05, 0.25, 0.60],
        [0.05, 0.45, 0.15],
        [0.85, 0.65, 0.05],
        [0.10, 0.10, 0.10],
        [0.55, 0.10, 0.45],
        [0.90, 0.90, 0.90],
        [0.05, 0.50, 0.55],
    ]
)
_CARS = np.array(
    [[0.85, 0.85, 0.85], [0.05, 0.05, 0.06], [0.55, 0.56, 0.58],
     [0.55, 0.04, 0.04], [0.05, 0.12, 0.40], [0.25, 0.25, 0.27]]
)
_GLASS = np.array([0.07, 0.09, 0.11])
_MARKING = np.array([0.85, 0.85, 0.82])


def _pick(palette: np.ndarray, r: np.ndarray) -> np.ndarray:
    return palette[np.minimum((r * len(palette)).astype(int), len(palette) - 1)]


def _rect(u: np.ndarray, v: np.ndarray, u0, u1, v0, v1) -> np.ndarray:
    return (u >= u0) & (u < u1) & (v >= v0) & (v < v1)


# ---------------------------------------------------------------- ground
def _markings(x: np.ndarray, y: np.ndarray, layout, world_seed: int) -> np.ndarray:
    """Boolean mask of painted road markings at local (x, y)."""
    phase = hash_uniform(world_seed, 61)[0] * 9.0
    centre = (np.abs(y) < 0.075) & (np.mod(x + phase, 9.0) < 3.0)
    lane = np.abs(np.abs(y) - 3.6) < 0.06
    block = np.floor(x / layout.block_m)
    has_zebra = hash_uniform(world_seed, 62, block.astype(np.int64)) < 0.35
    zx = block * layout.block_m + 8.0 + 20.0 * hash_uniform(world_seed, 63, block.astype(np.int64))
    zebra = has_zebra & (x >= zx) & (x < zx + 3.0) & (np.abs(y) < layout.road_half_width - 0.3) & (np.mod(y, 1.0) < 0.5)
    stop = has_zebra & (((x >= zx - 1.5) & (x < zx - 1.2)) | ((x >= zx + 4.2) & (x < zx + 4.5))) & (
        np.abs(y) < layout.road_half_width - 0.3
    )
    return (centre | lane | zebra | stop) & (np.abs(y) < layout.road_half_width)


def ground_surface(x: np.ndarray, y: np.ndarray, layout, world_seed: int) -> np.ndarray:
    """Surface code (ROAD, MARKING or SIDEWALK) of ground points at local (x, y)."""
    code = np.where(np.abs(y) >= layout.road_half_width, SIDEWALK, ROAD)
    code[_markings(x, y, layout, world_seed)] = MARKING
    return code


def _ground_albedo(x, y, surface, footprint, layout, world_seed) -> np.ndarray:
    key = hash_u64(world_seed, 71)
    asphalt = 0.16 + 0.10 * fbm(x, y, (4.0, 1.0, 0.25, 0.08), key, footprint)
    patch = value_noise(x, y, 3.0, hash_u64(world_seed, 72)) > 0.72
    asphalt = np.where(patch, asphalt * 0.65, asphalt)
    out = np.repeat(asphalt[:, None], 3, axis=1) * np.array([1.0, 1.0, 1.05])
    side = surface == SIDEWALK
    if side.any():
        xs, ys = x[side], np.abs(y[side])
        slab = hash_uniform(world_seed, 73, np.floor(xs / 0.9).astype(np.int64), np.floor(ys / 0.6).astype(np.int64))
        tone = 0.33 + 0.12 * slab + 0.06 * fbm(xs, ys, (2.0, 0.3), hash_u64(world_seed, 74), footprint[side])
        kerb = ys < layout.road_half_width + 0.25
        tone = np.where(kerb, 0.55, tone)
        out[side] = tone[:, None] * np.array([1.0, 0.98, 0.93])
    mark = surface == MARKING
    out[mark] = _MARKING * (0.9 + 0.1 * value_noise(x[mark], y[mark], 0.5, hash_u64(world_seed, 75)))[:, None]
    return out


# ---------------------------------------------------------------- facades
def _facade_albedo(u, v, height, ident, footprint) -> tuple[np.ndarray, np.ndarray]:
    """Albedo and night emission of facade points (u along the wall, v up from the ground)."""

    buildings, which = np.unique(ident, return_inverse=True)  # per-building parameters, hashed once

    def r(k: int) -> np.ndarray:
        return hash_uniform(buildings, k)[which]

    base = _pick(_WALLS, r(0)) * (0.85 + 0.3 * r(1))[:, None]
    wall = base * (1.0 + 0.6 * fbm(u, v, (2.5, 0.6, 0.15), ident, footprint))[:, None]
    out = wall.copy()
    glow = np.zeros_like(out)
    ground_h = 3.4 + 0.6 * r(2)
    # shop front: bays of glass with a lettered sign above
    bay = 3.0 + 2.0 * r(3)
    bu = np.mod(u - 7.0 * r(4), bay)
    shop = _rect(bu, v, 0.3, bay - 0.3, 0.5, ground_h - 1.0)
    clutter = value_noise(u, v, 0.35, hash_u64(ident, 5))
    out[shop] = _GLASS + (0.25 * clutter[shop])[:, None] * _pick(_VIVID, r(6)[shop])
    glow[shop] = np.where((r(7) > 0.75)[shop, None],
                          np.array([0.9, 0.85, 0.7]) * (0.25 + 0.2 * clutter[shop])[:, None], 0)
    sign = _rect(u, v, -1e9, 1e9, ground_h - 0.85, ground_h - 0.15)
    sign_col = _pick(_VIVID, r(8))
    out[sign] = sign_col[sign]
    cell = np.floor(u / 0.34).astype(np.int64)
    cu, cv = np.mod(u, 0.34) / 0.34, (v - (ground_h - 0.75)) / 0.5
    sub = hash_uniform(ident, 9, cell, (cu * 3).astype(np.int64), np.clip(cv * 3, 0, 2).astype(np.int64)) > 0.45
    letters = sign & (hash_uniform(ident, 10, cell) > 0.2) & _rect(cu, cv, 0.1, 0.9, 0.0, 1.0) & sub
    letter_col = np.where((sign_col.sum(axis=1) > 1.2)[:, None], 0.05, 0.9)
    out[letters] = np.broadcast_to(letter_col, out.shape)[letters]
    glow[letters] = 0.3 * out[letters]
    # upper floors: a grid of windows (same shape per building: a repeated motif)
    floor_h = 2.8 + 0.8 * r(11)
    spacing = 1.8 + 1.4 * r(12)
    win_w = spacing * (0.4 + 0.25 * r(13))
    win_h = floor_h * (0.45 + 0.15 * r(14))
    uu = u - spacing * r(15)
    col = np.floor(uu / spacing).astype(np.int64)
    fu = uu - col * spacing - (spacing - win_w) / 2
    vv = v - ground_h
    row = np.floor(vv / floor_h).astype(np.int64)
    fv = vv - row * floor_h - 0.8
    upper = (vv > 0) & (v < height - 1.0)
    frame = upper & _rect(fu, fv, -0.08, win_w + 0.08, -0.12, win_h + 0.08)
    sill = upper & _rect(fu, fv, -0.15, win_w + 0.15, -0.25, -0.12)
    glass = upper & _rect(fu, fv, 0.0, win_w, 0.0, win_h)
    frame_col = np.where((r(16) > 0.5)[:, None], 0.85, 0.12) * np.ones(3)
    out[frame] = frame_col[frame]
    out[sill] = 0.6
    h_win = hash_uniform(ident, 17, col, row)
    curtain = glass & (fu < win_w * (0.2 + 0.6 * hash_uniform(ident, 18, col, row))) & (h_win > 0.45)
    out[glass] = (_GLASS * (0.6 + 1.2 * h_win[glass])[:, None]
                  + 0.08 * value_noise(u[glass], v[glass], 0.4, ident[glass])[:, None])
    out[curtain] = _pick(_WALLS, hash_uniform(ident, 19, col, row)[curtain]) * 0.9
    lit = glass & (hash_uniform(ident, 20, col, row) > 0.88)
    glow[lit] = np.array([1.0, 0.78, 0.45]) * 0.35
    cornice = (v >= height - 0.6) & (v < height - 0.3)
    out[cornice] = base[cornice] * 0.55
    return out, glow


def _vehicle_albedo(p, axis, lo, hi, ident) -> np.ndarray:
    body = _pick(_CARS, hash_uniform(ident, 1))
    out = body.copy()
    v = -p[:, 2]
    height = -lo[:, 2]
    tyres = v < 0.45
    out[tyres] = 0.04
    glass = (v > height - 0.55) & (v < height - 0.08)
    out[glass] = _GLASS * 0.8
    end = axis == 0
    across = p[:, 1] - (lo[:, 1] + hi[:, 1]) / 2
    half = (hi[:, 1] - lo[:, 1]) / 2
    lamp = end & (np.abs(across) > half - 0.35) & (v > 0.65) & (v < 0.85)
    rear = end & (p[:, 0] - lo[:, 0] < 0.01)
    out[lamp] = np.where(rear[lamp, None], np.array([0.6, 0.05, 0.03]), np.array([0.85, 0.85, 0.8]))
    plate = end & (np.abs(across) < 0.26) & (v > 0.45) & (v < 0.58)
    chars = hash_uniform(ident, 2, np.floor(across / 0.07).astype(np.int64)) > 0.5
    out[plate] = np.where(chars[plate, None], 0.05, np.array([0.85, 0.75, 0.1]))
    return out


def _box_albedo_and_glow(hits, footprint) -> tuple[np.ndarray, np.ndarray]:
    n = len(hits.t)
    out = np.zeros((n, 3))
    glow = np.zeros((n, 3))
    fac = hits.surface == FACADE
    if fac.any():
        p, ax = hits.point[fac], hits.face_axis[fac]
        u = np.where(ax == 1, p[:, 0], p[:, 1])
        a, g = _facade_albedo(u, -p[:, 2], -hits.box_lo[fac, 2], hits.ident[fac], footprint[fac])
        roof = ax == 2
        a[roof] = 0.25
        g[roof] = 0.0
        out[fac], glow[fac] = a, g
    car = hits.surface == VEHICLE
    if car.any():
        out[car] = _vehicle_albedo(hits.point[car], hits.face_axis[car], hits.box_lo[car], hits.box_hi[car],
                                   hits.ident[car])
    out[hits.surface == POLE] = 0.18
    return out, glow


def albedo_and_glow(hits, footprint: np.ndarray | float, layout, world_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) linear albedo and (N, 3) night self-emission (lit windows, shop fronts) of hits."""
    footprint = np.broadcast_to(np.asarray(footprint, dtype=float), hits.t.shape)
    out, glow = _box_albedo_and_glow(hits, footprint)
    gnd = np.isin(hits.surface, (ROAD, MARKING, SIDEWALK))
    if gnd.any():
        p = hits.point[gnd]
        out[gnd] = _ground_albedo(p[:, 0], p[:, 1], hits.surface[gnd], footprint[gnd], layout, world_seed)
    return out, glow


def albedo(hits, footprint: np.ndarray | float, layout, world_seed: int) -> np.ndarray:
    """(N, 3) linear RGB albedo of hits (zeros for sky)."""
    return albedo_and_glow(hits, footprint, layout, world_seed)[0]


def reflectance(hits, layout, world_seed: int) -> np.ndarray:
    """LiDAR reflectance in [0, 1]: albedo luminance, with retro-reflective road paint at 0.95."""
    a = albedo(hits, 0.05, layout, world_seed)
    refl = np.clip(a @ np.array([0.3, 0.5, 0.2]), 0.0, 1.0)
    refl[hits.surface == MARKING] = 0.95
    refl[hits.surface == SKY] = 0.0
    return refl
