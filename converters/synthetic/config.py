"""What one synthetic traversal is: the options of ``vpr-mcap synth``."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SynthConfig:
    """One traversal of the synthetic street.

    ``world_seed`` fixes the street (same in every traversal of one world); ``seed`` fixes this
    traversal: INS noise, parked cars, start time, speed variations, sensor noise.
    """

    frames: int = 20
    condition: str = "day"  # "day" or "night"
    lateral_offset: float = 0.0  # metres to the right of the usual driving line
    seed: int = 0
    world_seed: int = 0
    image_size: tuple[int, int] = (320, 240)  # (W, H); intrinsics scale from the published 1280x960
    camera_hz: float = 4.0  # RobotCar's stereo runs at 16 Hz; 4 Hz spaces frames 2 m apart at 8 m/s
    speed: float = 8.0  # mean speed, m/s
    margin_m: float = 25.0  # INS and LiDAR start this far before the first frame and end after the last
    start_m: float = 0.0  # along-street position (local x, north) of the first camera frame
    lane_y: float = -1.75  # driving line across the street (UK: left lane), before lateral_offset
    lidar_range_noise_m: float = 0.01
    lms_hz: float = 50.0
    ldmrs_hz: float = 12.5
    ins_hz: float = 50.0
    velodyne_hz: float = 0.0  # raw HDL-32E scans (velodyne_left/right/<t>.png) at this rate; 0: none
    velodyne_azimuths: int = 720  # columns per HDL-32E scan (0.5 deg; the real sensor has about 2170 at 10 Hz)

    def __post_init__(self) -> None:
        if self.condition not in ("day", "night"):
            raise ValueError(f"condition must be 'day' or 'night', not {self.condition!r}")
        if self.frames < 1:
            raise ValueError("frames must be >= 1")
        if min(self.image_size) < 8 or any(s % 2 for s in self.image_size):
            raise ValueError(f"image size must be even and >= 8 pixels, not {self.image_size}")
        if self.camera_hz <= 0 or self.speed <= 0 or self.margin_m < 0:
            raise ValueError("camera_hz and speed must be > 0, margin_m >= 0")
        if self.velodyne_hz < 0 or not 1 <= self.velodyne_azimuths <= 36000:
            raise ValueError("velodyne_hz must be >= 0 and velodyne_azimuths in 1..36000")
