"""What one synthetic traversal is: the options of ``vpr-mcap synth``."""

from __future__ import annotations

from dataclasses import dataclass

from vpr_mcap.choices import Condition
from vpr_mcap.config import check, setting

MAX_SEED = 100_000  # a traversal starts 3 days later per seed (writer.start_time_us): it stays a calendar date
MAX_SIDE = 4096  # px: a frame is rendered in float64 several times over (4096 x 4096: about 1.2 GB at its peak)
MAX_FRAMES = 100_000  # a day of driving at 4 Hz is about 350 000 frames; a synthetic street is shorter


def camera_size(size: tuple[int, int]) -> None:
    """A synthetic camera's (W, H): even (the intrinsics scale from 1280x960 by halves), at least 8 px and at most
    :data:`MAX_SIDE` (the memory of rendering it)."""
    if min(size) < 8 or any(s % 2 for s in size):
        raise ValueError(f"must be even and >= 8 pixels, not {size[0]}x{size[1]}")
    if max(size) > MAX_SIDE:
        raise ValueError(f"must be at most {MAX_SIDE} pixels a side, not {size[0]}x{size[1]}")


@dataclass(frozen=True)
class SynthConfig:
    """One traversal of the synthetic street.

    ``world_seed`` fixes the street (same in every traversal of one world); ``seed`` fixes this
    traversal: INS noise, parked cars, start time, speed variations, sensor noise.
    """

    frames: int = setting(20, ge=1, le=MAX_FRAMES, help="camera frames")
    condition: Condition = setting(Condition.DAY, help="lighting")
    lateral_offset: float = setting(0.0, help="metres right of the usual driving line")
    seed: int = setting(0, ge=0, le=MAX_SEED, help="traversal seed: INS noise, parked cars, start time, speed")
    world_seed: int = setting(0, ge=0, help="street seed (same for traversals of one place)")
    image_size: tuple[int, int] = setting((320, 240), check=camera_size,  # (W, H)
                                          help="WxH; the published 1280x960 intrinsics are scaled")
    # RobotCar's stereo runs at 16 Hz; 4 Hz spaces frames 2 m apart at 8 m/s
    camera_hz: float = setting(4.0, gt=0, le=1000, help="camera frame rate")
    speed: float = setting(8.0, gt=0, le=100, help="mean speed, m/s")
    margin_m: float = setting(25.0, ge=0, le=10_000)  # INS and LiDAR start this far before the first frame, end after
    start_m: float = setting(0.0, help="along-street position of the first frame, metres")  # local x, north
    # a closed circuit on the one street (ins.Trajectory): north, a U-turn, back south in the other lane, a U-turn
    loop_m: float = setting(0.0, ge=0, help="drive a loop: this far north, a U-turn into the other lane, back to the "
                                            "start, a U-turn, and round again (0: straight on), metres")
    lane_y: float = -1.75  # driving line across the street (UK: left lane), before lateral_offset
    lidar_range_noise_m: float = setting(0.01, ge=0)
    lms_hz: float = setting(50.0, gt=0, le=1000)  # each rate sizes its sensor's records along the drive
    ldmrs_hz: float = setting(12.5, gt=0, le=1000)
    ins_hz: float = setting(50.0, gt=0, le=1000)
    # raw HDL-32E scans as velodyne_left/right/<t>.png
    velodyne_hz: float = setting(0.0, ge=0, le=100, help="also write both HDL-32E as raw PNG scans at this rate "
                                 "(0: none)")
    velodyne_azimuths: int = setting(720, ge=1, le=36000)  # columns per HDL-32E scan (0.5 deg; the real one ~2170)

    def __post_init__(self) -> None:
        check(self)
