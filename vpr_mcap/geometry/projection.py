"""Project 3-D points into an image with a z-buffer: per pixel, the nearest point wins.

A pinhole camera ``K``, with the lens distortion of its calibration where it has one (:class:`Lens`: the ROS
models ``plumb_bob``, ``rational_polynomial`` and ``equidistant``, through OpenCV), so that LiDAR points land on
the pixels of the image as stored (distorted), where the keypoints were found.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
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


# distortion model -> number of coefficients OpenCV takes (ROS sensor_msgs/distortion_models; kannala_brandt is
# Foxglove's name for the equidistant fisheye model)
LENS_MODELS = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4, "kannala_brandt": 4}
FISHEYE = ("equidistant", "kannala_brandt")


@dataclass(frozen=True)
class Lens:
    """A calibration's lens distortion: ``model`` and its coefficients ``D`` (no model: none)."""

    model: str = ""
    D: tuple[float, ...] = ()

    @classmethod
    def of(cls, model: str, D: Sequence[float] | np.ndarray) -> Lens:
        """The lens of a calibration; all-zero (or no) coefficients are none. A model this cannot project with,
        or coefficients of the wrong count or not finite, are a ``ValueError`` saying so."""
        coefficients = tuple(float(v) for v in np.asarray(D, dtype=float).ravel())
        if not any(coefficients):
            return cls()
        if model not in LENS_MODELS:
            raise ValueError(f"distortion model {model!r} cannot be used for the LiDAR projection (models: "
                             f"{', '.join(LENS_MODELS)}); give an undistorted image with its own calibration")
        wanted = LENS_MODELS[model]
        if model == "plumb_bob" and len(coefficients) in (4, 5):  # k3 is often left out
            coefficients = (*coefficients, 0.0)[:5]
        if len(coefficients) != wanted:
            raise ValueError(f"distortion model {model!r} takes {wanted} coefficients, the calibration has "
                             f"{len(coefficients)}")
        if not np.isfinite(coefficients).all():
            raise ValueError(f"distortion coefficients are not finite ({', '.join(f'{v:g}' for v in coefficients)})")
        return cls(model, coefficients)

    @property
    def distorted(self) -> bool:
        return bool(self.D)


def project_to_pixels(points_image: np.ndarray, K: np.ndarray, lens: Lens | None = None) -> np.ndarray:
    """(N, 2) pixel coordinates (u, v) of (N, 3) image-frame points (z forward, in front of the camera), through
    ``lens`` where it distorts; no visibility test."""
    if lens is not None and lens.distorted and len(points_image):
        pts = np.ascontiguousarray(points_image, dtype=np.float64).reshape(-1, 1, 3)
        zero = np.zeros(3)
        if lens.model in FISHEYE:
            uv, _ = cv2.fisheye.projectPoints(pts, zero, zero, np.asarray(K, dtype=np.float64),
                                              np.array(lens.D, dtype=np.float64))
        else:
            uv, _ = cv2.projectPoints(pts, zero, zero, np.asarray(K, dtype=np.float64),
                                      np.array(lens.D, dtype=np.float64))
        return uv.reshape(-1, 2)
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
    lens: Lens | None = None,
) -> DepthImage:
    """Project (N, 3) camera-frame points; each lands on pixel ``(round(u), round(v))`` (through ``lens``) and
    where several land on one pixel the nearest (smallest image-frame z) wins. ``image_size`` is (width, height)."""
    width, height = int(image_size[0]), int(image_size[1])
    q = camera_to_image_frame(np.asarray(points_camera, dtype=float), G_camera_image)
    q = q[q[:, 2] > min_depth_m]  # in front of the camera: usually well under half of a +-20 m window
    u, v = np.rint(project_to_pixels(q, K, lens)).T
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
