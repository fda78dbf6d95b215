"""Ray-cast LiDAR scans of the world: SICK LMS-151 (vertical pushbroom), SICK LD-MRS (4 planes) and the
Velodyne HDL-32E (32 lasers around; written as the raw PNG of Radar RobotCar).

Each scan is taken instantaneously at its timestamp from the scanner pose
``T_world_vehicle(t) @ T_vehicle_<scanner>`` (published extrinsics); misses (sky, > max range) are
dropped, as a real scanner reports no return.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..robotcar import files


@dataclass(frozen=True)
class LmsModel:
    """SICK LMS-151: 270 deg in the scanner x-y plane at 0.5 deg (541 beams)."""

    fov_deg: float = 270.0
    step_deg: float = 0.5
    max_range: float = 50.0

    def directions(self) -> np.ndarray:
        a = np.deg2rad(np.arange(-self.fov_deg / 2, self.fov_deg / 2 + 1e-9, self.step_deg))
        return np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)


@dataclass(frozen=True)
class LdmrsModel:
    """SICK LD-MRS: 4 planes 0.8 deg apart (3.2 deg vertical field), 85 deg wide at 0.25 deg."""

    elevations_deg: tuple[float, ...] = (-1.2, -0.4, 0.4, 1.2)
    azimuth_deg: tuple[float, float] = (-42.5, 42.5)
    step_deg: float = 0.25
    max_range: float = 50.0

    def directions(self) -> np.ndarray:
        az = np.deg2rad(np.arange(self.azimuth_deg[0], self.azimuth_deg[1] + 1e-9, self.step_deg))
        el = np.deg2rad(np.array(self.elevations_deg))
        az, el = np.meshgrid(az, el)
        # scanner frame as the vehicle's: x forward, y right, z down; elevation > 0 looks up
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)], axis=-1).reshape(-1, 3)


def scan(
    world,
    T_world_sensor: np.ndarray,
    directions: np.ndarray,
    max_range: float,
    rng: np.random.Generator | None,
    range_noise: float,
    with_reflectance: bool,
) -> list[np.ndarray]:
    """Scans from poses (S, 4, 4): per scan an (M, 3) float64 array in the scanner frame.

    Columns are ``x, y, reflectance`` (``with_reflectance``, 2-D scanners, z = 0) or ``x, y, z``.
    """
    poses = np.asarray(T_world_sensor).reshape(-1, 4, 4)
    s, b = len(poses), len(directions)
    dirs_world = np.einsum("sij,bj->sbi", poses[:, :3, :3], directions).reshape(-1, 3)
    origins = np.repeat(poses[:, :3, 3], b, axis=0)
    hits = world.cast(origins, dirs_world, max_range)
    rng_vals = np.where(np.isfinite(hits.t), hits.t, 0.0)
    if rng is not None and range_noise > 0:
        rng_vals = rng_vals + rng.normal(0.0, range_noise, len(rng_vals))
    refl = world.reflectance(hits) if with_reflectance else None
    keep = np.isfinite(hits.t).reshape(s, b)
    local = np.tile(directions, (s, 1)) * rng_vals[:, None]
    out = []
    for i in range(s):
        k = keep[i]
        pts = local[i * b : (i + 1) * b][k]
        if refl is not None:  # with_reflectance
            pts = np.column_stack([pts[:, 0], pts[:, 1], refl[i * b : (i + 1) * b][k]])
        out.append(np.ascontiguousarray(pts, dtype="<f8"))
    return out


@dataclass(frozen=True)
class Hdl32eModel:
    """Velodyne HDL-32E: 32 lasers (the published elevation table), ``azimuths`` columns per revolution."""

    azimuths: int = 720
    max_range: float = 100.0

    def azimuths_cdeg(self) -> np.ndarray:
        """(N,) column azimuths in hundredths of a degree, as the raw scan stores them."""
        return np.round(np.arange(self.azimuths) * 36000.0 / self.azimuths).astype(np.int64)


def velodyne_image(world, T_world_sensor: np.ndarray, model: Hdl32eModel, time_us: int,
                   rng: np.random.Generator | None, range_noise: float) -> np.ndarray:
    """One raw HDL-32E scan as its (106, N) uint8 PNG rows (layout in ``vpr_mcap_converters.robotcar.files``), ray cast
    from the beams' origin at the stored (quantised) azimuths; misses and ranges <= 1 m are written as 0."""
    cdeg = model.azimuths_cdeg()
    dirs = files.hdl32e_directions(np.deg2rad(cdeg / 100.0)).reshape(-1, 3)
    origin = T_world_sensor[:3, :3] @ files.hdl32e_origin() + T_world_sensor[:3, 3]
    hits = world.cast(np.broadcast_to(origin, dirs.shape), dirs @ T_world_sensor[:3, :3].T, model.max_range)
    r = np.where(np.isfinite(hits.t), hits.t, 0.0)
    if rng is not None and range_noise > 0:
        r = r + rng.normal(0.0, range_noise, len(r))
    raw = np.round(r / files.HDL32E_RANGE_STEP_M).astype(np.int64)
    valid = np.isfinite(hits.t) & (raw * files.HDL32E_RANGE_STEP_M > files.HDL32E_MIN_RANGE_M) & (raw < 2**16)
    raw = np.where(valid, raw, 0).reshape(files.HDL32E_LASERS, -1)
    intensity = np.where(valid, np.clip(np.round(world.reflectance(hits) * 254) + 1, 1, 255), 0)
    lasers = files.HDL32E_LASERS
    image = np.zeros((files.HDL32E_ROWS, len(cdeg)), np.uint8)
    image[:lasers] = intensity.reshape(lasers, -1)
    image[lasers : 3 * lasers] = _bytes_le(raw, 2)
    image[3 * lasers : 3 * lasers + 2] = _bytes_le(cdeg[None], 2)
    image[3 * lasers + 2 :] = _bytes_le(np.full((1, len(cdeg)), time_us, dtype=np.int64), 8)  # instantaneous scan
    return image


def _bytes_le(values: np.ndarray, width: int) -> np.ndarray:
    """(k, N) integers -> (k * width, N) uint8 rows: each value's bytes, least significant first."""
    shifts = (8 * np.arange(width))[None, :, None]
    return ((values[:, None, :] >> shifts) & 0xFF).reshape(-1, values.shape[1]).astype(np.uint8)
