"""INS track smoothing with filterpy: a constant-velocity Kalman filter, RTS offline, fixed-lag streaming.

State (12): for each of x, y, z (metres, world) and roll, pitch, yaw (radians, unwrapped) the value and
its rate; the six axes are independent blocks. Why this state: the drive logs give a pose per INS sample
and nothing else on ``/ins/pose``, a car's velocity changes slowly next to the 50 Hz INS rate, and a
white-acceleration model (the "constant velocity" model) is the least assumption that still lets the
smoother tell jitter from motion. Euler angles are safe here: a road vehicle's pitch stays far from
+-90 deg. The smoother removes white measurement jitter; it cannot remove a slowly drifting INS bias.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.linalg import block_diag

from vpr_mcap.config import check, setting
from vpr_mcap.geometry.se3 import pose_from_xyzrpy, xyzrpy_from_pose

N_AXES = 6


@dataclass
class SmootherConfig:
    """Noise model of the INS track (standard deviations; densities are per second)."""

    position_std_m: float = setting(0.025, gt=0)  # white noise of an INS position sample (NovAtel SPAN: 2-3 cm)
    angle_std_rad: float = setting(0.0007, gt=0)  # white noise of an INS attitude sample (0.04 deg)
    accel_density: float = setting(1.0, gt=0)  # (m/s^2)^2 s: how fast the velocity may change
    angular_accel_density: float = setting(0.05, gt=0)  # (rad/s^2)^2 s
    # fixed-lag smoother: samples of look-ahead before a pose is released (1 s at 50 Hz)
    lag: int = setting(50, ge=1, le=100_000)

    def __post_init__(self) -> None:
        check(self)


def _transition(dt: float, cfg: SmootherConfig) -> tuple[np.ndarray, np.ndarray]:
    """State transition F and process noise Q (white acceleration) over ``dt`` seconds."""
    f = np.array([[1.0, dt], [0.0, 1.0]])
    q = np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
    densities = np.diag([cfg.accel_density] * 3 + [cfg.angular_accel_density] * 3)
    # one 2x2 block per axis; np.kron gives scipy's block_diag to the bit at a fifth of its cost (33 vs 158 us),
    # which a 50 Hz INS pays twice a sample
    return np.kron(np.eye(N_AXES), f), np.kron(densities, q)


def _new_filter(z0: np.ndarray, cfg: SmootherConfig) -> KalmanFilter:
    """Filter started at the first measurement, velocity unknown (large variance)."""
    kf = KalmanFilter(dim_x=2 * N_AXES, dim_z=N_AXES)
    kf.H = np.zeros((N_AXES, 2 * N_AXES))
    kf.H[np.arange(N_AXES), 2 * np.arange(N_AXES)] = 1.0
    kf.R = np.diag([cfg.position_std_m**2] * 3 + [cfg.angle_std_rad**2] * 3)
    kf.x = np.zeros((2 * N_AXES, 1))
    kf.x[0::2, 0] = z0
    kf.P = block_diag(*[np.diag([r, 100.0]) for r in np.diag(kf.R)])
    return kf


def _measurements(poses: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """(N, 6) ``x y z roll pitch yaw`` of poses with the angles unwrapped (continuing ``previous``)."""
    z = np.array([xyzrpy_from_pose(T) for T in poses])
    if previous is not None:
        z = np.vstack([previous[None], z])
    z[:, 3:] = np.unwrap(z[:, 3:], axis=0)
    return z[1:] if previous is not None else z


def _poses(states: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses of (N, 12[, 1]) states."""
    values = states.reshape(len(states), -1)[:, 0::2]
    return np.array([pose_from_xyzrpy(*row) for row in values])


def smooth_rts(times_ns: np.ndarray, poses: np.ndarray, cfg: SmootherConfig | None = None) -> np.ndarray:
    """Offline: Kalman filter forward, Rauch-Tung-Striebel smoother backward; returns (N, 4, 4) poses."""
    cfg = cfg or SmootherConfig()
    times = np.asarray(times_ns, dtype=np.int64)
    if len(times) < 2:
        return np.array(poses, dtype=float)
    z = _measurements(np.asarray(poses, dtype=float))
    kf = _new_filter(z[0], cfg)
    dts = np.diff(times) * 1e-9
    FQ = [_transition(dt, cfg) for dt in np.concatenate([[0.0], dts])]
    Fs, Qs = [f for f, _ in FQ], [q for _, q in FQ]
    means, covs, _, _ = kf.batch_filter(z[:, :, None], Fs=Fs, Qs=Qs)
    smoothed, _, _, _ = kf.rts_smoother(means, covs, Fs=Fs, Qs=Qs)
    return _poses(smoothed)


class FixedLagSmoother:
    """Streaming smoother: ``push`` INS samples, get smoothed ones back at least ``cfg.lag`` samples later.

    The forward filter runs per sample; every ``lag`` samples an RTS pass over the last ``2 * lag``
    filtered states releases the oldest ``lag`` (each smoothed with ``lag`` to ``2 * lag - 1`` samples of
    look-ahead). Memory is O(lag), whatever the drive's length.
    """

    def __init__(self, cfg: SmootherConfig | None = None) -> None:
        self.cfg = cfg or SmootherConfig()
        if self.cfg.lag < 1:
            raise ValueError(f"lag must be >= 1 sample, got {self.cfg.lag}")
        self._kf: KalmanFilter | None = None
        self._last_t: int | None = None
        self._last_z: np.ndarray | None = None
        self._times: list[int] = []
        self._x: list[np.ndarray] = []
        self._P: list[np.ndarray] = []
        self._F: list[np.ndarray] = []
        self._Q: list[np.ndarray] = []

    def push(self, time_ns: int, pose: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """Add one INS sample (times strictly increasing); returns the ``(time_ns, pose)`` released now."""
        z = _measurements(np.asarray(pose, dtype=float)[None], self._last_z)[0]
        if self._kf is None:
            self._kf = _new_filter(z, self.cfg)
            F, Q = _transition(0.0, self.cfg)
        else:
            assert self._last_t is not None  # set with the filter
            if time_ns <= self._last_t:
                raise ValueError(f"INS time {time_ns} ns does not increase (previous {self._last_t} ns)")
            F, Q = _transition((time_ns - self._last_t) * 1e-9, self.cfg)
            self._kf.predict(F=F, Q=Q)
        self._kf.update(z[:, None])
        self._last_t, self._last_z = int(time_ns), z
        self._times.append(int(time_ns))
        self._x.append(self._kf.x.copy())
        self._P.append(self._kf.P.copy())
        self._F.append(F)
        self._Q.append(Q)
        if len(self._times) >= 2 * self.cfg.lag:
            return self._release(self.cfg.lag)
        return []

    def flush(self) -> list[tuple[int, np.ndarray]]:
        """Release every sample still held (end of the stream)."""
        return self._release(len(self._times))

    def _release(self, count: int) -> list[tuple[int, np.ndarray]]:
        if not self._times:
            return []
        assert self._kf is not None
        x, _, _, _ = self._kf.rts_smoother(np.array(self._x), np.array(self._P), Fs=self._F, Qs=self._Q)
        out = list(zip(self._times[:count], _poses(x[:count]), strict=True))
        for buffer in (self._times, self._x, self._P, self._F, self._Q):
            del buffer[:count]
        return out


def smooth_fixed_lag(times_ns: Iterable[int], poses: Iterable[np.ndarray],
                     cfg: SmootherConfig | None = None) -> np.ndarray:
    """Run :class:`FixedLagSmoother` over a whole track (for comparisons with :func:`smooth_rts`)."""
    smoother = FixedLagSmoother(cfg)
    out: list[tuple[int, np.ndarray]] = []
    for t, T in zip(times_ns, poses, strict=True):
        out.extend(smoother.push(int(t), T))
    out.extend(smoother.flush())
    return np.array([T for _, T in out])
