"""Log dialects: how a drive recorded by any robot is read (docs/sources.md).

A *dialect* (the project's own Foxglove-protobuf channels, ROS 2 CDR, ROS 1, Foxglove JSON) knows which message
types it can read and decodes each into the typed records of :mod:`vpr_mcap.io.sources.records`; a *role*
(image, camera_info, lidar, pose, fix, imu, transforms) is what a topic is used for, found from its type. Nothing
above this package names a topic or a decoder.
"""
