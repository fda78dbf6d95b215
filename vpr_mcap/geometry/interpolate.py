"""Pose interpolation between time-stamped samples: linear in position, slerp in rotation."""

from __future__ import annotations

import numpy as np

from vpr_mcap.geometry.se3 import so3_exp, so3_log


def interpolate_poses(times_ns: np.ndarray, poses: np.ndarray, query_ns: np.ndarray | int) -> np.ndarray:
    """Poses (M, 4, 4) at ``query_ns`` from samples ``poses`` (N, 4, 4) at increasing ``times_ns``.

    Position is interpolated linearly, rotation along the geodesic (slerp, via the rotation vector of the
    relative rotation). A query equal to a sample time returns that sample exactly. Queries outside
    ``[times_ns[0], times_ns[-1]]`` raise ``ValueError`` (no extrapolation: it hides missing data).
    """
    times = np.asarray(times_ns, dtype=np.int64)
    poses = np.asarray(poses, dtype=float)
    query = np.atleast_1d(np.asarray(query_ns, dtype=np.int64))
    if times.ndim != 1 or poses.shape != (len(times), 4, 4):
        raise ValueError(f"need times (N,) and poses (N, 4, 4), got {times.shape} and {poses.shape}")
    if len(times) == 0:
        raise ValueError("no pose samples to interpolate")
    if np.any(np.diff(times) <= 0):
        raise ValueError("pose sample times must be strictly increasing")
    outside = (query < times[0]) | (query > times[-1])
    if np.any(outside):
        bad = int(query[outside][0])
        raise ValueError(f"query time {bad} ns is outside the pose samples [{times[0]}, {times[-1]}] ns")
    if len(times) == 1:
        return np.repeat(poses, len(query), axis=0)
    i1 = np.clip(np.searchsorted(times, query, side="left"), 1, len(times) - 1)
    i0 = i1 - 1
    span = (times[i1] - times[i0]).astype(float)
    alpha = np.where(span > 0, (query - times[i0]) / np.where(span > 0, span, 1.0), 0.0)
    P0, P1 = poses[i0], poses[i1]
    out = np.zeros((len(query), 4, 4))
    out[:, :3, 3] = (1.0 - alpha)[:, None] * P0[:, :3, 3] + alpha[:, None] * P1[:, :3, 3]
    R0 = P0[:, :3, :3]
    relative = so3_log(np.swapaxes(R0, -1, -2) @ P1[:, :3, :3])
    out[:, :3, :3] = R0 @ so3_exp(alpha[:, None] * relative)
    out[:, 3, 3] = 1.0
    exact = np.searchsorted(times, query, side="left")
    on_sample = (exact < len(times)) & (times[np.minimum(exact, len(times) - 1)] == query)
    out[on_sample] = poses[exact[on_sample]]
    return out
