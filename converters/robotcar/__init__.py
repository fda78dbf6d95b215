"""Oxford RobotCar converter plugin: traversal folder -> MCAP (see ``docs/convert.md``)."""

from .converter import RobotCarConverter

__all__ = ["RobotCarConverter"]
