"""The file contract: the names a drive MCAP, an annotated MCAP and a pair-features table are read by.

Converters write the drive topics, annotate writes the ``/vpr/*`` topics and metadata, export reads the pair
features, a viewer layout names topics: every one of them takes the name from here, so a name is defined once.
Plain strings and numbers only (no protobuf), so that any layer can import it.
"""

from __future__ import annotations

# ---------------------------------------------------------------------------------- drive topics (convert)
TOPIC_IMAGE = "/stereo/centre/image"  # foxglove.CompressedImage of the centre camera
TOPIC_CAMERA_INFO = "/stereo/centre/camera_info"  # foxglove.CameraCalibration of the image as stored
TOPIC_LMS_FRONT = "/lms_front/points"  # foxglove.PointCloud, the scanner the submap is built from
TOPIC_INS_POSE = "/ins/pose"  # foxglove.PoseInFrame of the vehicle in ``map`` (``world`` in older files)
TOPIC_INS_FIX = "/ins/fix"  # foxglove.LocationFix (what a map panel shows)
TOPIC_TF = "/tf"  # foxglove.FrameTransform map -> vehicle
TOPIC_TF_STATIC = "/tf_static"  # foxglove.FrameTransform of every sensor in ``vehicle``, and world -> map

# the smallest image side a frame can be used with (after the bonnet crop and any resize): DISK needs more than 16 px,
# ORB's pyramid more than 1 (measured on random images: SIFT, ORB, ALIKED and DISK all extract and match at 32 px);
# a smaller image is a message annotate cannot use (skipped)
MIN_IMAGE_SIDE_PX = 32

# INS smoothing under the LiDAR submap: io.sync.SyncConfig.smoothing, one of vpr_mcap.choices.Smoothing (recorded
# in the metadata as "smoothing")

# frames (docs/channels.md): UTM north-east-down, and the drive's local metric frame at its first fix
FRAME_WORLD = "world"
FRAME_MAP = "map"

# ------------------------------------------------------------------------------- annotate topics (annotate)
VPR_PREFIX = "/vpr/"
TOPIC_MATCHES = "/vpr/matches"  # match points by fate over the query image
TOPIC_DETECTIONS = "/vpr/detections"  # dynamic-object boxes over the query image
TOPIC_PAIR_IMAGE = "/vpr/pair_image"  # query | reference pictures with match lines
TOPIC_PAIR_FEATURES = "/vpr/pair_features"  # one vpr.PairFeatures per pair: what export reads
TOPIC_SUBMAP = "/vpr/submap"  # the LiDAR submap of a frame, in its camera frame
# an annotate run of several matchers (annotate/lanes.py) writes each method's matches, pair images and pair
# features on the topic with the method as a last level: /vpr/pair_features/sift, /vpr/matches/orb, ...


def is_topic_of(topic: str, base: str) -> bool:
    """Whether ``topic`` is ``base`` or a method's ``base/<method>`` (``/vpr/pair_features/orb``)."""
    return topic == base or topic.startswith(base + "/")

# schema (protobuf full name) of every topic the project writes
SCHEMAS = {
    TOPIC_IMAGE: "foxglove.CompressedImage",
    TOPIC_CAMERA_INFO: "foxglove.CameraCalibration",
    TOPIC_LMS_FRONT: "foxglove.PointCloud",
    TOPIC_INS_POSE: "foxglove.PoseInFrame",
    TOPIC_INS_FIX: "foxglove.LocationFix",
    TOPIC_TF: "foxglove.FrameTransform",
    TOPIC_TF_STATIC: "foxglove.FrameTransform",
    TOPIC_MATCHES: "foxglove.ImageAnnotations",
    TOPIC_DETECTIONS: "foxglove.ImageAnnotations",
    TOPIC_PAIR_IMAGE: "foxglove.CompressedImage",
    TOPIC_PAIR_FEATURES: "vpr.PairFeatures",
    TOPIC_SUBMAP: "foxglove.PointCloud",
}

# ------------------------------------------------------------------------------------------------ metadata
METADATA_SOURCE = "vpr_mcap.source"  # written by a converter: traversal, how it was converted
METADATA_ANNOTATE = "vpr_mcap.annotate"  # written by annotate: inputs and the configuration it ran with
METADATA_PROVENANCE = "vpr_mcap.provenance"  # written by annotate: tool version, time, each input's name/size/content
# written by annotate and submap: messages skipped, pairs dropped (io/problems.py)
METADATA_PROBLEMS = "vpr_mcap.problems"
METADATA_PREFIX = "vpr_mcap."  # a processor's own record is METADATA_PREFIX + its name


def processor_metadata(name: str) -> str:
    """Name of the Metadata record a processor called ``name`` writes its configuration to."""
    return METADATA_PREFIX + name


# --------------------------------------------------------------------------------- stages of the pair pass
STAGE_MATCHES, STAGE_DYNAMIC, STAGE_RANSAC = "matches", "dynamic", "ransac"
STAGES = (STAGE_MATCHES, STAGE_DYNAMIC, STAGE_RANSAC)  # the order filters run in; vpr.StageFeatures.stage
# stage -> suffix of the method variant it defines in the pair-features table (``M``, ``M+icp``, ...)
STAGE_METHOD_SUFFIX = {STAGE_MATCHES: "+icp", STAGE_DYNAMIC: "+icp+yolo", STAGE_RANSAC: "+icp+yolo+ransac"}

# fate of one match: removed by a filter, or kept (with or without a 3-D point at both ends)
FATE_DYNAMIC, FATE_RANSAC, FATE_KEPT, FATE_NO_DEPTH = "dynamic", "ransac", "kept", "no_depth"
# fate -> RGBA (0..1) of its match points and lines: kept green, no depth yellow, dropped by RANSAC red, dropped as
# dynamic magenta. Part of the file: the viewer (view/archetypes.py) reads a point's fate back from its colour.
FATE_COLORS = {
    FATE_KEPT: (0.1, 0.9, 0.2, 1.0),
    FATE_NO_DEPTH: (1.0, 0.85, 0.0, 1.0),  # survived every filter but one end has no 3-D point: not used by ICP
    FATE_RANSAC: (0.95, 0.15, 0.1, 1.0),
    FATE_DYNAMIC: (0.9, 0.1, 0.9, 1.0),
}

# Where matched ICP cannot run (fewer than 3 pairs with depth, or collinear points) the pose features are NaN
# in vpr.StageFeatures / vpr.PairFeatures and null in the pair-features table, with icp_status saying why:
# no sentinel values (files annotated before this carry 540 / 173.2 there; export nulls them by status).
