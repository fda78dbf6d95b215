"""Fixed frames of the synthetic RobotCar: where the street lies in UTM and the published extrinsics."""

from __future__ import annotations

import numpy as np

from vpr_mcap.geometry.se3 import pose_from_xyzrpy

# UTM (northing, easting, down) of the local street frame's origin: a street in Oxford (zone 30U),
# the road surface 60 m above the ellipsoid (down = -60), so converters see real-looking numbers.
STREET_ORIGIN = np.array([5735000.0, 620000.0, -60.0])
UTM_ZONE = "30U"

# Height of the vehicle origin (= stereo camera) above the road. The published LD-MRS extrinsic puts
# that scanner 1.3777 m below the camera, so the camera must be higher than that.
CAMERA_HEIGHT_M = 1.5

# Published RobotCar extrinsics: sensor pose in the vehicle frame, "x y z roll pitch yaw".
EXTRINSICS: dict[str, tuple[float, ...]] = {
    "stereo": (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    "ins": (-1.7132, 0.1181, 1.1948, -0.0125, 0.0400, 0.0050),
    "lms_front": (1.7589, 0.2268, 1.0411, -0.0437, -1.4572, 0.0356),
    "lms_rear": (-2.5850, 0.2852, 1.0885, -2.8405, -1.5090, -0.3614),
    "ldmrs": (1.5349, 0.0090, 1.3777, 0.0205, 0.0767, -0.0299),
    "mono_left": (-0.0905, 1.6375, 0.2803, 0.2079, -0.2339, 1.2321),
    "mono_right": (-0.2587, -1.6810, 0.3226, -0.1961, -0.2469, -1.2675),
    "mono_rear": (-2.0582, 0.0894, 0.3675, -0.0119, -0.2498, 3.1283),
    # Radar RobotCar's two HDL-32E (its SDK's extrinsics/velodyne_*.txt, in the vehicle frame as its
    # build_pointcloud uses them): on the roof, turned by about 180 degrees
    "velodyne_left": (-0.60072, -0.34077, -0.26837, -0.0053948, -0.041998, -3.1337),
    "velodyne_right": (-0.61153, 0.55676, -0.27023, 0.0027052, -0.041999, -3.1357),
}


def T_vehicle(sensor: str) -> np.ndarray:
    """4x4 pose of ``sensor`` in the vehicle frame (published extrinsic)."""
    return pose_from_xyzrpy(*EXTRINSICS[sensor])
