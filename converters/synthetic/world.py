"""The procedural street: layout (boxes + a ground plane), vectorised ray casting, surface albedo.

Coordinates: ``world`` is UTM north-east-down as in RobotCar. Internally everything is in a *local*
street frame, ``world - STREET_ORIGIN``: x along the street (north), y across (east), z down, with the
road surface at z = 0. The street is straight along north, centred on local y = 0.

The static world (buildings, lamp posts, road markings, texture) depends only on ``world_seed``; the
parked vehicles depend on the traversal ``seed`` (they are the dynamic objects).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import camera, texture
from .frames import STREET_ORIGIN
from .noise import hash_u64, hash_uniform
from .texture import FACADE, POLE, SKY, SURFACE_NAMES, VEHICLE  # noqa: F401 (re-exported)


@dataclass(frozen=True)
class StreetLayout:
    """Dimensions of the street (metres); defaults beside the code that reads them."""

    road_half_width: float = 6.0  # kerb at |y| = 6: two 3.5 m lanes + 2.5 m parking strips
    sidewalk_width: float = 2.5  # building line at |y| = 8.5 (+ setback)
    block_m: float = 40.0  # buildings are generated per block, independently of the range asked for
    building_width: tuple[float, float] = (6.0, 16.0)
    building_height: tuple[float, float] = (7.0, 18.0)
    max_setback: float = 1.5
    building_depth: float = 12.0
    alley_probability: float = 0.12
    alley_width: float = 2.5
    lamp_spacing: float = 30.0  # alternate sides; lamp heads 6 m up, 1 m over the road
    lamp_height: float = 6.0
    car_slot_m: float = 11.0  # one parking slot per side per 11 m
    car_probability: float = 0.5
    parking_y: float = 4.7  # parked cars centred at |y| = 4.7

    @property
    def building_line(self) -> float:
        return self.road_half_width + self.sidewalk_width


@dataclass
class Boxes:
    """Axis-aligned boxes in the local frame with what they are and a texture id."""

    lo: np.ndarray  # (B, 3)
    hi: np.ndarray  # (B, 3)
    kind: np.ndarray  # (B,) FACADE / VEHICLE / POLE
    ident: np.ndarray  # (B,) uint64 texture id

    @staticmethod
    def concat(parts: list[Boxes]) -> Boxes:
        if not parts:
            return Boxes(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int), np.zeros(0, np.uint64))
        return Boxes(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("lo", "hi", "kind", "ident")))

    def select(self, mask: np.ndarray) -> Boxes:
        return Boxes(self.lo[mask], self.hi[mask], self.kind[mask], self.ident[mask])


@dataclass
class Hits:
    """Result of :meth:`SyntheticWorld.cast` in the local frame (what shading needs)."""

    t: np.ndarray  # (N,) distance along the unit ray; inf on miss
    point: np.ndarray  # (N, 3) local hit point; NaN on miss
    surface: np.ndarray  # (N,) surface code (SKY on miss)
    normal: np.ndarray  # (N, 3) outward unit normal (zeros on miss)
    ident: np.ndarray  # (N,) uint64 texture id of the box hit (0 for ground / sky)
    box_lo: np.ndarray  # (N, 3) low corner of the box hit (NaN for ground / sky)
    box_hi: np.ndarray  # (N, 3) high corner of the box hit
    face_axis: np.ndarray  # (N,) 0 / 1 / 2 for the box face normal axis, -1 otherwise


@dataclass
class SyntheticWorld:
    """A procedural street fixed by ``world_seed``; ``seed`` (a traversal's) places the parked cars.

    ``seed=None`` gives the static world without parked vehicles.
    """

    world_seed: int = 0
    seed: int | None = None
    layout: StreetLayout = field(default_factory=StreetLayout)

    @classmethod
    def for_traversal(cls, folder: str | Path) -> SyntheticWorld:
        """The world (with that traversal's parked cars) of a folder written by ``write_traversal``."""
        meta = json.loads((Path(folder) / "ground_truth" / "world.json").read_text())
        return cls(world_seed=int(meta["world_seed"]), seed=int(meta["seed"]))

    # ------------------------------------------------------------------ layout
    def buildings(self, x_min: float, x_max: float) -> Boxes:
        """Building boxes of the blocks overlapping local x in [x_min, x_max]."""
        L = self.layout
        parts = [
            self._block(b, side)
            for b in range(int(np.floor(x_min / L.block_m)), int(np.floor(x_max / L.block_m)) + 1)
            for side in (-1, 1)
        ]
        return Boxes.concat(parts)

    def _block(self, block: int, side: int) -> Boxes:
        L = self.layout
        rng = np.random.default_rng([self.world_seed, 1, block + 2**31, side + 1])
        x, end = block * L.block_m, (block + 1) * L.block_m
        lo, hi, ident = [], [], []
        k = 0
        while end - x > 1e-9:
            w = rng.uniform(*L.building_width)
            if end - x - w < L.building_width[0]:
                w = end - x
            setback = rng.uniform(0.0, L.max_setback)
            height = rng.uniform(*L.building_height)
            alley = L.alley_width if (rng.random() < L.alley_probability and w > L.alley_width + 4.0) else 0.0
            front = L.building_line + setback
            y0, y1 = (front, front + L.building_depth) if side > 0 else (-front - L.building_depth, -front)
            lo.append((x, y0, -height))
            hi.append((x + w - alley, y1, 0.0))
            ident.append(hash_u64(self.world_seed, 11, block, side, k)[0])
            x += w
            k += 1
        n = len(lo)
        return Boxes(np.array(lo), np.array(hi), np.full(n, FACADE), np.array(ident, dtype=np.uint64))

    def lamp_positions(self, x_min: float, x_max: float) -> np.ndarray:
        """(J, 3) local positions of the lamp heads in [x_min, x_max] (fixed by the world)."""
        L = self.layout
        offset = float(hash_uniform(self.world_seed, 21)[0]) * L.lamp_spacing
        idx = np.arange(np.floor((x_min - offset) / L.lamp_spacing), np.ceil((x_max - offset) / L.lamp_spacing) + 1)
        side = np.where(idx % 2 == 0, 1.0, -1.0)
        return np.stack(
            [offset + idx * L.lamp_spacing, side * (L.road_half_width - 0.5), np.full_like(idx, -L.lamp_height)], axis=1
        )

    def poles(self, x_min: float, x_max: float) -> Boxes:
        """Lamp posts: thin boxes on the pavement under each lamp head."""
        L = self.layout
        heads = self.lamp_positions(x_min, x_max)
        post = heads.copy()
        post[:, 1] = np.sign(heads[:, 1]) * (L.road_half_width + 0.5)
        lo = post + np.array([-0.08, -0.08, 0.0])
        lo[:, 2] = -L.lamp_height
        hi = post + np.array([0.08, 0.08, 0.0])
        hi[:, 2] = 0.0
        ident = hash_u64(self.world_seed, 31, np.round(post[:, 0]).astype(np.int64))
        return Boxes(lo, hi, np.full(len(post), POLE), ident)

    def vehicles(self, x_min: float, x_max: float) -> Boxes:
        """Parked cars (boxes) in [x_min, x_max]; none when ``seed`` is None."""
        if self.seed is None:
            return Boxes.concat([])
        L = self.layout
        lo, hi, ident = [], [], []
        for slot in range(int(np.floor(x_min / L.car_slot_m)) - 1, int(np.floor(x_max / L.car_slot_m)) + 1):
            for side in (-1, 1):
                rng = np.random.default_rng([self.world_seed, self.seed, 2, slot + 2**31, side + 1])
                if rng.random() >= L.car_probability:
                    continue
                length, width, height = rng.uniform(3.8, 4.9), rng.uniform(1.65, 1.9), rng.uniform(1.35, 1.65)
                x0 = slot * L.car_slot_m + rng.uniform(0.3, L.car_slot_m - length - 0.3)
                yc = side * (L.parking_y + rng.uniform(-0.15, 0.15))
                lo.append((x0, yc - width / 2, -height))
                hi.append((x0 + length, yc + width / 2, 0.0))
                ident.append(hash_u64(self.world_seed, self.seed, 41, slot, side)[0])
        n = len(lo)
        if n == 0:
            return Boxes.concat([])
        return Boxes(np.array(lo), np.array(hi), np.full(n, VEHICLE), np.array(ident, dtype=np.uint64))

    def boxes(self, x_min: float, x_max: float) -> Boxes:
        """Every box (buildings, poles, parked cars) overlapping local x in [x_min, x_max]."""
        every = Boxes.concat([self.buildings(x_min, x_max), self.poles(x_min, x_max), self.vehicles(x_min, x_max)])
        return every.select((every.hi[:, 0] >= x_min) & (every.lo[:, 0] <= x_max))

    # ------------------------------------------------------------------ ray casting
    def raycast(
        self, origins: np.ndarray, directions: np.ndarray, max_range: float = 300.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hits of world-frame rays: ``(depth (N,), points (N,3) world, surface (N,) int)``.

        ``depth`` is the metric distance along the (normalised) direction; a miss (sky, or beyond
        ``max_range``) gives depth inf, points NaN and surface ``SKY`` (0).
        """
        hits = self.cast(origins, directions, max_range)
        return hits.t, hits.point + STREET_ORIGIN, hits.surface

    def cast(self, origins: np.ndarray, directions: np.ndarray, max_range: float = 300.0) -> Hits:
        """Like :meth:`raycast` but returns everything shading needs, in the local frame."""
        o = np.asarray(origins, dtype=float).reshape(-1, 3) - STREET_ORIGIN
        d = np.asarray(directions, dtype=float).reshape(-1, 3)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        n = len(o)
        t = np.full(n, np.inf)
        box = np.full(n, -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(d[:, 2] > 1e-12, -o[:, 2] / d[:, 2], np.inf)
        t_ground[(t_ground < 0) | (o[:, 2] > 0)] = np.inf
        ends = o + d * max_range
        boxes = self.boxes(min(o[:, 0].min(), ends[:, 0].min()), max(o[:, 0].max(), ends[:, 0].max())) if n else None
        if boxes is not None and len(boxes.lo):
            t, box = _cast_boxes(o, d, boxes, max_range)
        ground = t_ground < t
        t = np.where(ground, t_ground, t)
        box[ground] = -1
        t[t > max_range] = np.inf
        box[~np.isfinite(t)] = -1
        return self._hits(o, d, t, box, boxes)

    def _hits(self, o: np.ndarray, d: np.ndarray, t: np.ndarray, box: np.ndarray, boxes: Boxes | None) -> Hits:
        n = len(t)
        hit = np.isfinite(t)
        point = np.full((n, 3), np.nan)
        point[hit] = o[hit] + d[hit] * t[hit, None]
        surface = np.full(n, SKY)
        normal = np.zeros((n, 3))
        ident = np.zeros(n, dtype=np.uint64)
        box_lo = np.full((n, 3), np.nan)
        box_hi = np.full((n, 3), np.nan)
        axis = np.full(n, -1)
        ground = hit & (box < 0)
        if ground.any():
            point[ground, 2] = 0.0
            surface[ground] = texture.ground_surface(point[ground, 0], point[ground, 1], self.layout, self.world_seed)
            normal[ground] = (0.0, 0.0, -1.0)
        on_box = box >= 0
        if on_box.any():
            assert boxes is not None  # a hit on a box
            b = box[on_box]
            p = point[on_box]
            lo, hi = boxes.lo[b], boxes.hi[b]
            dist = np.stack([np.abs(p - lo), np.abs(p - hi)], axis=1)  # (M, 2, 3)
            flat = dist.reshape(len(b), 6).argmin(axis=1)
            which, ax = flat // 3, flat % 3
            nrm = np.zeros((len(b), 3))
            nrm[np.arange(len(b)), ax] = np.where(which == 0, -1.0, 1.0)
            normal[on_box] = nrm
            axis[on_box] = ax
            surface[on_box] = boxes.kind[b]
            ident[on_box] = boxes.ident[b]
            box_lo[on_box], box_hi[on_box] = lo, hi
        return Hits(t, point, surface, normal, ident, box_lo, box_hi, axis)

    # ------------------------------------------------------------------ appearance
    def albedo(self, hits: Hits, footprint: np.ndarray) -> np.ndarray:
        """(N, 3) linear RGB albedo of the hit points; ``footprint`` = metres per pixel at each hit."""
        return texture.albedo(hits, footprint, self.layout, self.world_seed)

    def albedo_and_glow(self, hits: Hits, footprint: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Albedo and night self-emission (lit windows and shop fronts) of the hit points."""
        return texture.albedo_and_glow(hits, footprint, self.layout, self.world_seed)

    def reflectance(self, hits: Hits) -> np.ndarray:
        """LiDAR reflectance in [0, 1] of the hit points: bright road markings, dark glass and asphalt."""
        return texture.reflectance(hits, self.layout, self.world_seed)

    # the image the centre camera at T_world_camera sees: world.render(T, K, size, ...) is camera.render(world, T, ...)
    render = camera.render


def _slab(o: np.ndarray, inv: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry and exit distances of rays through boxes (broadcast over leading axes)."""
    t1 = (lo - o) * inv
    t2 = (hi - o) * inv
    near, far = np.minimum(t1, t2), np.maximum(t1, t2)
    # explicit column maxima: numpy's reductions over a length-3 axis are several times slower
    t_in = np.maximum(np.maximum(near[..., 0], near[..., 1]), near[..., 2])
    t_out = np.minimum(np.minimum(far[..., 0], far[..., 1]), far[..., 2])
    return t_in, t_out


def _cast_group(o: np.ndarray, d: np.ndarray, inv: np.ndarray, lo: np.ndarray, hi: np.ndarray, max_range: float):
    """Nearest hit among boxes sorted by x with disjoint x extents (one side's buildings, cars, poles).

    A ray's x is monotonic in t, so the first box it hits in x order is the nearest: each ray only
    tests the few boxes overlapping the x interval it spends inside the group's bounding slab.
    """
    n = len(o)
    t_best = np.full(n, np.inf)
    box_best = np.full(n, -1)
    g_lo, g_hi = lo.min(axis=0), hi.max(axis=0)
    # rays on the far side of the group's y band that point away from it cannot reach it
    cand = np.flatnonzero(~(((o[:, 1] < g_lo[1]) & (d[:, 1] <= 0)) | ((o[:, 1] > g_hi[1]) & (d[:, 1] >= 0))))
    t0, t1 = _slab(o[cand], inv[cand], g_lo, g_hi)
    t0, t1 = np.maximum(t0, 0.0), np.minimum(t1, max_range)
    live = cand[t0 <= t1]
    t0, t1 = t0[t0 <= t1], t1[t0 <= t1]
    if len(live) == 0:
        return t_best, box_best
    xa = o[live, 0] + d[live, 0] * t0
    xb = o[live, 0] + d[live, 0] * t1
    first = np.searchsorted(hi[:, 0], np.minimum(xa, xb), side="left")
    stop = np.searchsorted(lo[:, 0], np.maximum(xa, xb), side="right")
    forward = d[live, 0] >= 0
    count = stop - first
    k = 0
    while len(live):
        keep = count > k
        live, first, stop, forward, count = live[keep], first[keep], stop[keep], forward[keep], count[keep]
        if len(live) == 0:
            break
        j = np.where(forward, first + k, stop - 1 - k)
        t_in, t_out = _slab(o[live], inv[live], lo[j], hi[j])
        hit = (t_in <= t_out) & (t_in > 1e-6) & (t_in <= max_range)
        t_best[live[hit]] = t_in[hit]
        box_best[live[hit]] = j[hit]
        keep = ~hit
        live, first, stop, forward, count = live[keep], first[keep], stop[keep], forward[keep], count[keep]
        k += 1
    return t_best, box_best


def _cast_boxes(o: np.ndarray, d: np.ndarray, boxes: Boxes, max_range: float) -> tuple[np.ndarray, np.ndarray]:
    """Nearest box hit of each ray: boxes are split into groups (kind x side) that are disjoint in x."""
    n = len(o)
    t_best = np.full(n, np.inf)
    box_best = np.full(n, -1)
    with np.errstate(divide="ignore"):
        inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
    side = np.sign(boxes.lo[:, 1] + boxes.hi[:, 1])
    for kind in np.unique(boxes.kind):
        for s in (-1.0, 1.0):
            idx = np.flatnonzero((boxes.kind == kind) & (side == s))
            if len(idx) == 0:
                continue
            idx = idx[np.argsort(boxes.lo[idx, 0], kind="stable")]
            lo, hi = boxes.lo[idx], boxes.hi[idx]
            if np.any(lo[1:, 0] < hi[:-1, 0]):
                raise AssertionError("boxes of one group overlap in x; the street generator broke its layout")
            t, j = _cast_group(o, d, inv, lo, hi, max_range)
            better = t < t_best
            t_best[better] = t[better]
            box_best[better] = idx[j[better]]
    return t_best, box_best
