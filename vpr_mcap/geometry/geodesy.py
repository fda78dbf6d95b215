"""WGS84 positions in metric frames: geodetic to Earth-centred Earth-fixed (ECEF), and a local east-north-up frame.

Satellite fixes (``NavSatFix``) give latitude, longitude and height; the pipeline compares and interpolates
positions in metres. ECEF is one frame for every drive on Earth (REP-105's ``earth``), so two drives' fixes
compare there; an ENU frame at a drive's first fix keeps the numbers small (float32 viewers) and its axes
the ones ROS logs use for ``map`` (REP-103). Pure numpy, float64 throughout.
"""

from __future__ import annotations

import numpy as np

WGS84_A = 6378137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared


def ecef_from_geodetic(latitude_deg: np.ndarray, longitude_deg: np.ndarray, height_m: np.ndarray) -> np.ndarray:
    """(N, 3) ECEF metres of WGS84 latitude, longitude (degrees) and ellipsoidal height (metres)."""
    lat, lon = np.radians(np.asarray(latitude_deg, dtype=float)), np.radians(np.asarray(longitude_deg, dtype=float))
    h = np.asarray(height_m, dtype=float)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)  # prime-vertical radius of curvature
    return np.stack([(n + h) * np.cos(lat) * np.cos(lon), (n + h) * np.cos(lat) * np.sin(lon),
                     (n * (1.0 - WGS84_E2) + h) * np.sin(lat)], axis=-1)


def enu_rotation(latitude_deg: float, longitude_deg: float) -> np.ndarray:
    """(3, 3) rotation from ENU at (latitude, longitude) to ECEF: its columns are east, north and up."""
    lat, lon = np.radians(latitude_deg), np.radians(longitude_deg)
    east = np.array([-np.sin(lon), np.cos(lon), 0.0])
    north = np.array([-np.sin(lat) * np.cos(lon), -np.sin(lat) * np.sin(lon), np.cos(lat)])
    up = np.array([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])
    return np.stack([east, north, up], axis=1)


def ecef_from_enu_frame(latitude_deg: float, longitude_deg: float, height_m: float) -> np.ndarray:
    """(4, 4) ``T_ecef_enu`` of the east-north-up frame whose origin is the given WGS84 point."""
    T = np.eye(4)
    T[:3, :3] = enu_rotation(latitude_deg, longitude_deg)
    T[:3, 3] = ecef_from_geodetic(np.array([latitude_deg]), np.array([longitude_deg]), np.array([height_m]))[0]
    return T
