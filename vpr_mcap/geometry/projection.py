"""Project 3-D points into a pinhole image with a z-buffer: per pixel, the nearest point wins."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vpr_mcap.geometry.se3 import invert, transform_points

# The optical frame of OpenCV and ROS (``*_optical_frame``: x right, y down, z forward) in the RobotCar camera frame
# (x forward, y right, z down): ``p_camera = G_CAMERA_OPTICAL @ p_optical``. Every drive converted here has it as
# its ``G_camera_image`` (docs/channels.md).
G_CAMERA_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
G_CAMERA_OPTICAL.flags.writeable = False


@dataclass
class DepthImage:
    """Z-buffered projection: ``index`` (H, W) int32 into ``points`` (K, 3, image frame), -1 where empty."""

    index: np.ndarray
    points: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool mask of pixels holding a point."""
        return self.index >= 0

    @property
    def depth(self) -> np.ndarray:
        """(H, W) float64 depth (image-frame z, metres), NaN where no point (for viewing and tests)."""
        z = np.append(self.points[:, 2], np.nan)
        return z[self.index]  # index -1 picks the appended NaN


def project_to_pixels(points_image: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) pixel coordinates (u, v) of (N, 3) image-frame points (z forward); no visibility test."""
    x, y, z = points_image[:, 0], points_image[:, 1], points_image[:, 2]
    u = (K[0, 0] * x + K[0, 1] * y) / z + K[0, 2]
    v = K[1, 1] * y / z + K[1, 2]
    return np.stack([u, v], axis=1)


def camera_to_image_frame(points_camera: np.ndarray, G_camera_image: np.ndarray) -> np.ndarray:
    """Points from the camera frame (x forward) into the image frame (z forward, x right, y down)."""
    return transform_points(invert(G_camera_image), points_camera)


def zbuffer_project(
    points_camera: np.ndarray,
    K: np.ndarray,
    G_camera_image: np.ndarray,
    image_size: tuple[int, int],
    min_depth_m: float = 0.1,
) -> DepthImage:
    """Project (N, 3) camera-frame points; each lands on pixel ``(round(u), round(v))`` and where several
    land on one pixel the nearest (smallest image-frame z) wins. ``image_size`` is (width, height)."""
    width, height = int(image_size[0]), int(image_size[1])
    q = camera_to_image_frame(np.asarray(points_camera, dtype=float), G_camera_image)
    q = q[q[:, 2] > min_depth_m]  # in front of the camera: usually well under half of a +-20 m window
    u, v = np.rint(project_to_pixels(q, K)).T
    keep = np.flatnonzero((u >= 0) & (u < width) & (v >= 0) & (v < height))
    pixel = v[keep].astype(np.int64) * width + u[keep].astype(np.int64)
    z = q[keep, 2]
    nearest = np.full(width * height, np.inf)
    np.minimum.at(nearest, pixel, z)
    winner = np.flatnonzero(z == nearest[pixel])  # ties are equally near: any one of them will do
    index = np.full(width * height, -1, dtype=np.int32)
    index[pixel[winner]] = np.arange(len(winner), dtype=np.int32)
    # tied losers stay in ``points`` without a pixel; every pixel's index names its nearest point
    return DepthImage(index=index.reshape(height, width), points=q[keep[winner]])


def backproject_depth(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) optical-frame points of the pixels of an (H, W) depth image (metres along z; 0 or NaN: none), each at
    its pixel centre ``(u, v)`` seen through K: the inverse of :func:`project_to_pixels`."""
    depth = np.asarray(depth, dtype=float)
    v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
    z = depth[v, u]
    y = (v - K[1, 2]) * z / K[1, 1]
    x = ((u - K[0, 2]) * z - K[0, 1] * y) / K[0, 0]
    return np.stack([x, y, z], axis=1)
