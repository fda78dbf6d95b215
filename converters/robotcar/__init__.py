"""Oxford RobotCar converter plugin: traversal folder -> MCAP (see ``docs/convert.md``)."""

from converters.robotcar.converter import RobotCarConverter

__all__ = ["RobotCarConverter"]
