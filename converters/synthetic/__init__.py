"""A synthetic Oxford RobotCar world: a procedural street, ray-cast sensors, RobotCar on-disk layout.

>>> from vpr_mcap_converters.synthetic import SynthConfig, write_traversal
>>> folder = write_traversal("data", SynthConfig(frames=20, condition="night", seed=1))
"""

from .camera import (
    G_CAMERA_IMAGE,
    OPENCV_DEMOSAIC,
    bonnet_rows,
    camera_matrix,
    demosaic_gbrg,
    intrinsics,
    mosaic_gbrg,
    pixel_rays,
    project,
)
from .config import SynthConfig
from .frames import CAMERA_HEIGHT_M, EXTRINSICS, STREET_ORIGIN, T_vehicle
from .ins import InsNoise, Trajectory
from .texture import FACADE, MARKING, POLE, ROAD, SIDEWALK, SKY, SURFACE_NAMES, VEHICLE
from .world import SyntheticWorld
from .writer import read_poses, timeline, trajectory, write_traversal

__all__ = [
    "CAMERA_HEIGHT_M",
    "EXTRINSICS",
    "FACADE",
    "G_CAMERA_IMAGE",
    "InsNoise",
    "MARKING",
    "OPENCV_DEMOSAIC",
    "POLE",
    "ROAD",
    "SIDEWALK",
    "SKY",
    "STREET_ORIGIN",
    "SURFACE_NAMES",
    "SynthConfig",
    "SyntheticWorld",
    "T_vehicle",
    "Trajectory",
    "VEHICLE",
    "bonnet_rows",
    "camera_matrix",
    "demosaic_gbrg",
    "intrinsics",
    "mosaic_gbrg",
    "pixel_rays",
    "project",
    "read_poses",
    "timeline",
    "trajectory",
    "write_traversal",
]
