"""The vehicle's true trajectory along the street and the noisy NovAtel-like INS solution.

Noise model (per ins.csv row, 50 Hz), added to the true INS-sensor pose:
- position: a slowly drifting bias (Ornstein-Uhlenbeck, stationary sigma 3 cm, time constant 30 s) plus
  white noise of sigma 2 cm (north, east) and 3 cm (down);
- attitude: white noise sigma 0.03 deg (roll, pitch), 0.05 deg (yaw) plus an OU bias of sigma 0.02 deg
  (roll, pitch) and 0.05 deg (yaw) with time constant 30 s;
- velocity: white noise sigma 2 cm/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vpr_mcap.geometry.se3 import rotation_from_rpy, xyzrpy_from_pose

from .config import SynthConfig
from .frames import CAMERA_HEIGHT_M, STREET_ORIGIN, T_vehicle


@dataclass(frozen=True)
class InsNoise:
    """Standard deviations of the INS error model (metres, radians, seconds)."""

    pos_white: tuple[float, float, float] = (0.02, 0.02, 0.03)
    pos_bias: float = 0.03
    att_white: tuple[float, float, float] = tuple(np.deg2rad([0.03, 0.03, 0.05]))
    att_bias: tuple[float, float, float] = tuple(np.deg2rad([0.02, 0.02, 0.05]))
    vel_white: float = 0.02
    bias_tau_s: float = 30.0


LOOP_TURN_RADIUS_M = 1.75  # a loop's U-turns: half the 3.5 m between the two lanes' driving lines


class Trajectory:
    """True pose of the vehicle as a smooth function of time (microseconds), fixed by the config.

    The vehicle drives north along the street at ``speed`` with a few per-cent seeded speed variation,
    weaves a few centimetres around its driving line, and pitches / rolls by a fraction of a degree.
    Local x equals ``start_m`` exactly at ``t_ref_us`` (the first camera frame).

    With ``loop_m`` > 0 the driving line is a closed circuit instead (:meth:`_loop_line`), driven round and round
    at the same speed: ``loop_m`` north from ``start_m``, a right U-turn of :data:`LOOP_TURN_RADIUS_M` into the
    other lane, ``loop_m`` south, a right U-turn back into this lane at ``start_m``, heading north again. Position
    and velocity are closed forms of the distance driven, so the ground truth is exact there too.
    """

    def __init__(self, cfg: SynthConfig, t_ref_us: int) -> None:
        rng = np.random.default_rng([cfg.seed, cfg.world_seed, 7])
        self.t_ref_us = t_ref_us
        self.start_m = cfg.start_m
        self.loop_m = cfg.loop_m
        self.speed = cfg.speed
        self.y0 = cfg.lane_y + cfg.lateral_offset
        self.speed_amp = rng.uniform(0.02, 0.05, 2) * cfg.speed
        self.speed_w = 2 * np.pi / rng.uniform(6.0, 20.0, 2)
        self.speed_phase = rng.uniform(0, 2 * np.pi, 2)
        self.weave = (rng.uniform(0.03, 0.08), 2 * np.pi / rng.uniform(8.0, 15.0), rng.uniform(0, 2 * np.pi))
        self.pitch = (np.deg2rad(rng.uniform(0.1, 0.3)), 2 * np.pi / rng.uniform(1.5, 4.0), rng.uniform(0, 2 * np.pi))
        self.roll = (np.deg2rad(rng.uniform(0.1, 0.3)), 2 * np.pi / rng.uniform(1.5, 4.0), rng.uniform(0, 2 * np.pi))

    def _tau(self, t_us: np.ndarray) -> np.ndarray:
        return (np.asarray(t_us, dtype=np.int64) - self.t_ref_us).astype(float) * 1e-6

    def local_position(self, t_us: np.ndarray) -> np.ndarray:
        """(N, 3) vehicle origin in the local street frame."""
        tau = self._tau(t_us)
        x = self.start_m + self.speed * tau
        for a, w, p in zip(self.speed_amp, self.speed_w, self.speed_phase, strict=True):
            x += a / w * (np.cos(p) - np.cos(w * tau + p))
        a, w, p = self.weave
        weave = a * np.sin(w * tau + p)
        if self.loop_m > 0:  # the weave is across the driving line
            line, tangent, _ = self._loop_line(self._driven(tau))
            xy = line + weave[:, None] * _right_of(tangent)
            return np.stack([xy[:, 0], xy[:, 1], np.full_like(tau, -CAMERA_HEIGHT_M)], axis=1)
        y = self.y0 + weave
        return np.stack([x, y, np.full_like(tau, -CAMERA_HEIGHT_M)], axis=1)

    def local_velocity(self, t_us: np.ndarray) -> np.ndarray:
        """(N, 3) vehicle velocity in the local (= world) axes, m/s."""
        tau = self._tau(t_us)
        vx = np.full_like(tau, self.speed)
        for a, w, p in zip(self.speed_amp, self.speed_w, self.speed_phase, strict=True):
            vx += a * np.sin(w * tau + p)
        a, w, p = self.weave
        vy = a * w * np.cos(w * tau + p)
        if self.loop_m > 0:  # d/dt of line(s) + weave n(s): s' (1 - weave k) t + weave' n (a turn: dn/ds = -k t)
            _, tangent, curvature = self._loop_line(self._driven(tau))
            weave = a * np.sin(w * tau + p)
            v = (vx * (1 - weave * curvature))[:, None] * tangent + vy[:, None] * _right_of(tangent)
            return np.stack([v[:, 0], v[:, 1], np.zeros_like(tau)], axis=1)
        return np.stack([vx, vy, np.zeros_like(tau)], axis=1)

    def _driven(self, tau: np.ndarray) -> np.ndarray:
        """(N,) distance driven since the first camera frame, m (negative before it)."""
        s = self.speed * tau
        for a, w, p in zip(self.speed_amp, self.speed_w, self.speed_phase, strict=True):
            s += a / w * (np.cos(p) - np.cos(w * tau + p))
        return s

    def _loop_line(self, driven: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The loop's driving line at distance ``driven`` along it (any real: it repeats): (N, 2) local x, y, the
        unit tangent (N, 2) and the curvature (N,), 1/m, positive turning right. Four pieces of one lap: north
        along this lane, a half circle right, south along the other lane (``y0 + 2 r``), a half circle right."""
        r, length = LOOP_TURN_RADIUS_M, self.loop_m
        turn = np.pi * r
        s = np.mod(driven, 2 * length + 2 * turn)
        xy, tangent, curvature = np.zeros((len(s), 2)), np.zeros((len(s), 2)), np.zeros(len(s))
        north, first, south = s < length, (s >= length) & (s < length + turn), (s >= length + turn)
        second = s >= 2 * length + turn
        south &= ~second
        xy[north] = np.c_[self.start_m + s[north], np.full(north.sum(), self.y0)]
        tangent[north] = (1.0, 0.0)
        phi = (s[first] - length) / r  # round the centre (start + loop, y0 + r), from heading north to south
        xy[first] = np.c_[self.start_m + length + r * np.sin(phi), self.y0 + r - r * np.cos(phi)]
        tangent[first] = np.c_[np.cos(phi), np.sin(phi)]
        curvature[first] = 1 / r
        back = s[south] - length - turn
        xy[south] = np.c_[self.start_m + length - back, np.full(south.sum(), self.y0 + 2 * r)]
        tangent[south] = (-1.0, 0.0)
        phi = (s[second] - 2 * length - turn) / r  # round (start, y0 + r), from heading south to north
        xy[second] = np.c_[self.start_m - r * np.sin(phi), self.y0 + r + r * np.cos(phi)]
        tangent[second] = np.c_[-np.cos(phi), -np.sin(phi)]
        curvature[second] = 1 / r
        return xy, tangent, curvature

    def vehicle_poses(self, t_us: np.ndarray) -> np.ndarray:
        """(N, 4, 4) true ``T_world_vehicle`` (world = UTM NED) at the given times."""
        tau = self._tau(t_us)
        pos = self.local_position(t_us) + STREET_ORIGIN
        vel = self.local_velocity(t_us)
        yaw = np.arctan2(vel[:, 1], vel[:, 0])
        pitch = self.pitch[0] * np.sin(self.pitch[1] * tau + self.pitch[2])
        roll = self.roll[0] * np.sin(self.roll[1] * tau + self.roll[2])
        T = np.tile(np.eye(4), (len(tau), 1, 1))
        for i in range(len(tau)):
            T[i, :3, :3] = rotation_from_rpy(roll[i], pitch[i], yaw[i])
        T[:, :3, 3] = pos
        return T

    def ins_poses(self, t_us: np.ndarray) -> np.ndarray:
        """(N, 4, 4) true pose of the INS sensor: ``T_world_ins = T_world_vehicle @ T_vehicle_ins``."""
        return self.vehicle_poses(t_us) @ T_vehicle("ins")


def _right_of(tangent: np.ndarray) -> np.ndarray:
    """(N, 2) the unit normal to the right of unit tangents in north-east axes (north -> east)."""
    return np.c_[-tangent[:, 1], tangent[:, 0]]


def _ou(rng: np.random.Generator, n: int, dt: np.ndarray, sigma: float, tau: float) -> np.ndarray:
    """Stationary Ornstein-Uhlenbeck samples (exact discretisation) with stationary sigma."""
    out = np.empty(n)
    out[0] = rng.normal(0.0, sigma)
    decay = np.exp(-dt / tau)
    steps = rng.normal(size=n - 1) * sigma * np.sqrt(1 - decay**2)
    for i in range(1, n):
        out[i] = out[i - 1] * decay[i - 1] + steps[i - 1]
    return out


def ins_solution(
    traj: Trajectory, t_us: np.ndarray, seed: int, noise: InsNoise = InsNoise()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noisy INS rows: ``(xyzrpy (N, 6) of the INS sensor in UTM NED, velocity NED (N, 3), true poses)``."""
    rng = np.random.default_rng([seed, 99])
    truth = traj.ins_poses(t_us)
    xyzrpy = np.array([xyzrpy_from_pose(T) for T in truth])
    n = len(t_us)
    dt = np.diff(np.asarray(t_us, dtype=np.int64)).astype(float) * 1e-6
    for k in range(3):
        xyzrpy[:, k] += _ou(rng, n, dt, noise.pos_bias, noise.bias_tau_s) + rng.normal(0, noise.pos_white[k], n)
    for k in range(3):
        xyzrpy[:, 3 + k] += _ou(rng, n, dt, noise.att_bias[k], noise.bias_tau_s) + rng.normal(0, noise.att_white[k], n)
    xyzrpy[:, 5] = (xyzrpy[:, 5] + np.pi) % (2 * np.pi) - np.pi
    vel = traj.local_velocity(t_us) + rng.normal(0, noise.vel_white, (n, 3))
    return xyzrpy, vel, truth


def utm_to_latlon(northing: np.ndarray, easting: np.ndarray, zone: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """WGS84 latitude / longitude (degrees) of northern-hemisphere UTM coordinates (Snyder's series)."""
    a, f, k0 = 6378137.0, 1 / 298.257223563, 0.9996
    e2 = f * (2 - f)
    ep2 = e2 / (1 - e2)
    x = np.asarray(easting, dtype=float) - 500000.0
    m = np.asarray(northing, dtype=float) / k0
    mu = m / (a * (1 - e2 / 4 - 3 * e2**2 / 64 - 5 * e2**3 / 256))
    e1 = (1 - math.sqrt(1 - e2)) / (1 + math.sqrt(1 - e2))
    phi1 = (
        mu
        + (3 * e1 / 2 - 27 * e1**3 / 32) * np.sin(2 * mu)
        + (21 * e1**2 / 16 - 55 * e1**4 / 32) * np.sin(4 * mu)
        + (151 * e1**3 / 96) * np.sin(6 * mu)
        + (1097 * e1**4 / 512) * np.sin(8 * mu)
    )
    s, c, tn = np.sin(phi1), np.cos(phi1), np.tan(phi1)
    c1, t1 = ep2 * c**2, tn**2
    n1 = a / np.sqrt(1 - e2 * s**2)
    r1 = a * (1 - e2) / (1 - e2 * s**2) ** 1.5
    d = x / (n1 * k0)
    lat = phi1 - (n1 * tn / r1) * (
        d**2 / 2
        - (5 + 3 * t1 + 10 * c1 - 4 * c1**2 - 9 * ep2) * d**4 / 24
        + (61 + 90 * t1 + 298 * c1 + 45 * t1**2 - 252 * ep2 - 3 * c1**2) * d**6 / 720
    )
    lon0 = math.radians(zone * 6 - 183)
    lon = lon0 + (d - (1 + 2 * t1 + c1) * d**3 / 6
                  + (5 - 2 * c1 + 28 * t1 - 3 * c1**2 + 8 * ep2 + 24 * t1**2) * d**5 / 120) / c
    return np.degrees(lat), np.degrees(lon)
