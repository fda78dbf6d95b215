"""Write one synthetic traversal in the Oxford RobotCar on-disk layout, plus its ground truth."""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from vpr_mcap.errors import InputError
from vpr_mcap.geometry.se3 import pose_from_xyzrpy, xyzrpy_from_pose
from vpr_mcap.io.atomic import atomic_folder

from . import camera, lidar
from .config import SynthConfig
from .frames import CAMERA_HEIGHT_M, EXTRINSICS, STREET_ORIGIN, UTM_ZONE, T_vehicle
from .ins import InsNoise, Trajectory, ins_solution, utm_to_latlon
from .noise import hash_u64
from .world import SyntheticWorld

INS_HEADER = (
    "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
    "velocity_north,velocity_east,velocity_down,roll,pitch,yaw"
)
POSE_HEADER = "timestamp,x,y,z,roll,pitch,yaw"
GENERATOR = "vpr-mcap synthetic robotcar 1"

Progress = Callable[[int, int], None]


@dataclasses.dataclass(frozen=True)
class Timeline:
    """Sensor timestamps (UNIX microseconds) of one traversal."""

    stereo: np.ndarray
    ins: np.ndarray
    lms_front: np.ndarray
    ldmrs: np.ndarray
    velodyne: np.ndarray  # both HDL-32E scan together (empty when the config has none)


def start_time_us(cfg: SynthConfig) -> int:
    """Traversal start (UNIX us) from the seed: seed 0 by day starts 2014-12-09 13:21:02 UTC."""
    base = dt.datetime(2014, 12, 9, 13, 21, 2, tzinfo=dt.UTC)
    shift = dt.timedelta(days=3 * cfg.seed, seconds=int(hash_u64(cfg.seed, 5)[0] % np.uint64(3000)) if cfg.seed else 0)
    if cfg.condition == "night":
        shift += dt.timedelta(hours=8, minutes=7)
    return int((base + shift).timestamp()) * 1_000_000


def folder_name(t_us: int) -> str:
    """RobotCar folder name of a start time, e.g. ``2014-12-09-13-21-02`` (UTC)."""
    return dt.datetime.fromtimestamp(t_us / 1e6, tz=dt.UTC).strftime("%Y-%m-%d-%H-%M-%S")


def _ticks(rng: np.random.Generator, start: int, end: int, period_us: float, jitter_us: int) -> np.ndarray:
    n = int((end - start) // period_us) + 1
    t = start + np.round(np.arange(n) * period_us).astype(np.int64)
    return np.sort(t + rng.integers(-jitter_us, jitter_us + 1, n))


def timeline(cfg: SynthConfig) -> Timeline:
    """All sensor timestamps: camera frames, with INS and LiDAR ``margin_m`` before and after."""
    rng = np.random.default_rng([cfg.seed, cfg.world_seed, 3])
    t0 = start_time_us(cfg)
    margin_us = int(np.ceil(cfg.margin_m / (0.85 * cfg.speed) * 1e6))
    period = 1e6 / cfg.camera_hz
    cam0 = t0 + margin_us
    stereo = cam0 + np.round(np.arange(cfg.frames) * period).astype(np.int64)
    stereo[1:] += rng.integers(-300, 301, cfg.frames - 1)
    end = int(stereo[-1]) + margin_us
    return Timeline(
        stereo=stereo,
        ins=_ticks(rng, t0, end, 1e6 / cfg.ins_hz, 50),
        lms_front=_ticks(rng, t0 + 3000, end, 1e6 / cfg.lms_hz, 200),
        ldmrs=_ticks(rng, t0 + 11000, end, 1e6 / cfg.ldmrs_hz, 500),
        velodyne=_ticks(rng, t0 + 7000, end, 1e6 / cfg.velodyne_hz, 300) if cfg.velodyne_hz else np.zeros(0, np.int64),
    )


def trajectory(cfg: SynthConfig) -> Trajectory:
    """The true trajectory of a traversal (local x = ``start_m`` at the first camera frame)."""
    return Trajectory(cfg, int(timeline(cfg).stereo[0]))


def _pose_rows(t_us: np.ndarray, poses: np.ndarray) -> str:
    lines = [POSE_HEADER]
    for t, T in zip(t_us, poses, strict=True):
        x, y, z, r, p, w = xyzrpy_from_pose(T)
        lines.append(f"{int(t)},{x:.6f},{y:.6f},{z:.6f},{r:.9f},{p:.9f},{w:.9f}")
    return "\n".join(lines) + "\n"


def read_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a ground-truth pose CSV: ``(timestamps (N,) int64 us, poses (N, 4, 4))``."""
    path = Path(path)
    with path.open() as f:
        header = f.readline().strip()
        if header != POSE_HEADER:
            raise InputError(path, f"expected header {POSE_HEADER!r}, got {header!r}", line=1)
        rows = [line.split(",") for line in f if line.strip()]
    t = np.array([int(r[0]) for r in rows], dtype=np.int64)
    poses = np.array([pose_from_xyzrpy(*map(float, r[1:7])) for r in rows]).reshape(-1, 4, 4)
    return t, poses


def _write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def _write_png(path: Path, image: np.ndarray) -> None:
    """Encode with OpenCV, write with Python: a full disk is an error naming the errno (imwrite only says False)."""
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise ValueError(f"OpenCV cannot encode {path.name} as PNG ({image.shape}, {image.dtype})")
    path.write_bytes(data.tobytes())


def _write_static(root: Path, cfg: SynthConfig) -> None:
    """extrinsics/*.txt and models/stereo_narrow_left.txt."""
    for sensor, values in EXTRINSICS.items():
        _write_text(root / "extrinsics" / f"{sensor}.txt", " ".join(f"{v:g}" for v in values) + "\n")
    fx, fy, cx, cy = camera.intrinsics(cfg.image_size)
    g = "\n".join(" ".join(f"{v:g}" for v in row) for row in camera.G_CAMERA_IMAGE)
    _write_text(root / "models" / "stereo_narrow_left.txt", f"{fx:.6f} {fy:.6f} {cx:.6f} {cy:.6f}\n{g}\n")


def _write_images(root, cfg, world, traj, stamps, progress) -> None:
    K = camera.camera_matrix(cfg.image_size)
    exposure = 1.0 + 0.1 * (np.random.default_rng([cfg.seed, 11]).random() - 0.5) * 2
    out = root / "stereo" / "centre"
    out.mkdir(parents=True)
    poses = traj.vehicle_poses(stamps)
    for i, (t, T) in enumerate(zip(stamps, poses, strict=True)):
        noise_seed = int(hash_u64(cfg.seed, cfg.world_seed, 13, i)[0] >> np.uint64(1))
        rgb = world.render(T, K, cfg.image_size, cfg.condition, noise_seed, bonnet=True, exposure=exposure)
        _write_png(out / f"{int(t)}.png", camera.mosaic_gbrg(rgb))
        if progress:
            progress(i + 1, len(stamps))
    _write_text(root / "stereo.timestamps", "".join(f"{int(t)} 1\n" for t in stamps))
    _write_text(root / "ground_truth" / "camera_poses.csv", _pose_rows(stamps, poses))


def _write_scans(root, name, stamps, poses_vehicle, world, cfg, model, reflect) -> None:
    out = root / name
    out.mkdir(parents=True)
    rng = np.random.default_rng([cfg.seed, cfg.world_seed, 17 if reflect else 19])
    T_sensor = T_vehicle(name)
    dirs = model.directions()
    for s in range(0, len(stamps), 64):
        poses = poses_vehicle[s : s + 64] @ T_sensor
        scans = lidar.scan(world, poses, dirs, model.max_range, rng, cfg.lidar_range_noise_m, reflect)
        for t, pts in zip(stamps[s : s + 64], scans, strict=True):
            pts.tofile(out / f"{int(t)}.bin")
    _write_text(root / f"{name}.timestamps", "".join(f"{int(t)} 1\n" for t in stamps))
    _write_text(root / "ground_truth" / f"{name}_poses.csv", _pose_rows(stamps, poses_vehicle))


def _write_velodyne(root: Path, name: str, stamps: np.ndarray, traj: Trajectory, world: SyntheticWorld,
                    cfg: SynthConfig, stream: int) -> None:
    """Raw HDL-32E PNG scans ``<name>/<t>.png`` from the published extrinsic, and their true poses."""
    out = root / name
    out.mkdir(parents=True)
    rng = np.random.default_rng([cfg.seed, cfg.world_seed, 23, stream])
    model = lidar.Hdl32eModel(azimuths=cfg.velodyne_azimuths)
    poses = traj.vehicle_poses(stamps)
    for t, T in zip(stamps, poses, strict=True):
        image = lidar.velodyne_image(world, T @ T_vehicle(name), model, int(t), rng, cfg.lidar_range_noise_m)
        _write_png(out / f"{int(t)}.png", image)
    _write_text(root / f"{name}.timestamps", "".join(f"{int(t)} 1\n" for t in stamps))
    _write_text(root / "ground_truth" / f"{name}_poses.csv", _pose_rows(stamps, poses))


def _write_ins(root: Path, cfg: SynthConfig, traj: Trajectory, stamps: np.ndarray) -> None:
    xyzrpy, vel, truth = ins_solution(traj, stamps, cfg.seed)
    lat, lon = utm_to_latlon(xyzrpy[:, 0], xyzrpy[:, 1], int(UTM_ZONE[:-1]))
    lines = [INS_HEADER]
    for i, t in enumerate(stamps):
        n, e, d, r, p, y = xyzrpy[i]
        vn, ve, vd = vel[i]
        lines.append(
            f"{int(t)},INS_SOLUTION_GOOD,{lat[i]:.9f},{lon[i]:.9f},{-d:.6f},{n:.6f},{e:.6f},{d:.6f},{UTM_ZONE},"
            f"{vn:.6f},{ve:.6f},{vd:.6f},{r:.9f},{p:.9f},{y:.9f}"
        )
    _write_text(root / "gps" / "ins.csv", "\n".join(lines) + "\n")
    _write_text(root / "ground_truth" / "ins_poses.csv", _pose_rows(stamps, truth))


def _world_json(cfg: SynthConfig, world: SyntheticWorld) -> str:
    meta = {
        "generator": GENERATOR,
        "world_seed": cfg.world_seed,
        "seed": cfg.seed,
        "config": dataclasses.asdict(cfg),
        "street_origin_ned": STREET_ORIGIN.tolist(),
        "road_down_m": float(STREET_ORIGIN[2]),
        "camera_height_m": CAMERA_HEIGHT_M,
        "intrinsics": list(camera.intrinsics(cfg.image_size)),
        "bonnet_rows": camera.bonnet_rows(cfg.image_size[1]),
        "bayer_pattern": "GBRG",
        "opencv_demosaic": camera.OPENCV_DEMOSAIC,
        "layout": dataclasses.asdict(world.layout),
        "ins_noise": dataclasses.asdict(InsNoise()),
    }
    return json.dumps(meta, indent=2) + "\n"


def write_traversal(
    out_dir: str | Path, cfg: SynthConfig = SynthConfig(), progress: Progress | None = None, overwrite: bool = False
) -> Path:
    """Write a traversal folder (named by its start time) under ``out_dir`` and return its path.

    The folder is built beside the target and renamed into place at the end, so an interrupted run
    leaves nothing at the target path. ``progress(done, total)`` is called after every image.
    """
    times = timeline(cfg)
    target = Path(out_dir) / folder_name(start_time_us(cfg))
    if target.exists() and not overwrite:
        raise InputError(target, "already exists (remove it, pass overwrite, or pick another --seed)")
    # built beside the target and put in place whole; on failure nothing stays, not even a folder it made
    with atomic_folder(target, replace=overwrite) as tmp:
        world = SyntheticWorld(world_seed=cfg.world_seed, seed=cfg.seed)
        traj = Trajectory(cfg, int(times.stereo[0]))
        _write_static(tmp, cfg)
        _write_text(tmp / "ground_truth" / "world.json", _world_json(cfg, world))
        _write_ins(tmp, cfg, traj, times.ins)
        _write_scans(tmp, "lms_front", times.lms_front, traj.vehicle_poses(times.lms_front), world, cfg,
                     lidar.LmsModel(), True)
        _write_scans(tmp, "ldmrs", times.ldmrs, traj.vehicle_poses(times.ldmrs), world, cfg, lidar.LdmrsModel(), False)
        if len(times.velodyne):
            for stream, name in enumerate(("velodyne_left", "velodyne_right")):
                _write_velodyne(tmp, name, times.velodyne, traj, world, cfg, stream)
        _write_images(tmp, cfg, world, traj, times.stereo, progress)
    return target
