"""The stereo centre camera: intrinsics, pixel rays, shading (day / night), bonnet, Bayer GBRG mosaic.

Pixel (u, v) is centred on integer coordinates (OpenCV convention): its ray is
``G_camera_image[:3,:3] @ [(u - cx) / fx, (v - cy) / fy, 1]`` in the camera (= vehicle) frame.
"""

from __future__ import annotations

import functools

import numpy as np

from .frames import STREET_ORIGIN

# Published Bumblebee XB3 narrow-baseline (centre) intrinsics for 1280x960.
FULL_SIZE = (1280, 960)
FULL_INTRINSICS = (964.828979, 964.828979, 643.788025, 484.407990)
G_CAMERA_IMAGE = np.array([[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
BONNET_ROWS_FULL = 160  # the bottom 160 of 960 rows show the car bonnet
SUN = np.array([-0.35, 0.55, -0.76]) / np.linalg.norm([-0.35, 0.55, -0.76])  # towards the sun: south-east, 50 deg up
NIGHT_AMBIENT = 0.06  # sky glow and light from the city; street lamps and headlights add to it
RENDER_CHUNK = 1 << 17  # pixels shaded at once: bounds memory at 1280x960
OPENCV_DEMOSAIC = "COLOR_BayerGR2RGB"  # OpenCV's code that demosaics RobotCar's GBRG mosaic to RGB


def intrinsics(image_size: tuple[int, int]) -> tuple[float, float, float, float]:
    """``fx fy cx cy`` of the published model scaled to ``(W, H)`` (pixel-centre consistent)."""
    sx, sy = image_size[0] / FULL_SIZE[0], image_size[1] / FULL_SIZE[1]
    fx, fy, cx, cy = FULL_INTRINSICS
    return fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5


def camera_matrix(image_size: tuple[int, int]) -> np.ndarray:
    """3x3 K of :func:`intrinsics`."""
    fx, fy, cx, cy = intrinsics(image_size)
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def bonnet_rows(height: int) -> int:
    """How many bottom rows the bonnet covers at this image height (160 of 960)."""
    return int(round(height * BONNET_ROWS_FULL / FULL_SIZE[1]))


def pixel_rays(T_world_camera: np.ndarray, K: np.ndarray, image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """World-frame origins (N, 3) and unit directions (N, 3) of every pixel, row-major."""
    K = np.asarray(K, dtype=float)
    d = _camera_rays(tuple(K[:2].ravel()), tuple(image_size)) @ T_world_camera[:3, :3].T
    return np.broadcast_to(T_world_camera[:3, 3], d.shape).copy(), d


@functools.lru_cache(maxsize=4)
def _camera_rays(k: tuple[float, ...], image_size: tuple[int, int]) -> np.ndarray:
    """Unit pixel rays in the camera frame (cached: every frame of a traversal shares them)."""
    fx, _, cx, _, fy, cy = k
    w, h = image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    q = np.stack([(u.ravel() - cx) / fx, (v.ravel() - cy) / fy, np.ones(w * h)], axis=1)
    d = q @ G_CAMERA_IMAGE[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d.setflags(write=False)
    return d


def project(T_world_camera: np.ndarray, K: np.ndarray, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) of world points and their depth along the optical axis (N,)."""
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    cam = (np.asarray(points_world, dtype=float) - t) @ R  # world -> camera frame
    q = cam @ G_CAMERA_IMAGE[:3, :3]  # camera -> image frame (inverse of G is its transpose)
    z = q[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([K[0, 0] * q[:, 0] / z + K[0, 2], K[1, 1] * q[:, 1] / z + K[1, 2]], axis=1)
    return uv, z


def _sky(d: np.ndarray, condition: str) -> np.ndarray:
    up = np.clip(-d[:, 2], 0.0, 1.0)[:, None]
    if condition == "night":
        return np.array([0.004, 0.005, 0.008]) + up * np.array([0.002, 0.002, 0.004])
    return np.array([0.75, 0.82, 0.90]) * (1 - up) + np.array([0.30, 0.48, 0.80]) * up


def _day(albedo, normal, t) -> np.ndarray:
    light = 0.45 + 0.75 * np.clip(normal @ SUN, 0.0, None)
    haze = 1.0 - np.exp(-t / 400.0)
    return albedo * light[:, None] * (1 - haze[:, None]) + np.array([0.75, 0.82, 0.90]) * haze[:, None]


def _night(albedo, glow, normal, points, lamps, headlamp, forward) -> np.ndarray:
    light = np.full(len(points), NIGHT_AMBIENT)
    for lamp in lamps:
        to = lamp - points
        dist = np.linalg.norm(to, axis=1)
        cos = np.clip(np.einsum("ij,ij->i", normal, to) / np.maximum(dist, 1e-6), 0.0, None)
        light += 0.3 * cos / (1.0 + (dist / 10.0) ** 2)
    to = headlamp - points
    dist = np.linalg.norm(to, axis=1)
    cos = np.clip(np.einsum("ij,ij->i", normal, to) / np.maximum(dist, 1e-6), 0.0, None)
    beam = np.clip((np.einsum("ij,j->i", -to, forward) / np.maximum(dist, 1e-6) - 0.85) / 0.15, 0.0, 1.0)
    light += 3.0 * cos * beam / (1.0 + (dist / 6.0) ** 2)
    return albedo * light[:, None] + glow


def _glows(image, T_world_camera, K, depth, sources, colour, size_m) -> None:
    """Add blooming light blobs (lamp heads, headlights) visible from the camera, in place."""
    h, w = image.shape[:2]
    if len(sources) == 0:
        return
    uv, z = project(T_world_camera, K, sources)
    dist = np.linalg.norm(sources - T_world_camera[:3, 3], axis=1)
    for (u, v), zi, di in zip(uv, z, dist, strict=True):
        if zi <= 0.5 or not (-20 <= u < w + 20 and -20 <= v < h + 20):
            continue
        ui, vi = int(round(min(max(u, 0), w - 1))), int(round(min(max(v, 0), h - 1)))
        if depth[vi, ui] < di - 1.0:  # occluded
            continue
        sigma = max(1.2, K[0, 0] * size_m / di)
        reach = int(np.ceil(16 * sigma))  # the halo's exp(-r2/16) is below 1e-3 beyond
        r0, r1, c0, c1 = max(0, vi - reach), min(h, vi + reach + 1), max(0, ui - reach), min(w, ui + reach + 1)
        yy, xx = np.mgrid[r0:r1, c0:c1]
        r2 = ((xx - u) ** 2 + (yy - v) ** 2) / (2 * sigma**2)
        image[r0:r1, c0:c1] += (np.exp(-r2) * 1.5 + 0.15 * np.exp(-r2 / 16))[..., None] * colour


def _bonnet(image: np.ndarray, condition: str) -> None:
    """Paint the car bonnet over the bottom rows (same for every traversal), in place."""
    h, w = image.shape[:2]
    rows = bonnet_rows(h)
    if rows == 0:
        return
    v = np.linspace(0.0, 1.0, rows)[:, None]
    u = np.linspace(-1.0, 1.0, w)[None, :]
    shade = 0.10 + 0.08 * (1 - v) + 0.10 * np.exp(-((v - 0.25) ** 2) / 0.01 - (u**2) / 0.3)
    colour = np.array([0.30, 0.32, 0.38]) * (0.15 if condition == "night" else 1.0)
    image[h - rows :] = shade[..., None] * colour / 0.3


def _shade(world, T_world_camera, K, origins, dirs, condition) -> tuple[np.ndarray, np.ndarray]:
    """Linear radiance (N, 3) and hit distance (N,) of a block of pixel rays."""
    hits = world.cast(origins, dirs)
    hit = np.isfinite(hits.t)
    # metres per pixel at the hit, grazing angles widen it (anti-aliasing of the texture)
    cos = np.abs(np.einsum("ij,ij->i", hits.normal, dirs))
    footprint = np.where(hit, hits.t / K[0, 0] / np.maximum(cos, 0.2), 1.0)
    albedo, glow = world.albedo_and_glow(hits, footprint)
    radiance = _sky(dirs, condition)
    if condition == "day":
        radiance[hit] = _day(albedo[hit], hits.normal[hit], hits.t[hit])
        return radiance, hits.t
    cam_local = T_world_camera[:3, 3] - STREET_ORIGIN
    lamps = world.lamp_positions(cam_local[0] - 60.0, cam_local[0] + 120.0)
    headlamp = cam_local + T_world_camera[:3, :3] @ np.array([2.2, 0.0, 0.9])
    forward = T_world_camera[:3, 0]
    radiance[hit] = _night(albedo[hit], glow[hit], hits.normal[hit], hits.point[hit], lamps, headlamp, forward)
    return radiance, hits.t


def render(
    world,
    T_world_camera: np.ndarray,
    K: np.ndarray,
    image_size: tuple[int, int],
    condition: str = "day",
    noise_seed: int | None = None,
    bonnet: bool = True,
    exposure: float = 1.0,
) -> np.ndarray:
    """(H, W, 3) uint8 RGB of ``world`` seen from ``T_world_camera`` (camera = RobotCar vehicle frame).

    ``condition`` "day" (sun + sky + haze) or "night" (dark, street lamps, own headlights, lit windows,
    light blobs, stronger noise); ``noise_seed`` None renders without sensor noise.
    """
    if condition not in ("day", "night"):
        raise ValueError(f"condition must be 'day' or 'night', not {condition!r}")
    w, h = image_size
    origins, dirs = pixel_rays(T_world_camera, K, image_size)
    scene = (h - bonnet_rows(h)) * w if bonnet else h * w  # the bonnet hides the rest
    radiance = np.zeros((h * w, 3))
    depth = np.full(h * w, np.inf)
    for s in range(0, scene, RENDER_CHUNK):
        e = min(s + RENDER_CHUNK, scene)
        radiance[s:e], depth[s:e] = _shade(world, T_world_camera, K, origins[s:e], dirs[s:e], condition)
    image = radiance.reshape(h, w, 3) * exposure
    if condition == "night":
        x = T_world_camera[0, 3] - STREET_ORIGIN[0]
        lamps = world.lamp_positions(x - 60.0, x + 150.0) + STREET_ORIGIN
        _glows(image, T_world_camera, K, depth.reshape(h, w), lamps, np.array([1.0, 0.75, 0.4]), 0.12)
    if bonnet:
        _bonnet(image, condition)
    if noise_seed is not None:
        rng = np.random.default_rng(noise_seed)
        read, shot = (0.003, 0.012) if condition == "night" else (0.0015, 0.004)
        image = image + rng.normal(size=image.shape) * np.sqrt(read**2 + shot**2 * np.clip(image, 0, None))
    srgb = np.clip(image, 0.0, 1.0) ** (1 / 2.2)
    return np.round(srgb * 255.0).astype(np.uint8)


def mosaic_gbrg(rgb: np.ndarray) -> np.ndarray:
    """Single-channel Bayer GBRG mosaic of an (H, W, 3) RGB image: row 0 = G B G B, row 1 = R G R G."""
    out = np.empty(rgb.shape[:2], dtype=rgb.dtype)
    out[0::2, 0::2] = rgb[0::2, 0::2, 1]
    out[0::2, 1::2] = rgb[0::2, 1::2, 2]
    out[1::2, 0::2] = rgb[1::2, 0::2, 0]
    out[1::2, 1::2] = rgb[1::2, 1::2, 1]
    return out


def demosaic_gbrg(mosaic: np.ndarray) -> np.ndarray:
    """RGB from a GBRG mosaic with OpenCV (``cv2.COLOR_BayerGR2RGB``: OpenCV names codes by row 2)."""
    import cv2

    return cv2.cvtColor(mosaic, getattr(cv2, OPENCV_DEMOSAIC))
