"""What one synthetic traversal is: the options of ``vpr-mcap synth``."""

from __future__ import annotations

from dataclasses import dataclass

from vpr_mcap.choices import Condition
from vpr_mcap.config import check, setting

MAX_SEED = 100_000  # a traversal starts 3 days later per seed (writer.start_time_us): it stays a calendar date


def camera_size(size: tuple[int, int]) -> None:
    """A synthetic camera's (W, H): even (the intrinsics scale from 1280x960 by halves) and at least 8 px."""
    if min(size) < 8 or any(s % 2 for s in size):
        raise ValueError(f"must be even and >= 8 pixels, not {size[0]}x{size[1]}")


@dataclass(frozen=True)
class SynthConfig:
    """One traversal of the synthetic street.

    ``world_seed`` fixes the street (same in every traversal of one world); ``seed`` fixes this
    traversal: INS noise, parked cars, start time, speed variations, sensor noise.
    """

    frames: int = setting(20, ge=1)
    condition: Condition = Condition.DAY
    lateral_offset: float = 0.0  # metres to the right of the usual driving line
    seed: int = setting(0, ge=0, le=MAX_SEED)
    world_seed: int = setting(0, ge=0)
    image_size: tuple[int, int] = setting((320, 240), check=camera_size)  # (W, H); intrinsics scale from 1280x960
    camera_hz: float = setting(4.0, gt=0)  # RobotCar's stereo runs at 16 Hz; 4 Hz spaces frames 2 m apart at 8 m/s
    speed: float = setting(8.0, gt=0)  # mean speed, m/s
    margin_m: float = setting(25.0, ge=0)  # INS and LiDAR start this far before the first frame and end after the last
    start_m: float = 0.0  # along-street position (local x, north) of the first camera frame
    lane_y: float = -1.75  # driving line across the street (UK: left lane), before lateral_offset
    lidar_range_noise_m: float = setting(0.01, ge=0)
    lms_hz: float = setting(50.0, gt=0)
    ldmrs_hz: float = setting(12.5, gt=0)
    ins_hz: float = setting(50.0, gt=0)
    velodyne_hz: float = setting(0.0, ge=0)  # raw HDL-32E scans (velodyne_left/right/<t>.png) at this rate; 0: none
    velodyne_azimuths: int = setting(720, ge=1, le=36000)  # columns per HDL-32E scan (0.5 deg; the real one ~2170)

    def __post_init__(self) -> None:
        check(self)
