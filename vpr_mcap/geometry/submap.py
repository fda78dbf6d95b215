"""Rolling LiDAR submap: 2-D scans placed in the world by their own poses, kept +-radius along the path."""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vpr_mcap.geometry.se3 import invert, transform_points


def place_scan(points_sensor: np.ndarray, T_world_vehicle: np.ndarray, T_vehicle_sensor: np.ndarray) -> np.ndarray:
    """(N, 3) float32 world points of one scan: ``p_world = T_world_vehicle T_vehicle_sensor p_sensor``."""
    return transform_points(T_world_vehicle @ T_vehicle_sensor, points_sensor).astype(np.float32)


def path_length(positions: np.ndarray) -> np.ndarray:
    """(N,) cumulative distance along a track of (N, 3) positions, starting at 0."""
    steps = np.linalg.norm(np.diff(np.asarray(positions, dtype=float), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def window_in_frame(scans_world: Sequence[np.ndarray], T_world_frame: np.ndarray) -> np.ndarray:
    """Scans' world points as one (N, 3) float32 array in another frame (e.g. the camera)."""
    return transform_points(invert(T_world_frame), _stack(scans_world)).astype(np.float32)


def _stack(parts: Sequence[np.ndarray]) -> np.ndarray:
    return np.concatenate(parts) if len(parts) else np.zeros((0, 3), dtype=np.float32)


@dataclass
class _Scan:
    time_ns: int
    arc_m: float  # distance along the path of the vehicle when the scan was taken
    points_world: np.ndarray  # (N, 3) float32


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

    def add(self, time_ns: int, arc_m: float, points_world: np.ndarray) -> None:
        """Append a placed scan; scans must come in time order (so their path position never decreases)."""
        scan = _Scan(int(time_ns), float(arc_m), np.asarray(points_world, dtype=np.float32))
        self._scans.append(scan)
        self._n_points += len(scan.points_world)

    def is_complete(self, arc_m: float) -> bool:
        """True once a scan beyond ``arc_m + radius`` arrived: no later scan can fall in the window."""
        return self.last_arc_m > arc_m + self.radius_m

    def window_scans(self, arc_m: float) -> list[np.ndarray]:
        """World points of each scan within ``radius_m`` of path position ``arc_m`` (the held arrays, not
        copies: cheap to keep for a frame whose submap may never be asked for)."""
        return [s.points_world for s in self._scans if abs(s.arc_m - arc_m) <= self.radius_m]

    def window(self, arc_m: float) -> np.ndarray:
        """(N, 3) float32 world points of the scans within ``radius_m`` of path position ``arc_m``."""
        return _stack(self.window_scans(arc_m))

    def forget_before(self, arc_m: float) -> None:
        """Drop scans that no frame at path position >= ``arc_m`` can use (bounded memory)."""
        while self._scans and self._scans[0].arc_m < arc_m - self.radius_m:
            self._n_points -= len(self._scans.popleft().points_world)
