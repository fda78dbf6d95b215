"""Rolling LiDAR submap: scans placed in the map by their own poses, kept +-radius along the path."""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vpr_mcap.geometry.se3 import invert


@dataclass(frozen=True)
class PlacedScan:
    """One scan placed in the map: float32 offsets (N, 3) from ``origin``, the sensor's position (float64).

    Why two parts: float32 resolves 0.5 m at UTM northings (5.7e6 m) and 0.5 mm at 8 km, but 4 um
    within the 64 m a scanner sees, so the points stay float32 only relative to their own scanner and
    every coordinate far from its origin is float64 (docs/geometry.md, "Precision").
    """

    time_ns: int
    origin: np.ndarray  # (3,) float64, in the frame the scan was placed in
    offsets: np.ndarray  # (N, 3) float32, same axes

    def __len__(self) -> int:
        return len(self.offsets)

    def points(self) -> np.ndarray:
        """(N, 3) float64 points in the frame the scan was placed in."""
        return self.offsets.astype(np.float64) + self.origin


def place_scan(time_ns: int, points_sensor: np.ndarray, T_map_vehicle: np.ndarray,
               T_vehicle_sensor: np.ndarray) -> PlacedScan:
    """One scan in the map by its own pose: ``p_map = T_map_vehicle T_vehicle_sensor p_sensor`` (float64),
    stored as the sensor position plus float32 offsets from it."""
    T = np.asarray(T_map_vehicle, dtype=float) @ T_vehicle_sensor
    offsets = np.asarray(points_sensor, dtype=float) @ T[:3, :3].T
    return PlacedScan(int(time_ns), T[:3, 3].copy(), offsets.astype(np.float32))


def path_length(positions: np.ndarray) -> np.ndarray:
    """(N,) cumulative distance along a track of (N, 3) positions, starting at 0."""
    steps = np.linalg.norm(np.diff(np.asarray(positions, dtype=float), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def window_in_frame(scans: Sequence[PlacedScan], T_map_frame: np.ndarray) -> np.ndarray:
    """Scans' points as one (N, 3) float32 array in another frame (e.g. the camera), computed so that no
    float32 value is far from its origin: ``R^T offset + R^T (origin - t)``, the second term in float64."""
    if not scans:
        return np.zeros((0, 3), dtype=np.float32)
    T_frame_map = invert(T_map_frame)
    R, t = T_frame_map[:3, :3], T_frame_map[:3, 3]
    origins = np.stack([s.origin for s in scans]) @ R.T + t  # each scanner's position in the frame, float64
    counts = [len(s) for s in scans]
    rotated = np.concatenate([s.offsets for s in scans]) @ R.T  # float64 products of float32 offsets
    return (rotated + np.repeat(origins, counts, axis=0)).astype(np.float32)


@dataclass
class _Scan:
    arc_m: float  # distance along the path of the vehicle when the scan was taken
    placed: PlacedScan


class RollingSubmap:
    """Scans in arrival order with their path position; a frame's submap is every scan within
    ``radius_m`` of the frame's path position (ahead and behind), which covers the road and both
    building sides but not the vehicles driving ahead of or behind the car (method.md, section 3)."""

    def __init__(self, radius_m: float = 20.0) -> None:
        if radius_m <= 0:
            raise ValueError(f"submap radius must be positive, got {radius_m}")
        self.radius_m = float(radius_m)
        self._scans: deque[_Scan] = deque()
        self._n_points = 0

    def __len__(self) -> int:
        return len(self._scans)

    @property
    def n_points(self) -> int:
        """Points held (all scans), for memory accounting."""
        return self._n_points

    @property
    def last_arc_m(self) -> float:
        """Path position of the newest scan (-inf when empty)."""
        return self._scans[-1].arc_m if self._scans else float("-inf")

    def add(self, arc_m: float, scan: PlacedScan) -> None:
        """Append a placed scan; scans must come in time order (so their path position never decreases)."""
        self._scans.append(_Scan(float(arc_m), scan))
        self._n_points += len(scan)

    def is_complete(self, arc_m: float) -> bool:
        """True once a scan beyond ``arc_m + radius`` arrived: no later scan can fall in the window."""
        return self.last_arc_m > arc_m + self.radius_m

    def window_scans(self, arc_m: float) -> list[PlacedScan]:
        """The scans within ``radius_m`` of path position ``arc_m`` (the held scans, not copies: cheap to
        keep for a frame whose submap may never be asked for)."""
        return [s.placed for s in self._scans if abs(s.arc_m - arc_m) <= self.radius_m]

    def window(self, arc_m: float) -> np.ndarray:
        """(N, 3) float64 map points of the scans within ``radius_m`` of path position ``arc_m``."""
        scans = self.window_scans(arc_m)
        return np.concatenate([s.points() for s in scans]) if scans else np.zeros((0, 3))

    def forget_before(self, arc_m: float) -> None:
        """Drop scans that no frame at path position >= ``arc_m`` can use (bounded memory)."""
        while self._scans and self._scans[0].arc_m < arc_m - self.radius_m:
            self._n_points -= len(self._scans.popleft().placed)
