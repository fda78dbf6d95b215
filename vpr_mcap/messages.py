"""Message types of vpr-mcap: the Foxglove schemas we use, and the project's own ``vpr.*`` messages.

Converters and stages import message classes from here only, so the set of types a drive file can
hold is visible in one place. ``vpr.*`` messages are built from a descriptor declared in Python (no
protoc step); the MCAP protobuf writer embeds their descriptor in every file, so any reader can
decode them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message

__all__ = [
    "CameraCalibration",
    "Color",
    "CompressedImage",
    "FrameTransform",
    "ImageAnnotations",
    "LocationFix",
    "PackedElementField",
    "PairFeatures",
    "Point2",
    "PointCloud",
    "PointsAnnotation",
    "Pose",
    "PoseInFrame",
    "RawImage",
    "StageFeatures",
    "TextAnnotation",
]

_F = descriptor_pb2.FieldDescriptorProto

# (name, type, label) per field; numbers are assigned in order, so only ever append.
_STAGE_FIELDS = [
    ("stage", _F.TYPE_STRING, _F.LABEL_OPTIONAL),  # "matches", "dynamic", "ransac"
    ("n_matches", _F.TYPE_INT32, _F.LABEL_OPTIONAL),  # matches surviving this stage
    ("n_with_depth", _F.TYPE_INT32, _F.LABEL_OPTIONAL),  # of those, with a 3-D point at both ends
    ("icp_ok", _F.TYPE_BOOL, _F.LABEL_OPTIONAL),
    ("icp_status", _F.TYPE_STRING, _F.LABEL_OPTIONAL),
    ("rotation", _F.TYPE_DOUBLE, _F.LABEL_REPEATED),  # row-major 3x3, reference <- query camera
    ("translation", _F.TYPE_DOUBLE, _F.LABEL_REPEATED),  # metres
    ("sum_euler_deg", _F.TYPE_DOUBLE, _F.LABEL_OPTIONAL),  # NaN when ICP did not run (icp_status)
    ("norm_t_m", _F.TYPE_DOUBLE, _F.LABEL_OPTIONAL),  # NaN when ICP did not run
    ("icp_rmse_m", _F.TYPE_DOUBLE, _F.LABEL_OPTIONAL),  # residual RMS of the matched points after ICP; NaN when not run
]

_PAIR_FIELDS = [
    ("query_drive", _F.TYPE_STRING, _F.LABEL_OPTIONAL),
    ("reference_drive", _F.TYPE_STRING, _F.LABEL_OPTIONAL),
    ("query_timestamp", _F.TYPE_INT64, _F.LABEL_OPTIONAL),  # ns, = log_time of the query image
    ("reference_timestamp", _F.TYPE_INT64, _F.LABEL_OPTIONAL),  # ns
    ("method", _F.TYPE_STRING, _F.LABEL_OPTIONAL),  # matcher name, e.g. "aliked-lightglue"
    ("n_keypoints_query", _F.TYPE_INT32, _F.LABEL_OPTIONAL),
    ("n_keypoints_reference", _F.TYPE_INT32, _F.LABEL_OPTIONAL),
    ("n_matches_raw", _F.TYPE_INT32, _F.LABEL_OPTIONAL),  # matcher output
    ("n_matches_dynamic", _F.TYPE_INT32, _F.LABEL_OPTIONAL),  # after dropping matches on vehicles
    ("n_matches_ransac", _F.TYPE_INT32, _F.LABEL_OPTIONAL),  # after essential-matrix RANSAC
    ("n_matches", _F.TYPE_INT32, _F.LABEL_OPTIONAL),  # final: after all stages, with depth
    ("rotation", _F.TYPE_DOUBLE, _F.LABEL_REPEATED),  # final ICP rotation, row-major 3x3
    ("translation", _F.TYPE_DOUBLE, _F.LABEL_REPEATED),
    ("sum_euler_deg", _F.TYPE_DOUBLE, _F.LABEL_OPTIONAL),
    ("norm_t_m", _F.TYPE_DOUBLE, _F.LABEL_OPTIONAL),
    ("icp_ok", _F.TYPE_BOOL, _F.LABEL_OPTIONAL),
    ("label", _F.TYPE_INT32, _F.LABEL_OPTIONAL),  # 1 same place, 0 not, -1 unknown
    # the verifier's score (SVM decision value, log-odds); NaN when no model
    ("score", _F.TYPE_DOUBLE, _F.LABEL_OPTIONAL),
    ("distance_m", _F.TYPE_DOUBLE, _F.LABEL_OPTIONAL),  # ground-truth/INS distance; NaN if unknown
    ("stages", _F.TYPE_MESSAGE, _F.LABEL_REPEATED),  # per-stage ICP features (ablations)
    ("icp_status", _F.TYPE_STRING, _F.LABEL_OPTIONAL),  # final stage: ok, too_few_pairs, degenerate
    ("pair_index", _F.TYPE_INT32, _F.LABEL_OPTIONAL),  # position of the pair in the run's pair list (0-based)
    ("scored_method", _F.TYPE_STRING, _F.LABEL_OPTIONAL),  # method variant ``score`` is for; "" when unscored
    ("icp_rmse_m", _F.TYPE_DOUBLE, _F.LABEL_OPTIONAL),  # final stage; NaN when ICP did not run
    ("depth_coverage_query", _F.TYPE_DOUBLE, _F.LABEL_OPTIONAL),  # fraction of query keypoints with a LiDAR point
    ("depth_coverage_reference", _F.TYPE_DOUBLE, _F.LABEL_OPTIONAL),  # the same for the reference image
    ("probability", _F.TYPE_DOUBLE, _F.LABEL_OPTIONAL),  # calibrated P(same place); NaN without such a model
    ("accepted", _F.TYPE_INT32, _F.LABEL_OPTIONAL),  # the model's decision: 1 accept, 0 not accepted, -1 none
    ("decision", _F.TYPE_STRING, _F.LABEL_OPTIONAL),  # accept, reject or undecided (three-way model); "" none
]


def _build_vpr_file() -> descriptor_pb2.FileDescriptorProto:
    file = descriptor_pb2.FileDescriptorProto(name="vpr/pair_features.proto", package="vpr", syntax="proto3")
    for msg_name, fields in (("StageFeatures", _STAGE_FIELDS), ("PairFeatures", _PAIR_FIELDS)):
        msg = file.message_type.add(name=msg_name)
        for number, (name, ftype, label) in enumerate(fields, start=1):
            field = msg.field.add(name=name, number=number, type=ftype, label=label)
            if ftype == _F.TYPE_MESSAGE:
                field.type_name = ".vpr.StageFeatures"
    return file


_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(_build_vpr_file())
if TYPE_CHECKING:  # built at run time from the descriptor above: a type checker knows none of their fields

    class _BuiltAtRunTime(Message):
        def __init__(self, *args: Any, **fields: Any) -> None: ...
        def __getattr__(self, name: str) -> Any: ...
        def __setattr__(self, name: str, value: Any) -> None: ...

    StageFeatures = PairFeatures = _BuiltAtRunTime
else:
    StageFeatures = message_factory.GetMessageClass(_POOL.FindMessageTypeByName("vpr.StageFeatures"))
    PairFeatures = message_factory.GetMessageClass(_POOL.FindMessageTypeByName("vpr.PairFeatures"))

# A decoded message as the reader yields it: a ``vpr.*`` class is built at run time from the descriptor above,
# so a type checker knows none of its fields (Any rather than object: reading its fields is what callers do).
Decoded = Any
