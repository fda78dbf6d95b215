"""Image preparation that keeps geometry right: every crop or resize also returns the new intrinsics."""

from __future__ import annotations

import cv2
import numpy as np

from vpr_mcap.contract import MIN_IMAGE_SIDE_PX
from vpr_mcap.errors import UnusableMessage

ROBOTCAR_BONNET_ROWS = 160  # bottom rows of the 1280x960 RobotCar centre image that show the bonnet
ROBOTCAR_HEIGHT = 960


def default_bonnet_rows(height: int) -> int:
    """RobotCar's 160 bonnet rows of 960, scaled to an image of ``height`` rows."""
    return int(round(ROBOTCAR_BONNET_ROWS * height / ROBOTCAR_HEIGHT))


def crop_bottom(image: np.ndarray, K: np.ndarray, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """Drop the bottom ``rows`` rows (the bonnet). Pixel coordinates are unchanged, so K is too."""
    if rows < 0 or rows >= image.shape[0]:
        raise ValueError(f"cannot crop {rows} rows from an image of {image.shape[0]} rows")
    cropped = image[: image.shape[0] - rows] if rows else image
    return np.ascontiguousarray(cropped), np.asarray(K, dtype=np.float64).copy()


def crop(image: np.ndarray, K: np.ndarray, x0: int, y0: int, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Cut the window [x0, x0+width) x [y0, y0+height); the principal point moves by (-x0, -y0)."""
    out = np.ascontiguousarray(image[y0 : y0 + height, x0 : x0 + width])
    K2 = np.asarray(K, dtype=np.float64).copy()
    K2[0, 2] -= x0
    K2[1, 2] -= y0
    return out, K2


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K of an image resized by (sx, sy), with pixel centres at integer coordinates."""
    K2 = np.asarray(K, dtype=np.float64).copy()
    K2[0, 0] *= sx
    K2[0, 1] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K2[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K2[1, 2] + 0.5) * sy - 0.5
    return K2


def resize(image: np.ndarray, K: np.ndarray, max_side: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Shrink so the longer side is at most ``max_side`` (None: unchanged); area interpolation."""
    h, w = image.shape[:2]
    if max_side is None or max(h, w) <= max_side:
        return image, np.asarray(K, dtype=np.float64).copy()
    s = max_side / max(h, w)
    nw, nh = max(1, int(round(w * s))), max(1, int(round(h * s)))
    out = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA)
    return out, scale_intrinsics(K, nw / w, nh / h)


def bonnet_rows_for(height: int, already_cropped_rows: int = 0) -> int:
    """Rows to crop from a frame: 0 if the drive says its frames are already cropped, else the default."""
    return 0 if already_cropped_rows > 0 else default_bonnet_rows(height)


def prepare(
    image: np.ndarray, K: np.ndarray, bonnet_rows: int, max_side: int | None
) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """Bonnet crop, then resize: the image the matcher sees, its K, and the (sx, sy) resize factors; an
    :class:`~vpr_mcap.errors.UnusableMessage` when less than :data:`MIN_IMAGE_SIDE_PX` a side is left."""
    h, w = image.shape[:2]
    if h - bonnet_rows < MIN_IMAGE_SIDE_PX or w < MIN_IMAGE_SIDE_PX:
        raise UnusableMessage(f"image is {w}x{h} px; without the {bonnet_rows} bonnet rows it is "
                              f"{w}x{h - bonnet_rows}, "
                              f"smaller than the {MIN_IMAGE_SIDE_PX} px a side the extractors need")
    cropped, K1 = crop_bottom(image, K, bonnet_rows)
    out, K2 = resize(cropped, K1, max_side)
    if min(out.shape[:2]) < MIN_IMAGE_SIDE_PX:
        raise UnusableMessage(f"image is {out.shape[1]}x{out.shape[0]} px after resizing to max_side {max_side}, "
                              f"smaller than the {MIN_IMAGE_SIDE_PX} px a side the extractors need")
    sx = out.shape[1] / cropped.shape[1]
    sy = out.shape[0] / cropped.shape[0]
    return out, K2, (sx, sy)
