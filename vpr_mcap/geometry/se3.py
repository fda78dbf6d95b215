"""SE(3) helpers in the RobotCar convention: ``x y z roll pitch yaw``, R = Rz(yaw) Ry(pitch) Rx(roll).

All poses are 4x4 float64 homogeneous matrices ``T_a_b`` that map points from frame b into frame a.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# Euler angles and quaternions stay closed-form rather than scipy's Rotation (which so3_log and so3_exp use): they
# run on one matrix at a time in hot loops, where Rotation's per-call cost dominates. Measured side by side on the
# (loaded) 2-core machine: rotation_from_rpy 7 us closed-form vs 65 us through Rotation.from_euler, rpy_from_rotation
# 17 vs 172 us, pose_to_msg 23 vs 186 us (best of 7 x 3000 calls); in context, smooth_fixed_lag over 3000 INS samples
# (one pose a push: annotate's default smoothing) 2.6 s vs 3.6 s, and `convert` of a 48-frame 1280x960 traversal at
# RobotCar's rates 1.04x the CPU with Rotation for the quaternions (farm-bench, median of 7 pairs).
# tests/test_geometry.py checks each against Rotation.


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (intrinsic z-y-x)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rpy_from_rotation(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotation_from_rpy`: ``[roll, pitch, yaw]`` in radians, pitch in [-pi/2, pi/2]."""
    R = np.asarray(R, dtype=float)
    pitch = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
    if abs(R[2, 0]) < 1.0 - 1e-12:
        roll = np.arctan2(R[2, 1], R[2, 2])
        yaw = np.arctan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: yaw and roll are coupled; put everything in yaw
        roll = 0.0
        yaw = np.arctan2(-R[0, 1], R[1, 1])
    return np.array([roll, pitch, yaw])


def pose_from_xyzrpy(x: float, y: float, z: float, roll: float, pitch: float, yaw: float) -> np.ndarray:
    """4x4 pose from a RobotCar ``x y z roll pitch yaw`` line."""
    T = np.eye(4)
    T[:3, :3] = rotation_from_rpy(roll, pitch, yaw)
    T[:3, 3] = (x, y, z)
    return T


def xyzrpy_from_pose(T: np.ndarray) -> np.ndarray:
    """``[x, y, z, roll, pitch, yaw]`` of a 4x4 pose."""
    return np.concatenate([np.asarray(T)[:3, 3], rpy_from_rotation(np.asarray(T)[:3, :3])])


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform, or of a (..., 4, 4) stack (no general matrix inverse)."""
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    points = np.asarray(points, dtype=float)
    return points @ T[:3, :3].T + T[:3, 3]


def quaternion_from_rotation(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[x, y, z, w]`` (Foxglove order) of a rotation matrix, w >= 0."""
    R = np.asarray(R, dtype=float)
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def rotation_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion ``[x, y, z, w]`` (normalised first)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (axis * angle, radians) of (..., 3, 3) rotations; angles in [0, pi].

    Through scipy's quaternion conversion, which stays exact where the trace formula does not: at and
    near pi (where sin(angle) -> 0 loses the axis) and near 0.
    """
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    if len(flat) == 0:
        return np.zeros(R.shape[:-2] + (3,))
    return Rotation.from_matrix(flat).as_rotvec().reshape(R.shape[:-2] + (3,))


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of rotation vectors (..., 3) (Rodrigues' formula, through scipy's Rotation)."""
    w = np.asarray(w, dtype=float)
    flat = w.reshape(-1, 3)
    if len(flat) == 0:
        return np.zeros(w.shape[:-1] + (3, 3))
    return Rotation.from_rotvec(flat).as_matrix().reshape(w.shape[:-1] + (3, 3))
