"""One decoded message -> the Rerun archetypes that show it (docs/view.md).

A drive's sensor messages come as the source layer's records (:mod:`vpr_mcap.io.sources.records`), whatever
the log's dialect; the ``/vpr/*`` overlays and pair features as their protobuf classes. Pure functions of a
message: which entity they go to and when is :mod:`vpr_mcap.view.rrd`'s business.
Frames are Rerun *named* frames with the MCAP ``frame_id`` names, so the ``/tf`` tree carries over as it
is (``world``, ``vehicle``, ``stereo_centre``, ...).
"""

from __future__ import annotations

import math

import numpy as np
import rerun as rr

from vpr_mcap.contract import FATE_COLORS
from vpr_mcap.errors import UnusableMessage
from vpr_mcap.geometry.se3 import quaternion_from_rotation
from vpr_mcap.io.codecs import pinhole_intrinsics
from vpr_mcap.io.sources.images import rgb_pixels
from vpr_mcap.io.sources.records import Calibration, Cloud, Fix, Image, Transform
from vpr_mcap.messages import PointsAnnotation
from vpr_mcap.verifier import verdict
from vpr_mcap.verifier.columns import ACCEPT, REJECT

# class id of each match fate (its index in contract.FATE_COLORS), for an AnnotationContext legend
FATE_CLASS_IDS = {fate: i for i, fate in enumerate(FATE_COLORS)}
_FATE_OF_RGBA = {tuple(round(c, 3) for c in rgba): fate for fate, rgba in FATE_COLORS.items()}
LINE_KINDS = (PointsAnnotation.LINE_LOOP, PointsAnnotation.LINE_STRIP, PointsAnnotation.LINE_LIST)
# vpr.PairFeatures fields plotted as time series (one Scalars entity each)
PAIR_FEATURE_SERIES = ("n_matches_raw", "n_matches_dynamic", "n_matches_ransac", "n_matches", "sum_euler_deg",
                       "norm_t_m", "score", "distance_m", "label")


def _rgba8(color) -> list[int]:
    """A ``foxglove.Color`` (0..1 floats) as 0..255 RGBA."""
    return _rgba8_tuple((color.r, color.g, color.b, color.a))


def _rgba8_tuple(rgba) -> list[int]:
    return [int(round(255 * max(0.0, min(1.0, c)))) for c in rgba]


def fate_of(color) -> str | None:
    """The match fate whose colour (contract.FATE_COLORS) a ``foxglove.Color`` is, else None."""
    return _FATE_OF_RGBA.get(tuple(round(c, 3) for c in (color.r, color.g, color.b, color.a)))


def fate_annotation_context() -> rr.AnnotationContext:
    """Class id -> fate name and colour, so the viewer labels match points by fate."""
    return rr.AnnotationContext([(i, fate, _rgba8_tuple(FATE_COLORS[fate])) for fate, i in FATE_CLASS_IDS.items()])


def transform(edge: Transform) -> rr.Transform3D:
    """One edge of the transform tree as a Transform3D from ``child`` into ``parent`` (an
    :class:`~vpr_mcap.errors.UnusableMessage` for a non-finite one)."""
    if not np.isfinite(edge.T).all():
        raise UnusableMessage(f"transform {edge.parent} -> {edge.child} is not finite")
    xyzw = quaternion_from_rotation(edge.T[:3, :3])
    return rr.Transform3D(translation=edge.T[:3, 3], quaternion=rr.Quaternion(xyzw=xyzw), parent_frame=edge.parent,
                          child_frame=edge.child)


def pinhole(calibration: Calibration) -> rr.Pinhole:
    """A camera calibration as a Pinhole hanging off the image's optical frame (x right, y down, z forward, which is
    Rerun's RDF); an :class:`~vpr_mcap.errors.UnusableMessage` for one that describes no camera."""
    try:
        K, width, height = pinhole_intrinsics(calibration.K, calibration.width, calibration.height)
    except ValueError as exc:
        raise UnusableMessage(str(exc)) from None
    return rr.Pinhole(image_from_camera=K, resolution=[width, height], camera_xyz=rr.ViewCoordinates.RDF,
                      parent_frame=calibration.frame_id)


def image(record: Image) -> rr.EncodedImage | rr.Image:
    """A camera image: JPEG or PNG bytes as stored (not decoded), raw pixels of any ROS encoding as RGB."""
    if record.compressed:
        fmt = record.encoding.lower()  # "jpeg", "png", or image_transport's "rgb8; jpeg compressed bgr8"
        codec = fmt.split(";", 1)[1].split()[0] if ";" in fmt else fmt
        media = {"jpeg": "image/jpeg", "jpg": "image/jpeg", "png": "image/png"}.get(codec)
        return rr.EncodedImage(contents=record.data, media_type=media)
    return rr.Image(rgb_pixels(record), color_model="RGB")


def points3d(cloud: Cloud) -> rr.Points3D:
    """A point cloud's finite x, y, z in its ``frame_id`` (the message's own pose applied)."""
    return rr.Points3D(cloud.points.astype(np.float32))


def geo_point(fix: Fix) -> rr.GeoPoints:
    """A satellite fix as a point on Rerun's map view (one that says it has no fix is unusable)."""
    if not fix.ok:
        raise UnusableMessage("the receiver says it has no fix")
    return rr.GeoPoints(lat_lon=[[fix.latitude, fix.longitude]])


def match_points(msg) -> rr.Points2D:
    """The POINTS of a match ``ImageAnnotations``, coloured (and class-labelled) by fate."""
    xy, colors, class_ids = [], [], []
    for ann in msg.points:
        if ann.type != PointsAnnotation.POINTS:
            continue
        fate = fate_of(ann.outline_color)
        for p in ann.points:
            xy.append((p.x, p.y))
            colors.append(_rgba8(ann.outline_color))
            class_ids.append(FATE_CLASS_IDS.get(fate or "", len(FATE_CLASS_IDS)))
    return rr.Points2D(np.array(xy, dtype=np.float32).reshape(-1, 2), colors=np.array(colors, np.uint8).reshape(-1, 4),
                       class_ids=np.array(class_ids, dtype=np.uint16), radii=-2.0)  # negative radius: UI points


def line_strips(msg) -> rr.LineStrips2D:
    """The LINE_STRIP / LINE_LOOP (closed) / LINE_LIST (pairs) annotations of an ``ImageAnnotations``."""
    strips, colors = [], []
    for ann in msg.points:
        if ann.type not in LINE_KINDS:
            continue
        xy = [(p.x, p.y) for p in ann.points]
        if ann.type == PointsAnnotation.LINE_LIST:
            pieces = [xy[i:i + 2] for i in range(0, len(xy) - 1, 2)]
        else:
            pieces = [xy + xy[:1] if ann.type == PointsAnnotation.LINE_LOOP else xy]
        strips += pieces
        colors += [_rgba8(ann.outline_color)] * len(pieces)
    return rr.LineStrips2D(strips, colors=np.array(colors, np.uint8).reshape(-1, 4))


# Rerun draws a point's label centred on the point, where Foxglove (and the annotation's position) means its start:
# the anchor goes half the label's width to the right, at this many pixels a character (Rerun's label font is
# about 7 px wide a character at the image's own scale; a wider guess only moves the label right)
LABEL_CHAR_PX = 7.0


def text_anchor(text) -> tuple[float, float]:
    """Where a ``TextAnnotation`` starting at its position is anchored for Rerun's centred label."""
    return text.position.x + LABEL_CHAR_PX * len(text.text) / 2, text.position.y


def texts(msg) -> rr.Points2D:
    """An ``ImageAnnotations``' texts as labelled, invisible anchor points (Rerun draws the label), each label
    starting where the annotation starts (not centred there: the legend at x = 4 lost its left half)."""
    xy = np.array([text_anchor(t) for t in msg.texts], dtype=np.float32).reshape(-1, 2)
    return rr.Points2D(xy, labels=[t.text for t in msg.texts], colors=[_rgba8(t.text_color) for t in msg.texts],
                       radii=0.0, show_labels=True)


def boxes(msg) -> rr.Boxes2D:
    """A detections ``ImageAnnotations`` (one LINE_LOOP per box, its label the text of the same index)."""
    loops = [a for a in msg.points if a.type == PointsAnnotation.LINE_LOOP]
    corners = [np.array([(p.x, p.y) for p in a.points], dtype=np.float64).reshape(-1, 2) for a in loops]
    mins = np.array([c.min(axis=0) for c in corners]).reshape(-1, 2)
    maxs = np.array([c.max(axis=0) for c in corners]).reshape(-1, 2)
    labels = [t.text for t in msg.texts] if len(msg.texts) == len(loops) else None
    return rr.Boxes2D(mins=mins, sizes=maxs - mins, labels=labels,
                      colors=np.array([_rgba8(a.outline_color) for a in loops], np.uint8).reshape(-1, 4))


def decision_log(msg) -> rr.TextLog | None:
    """A scored pair's decision as a line of the decisions log (level: the decision), None when unscored."""
    said = verdict(msg)
    if not said:
        return None
    level = (msg.decision or {1: ACCEPT, 0: REJECT}.get(msg.accepted, "score")).upper()
    where = f"query {msg.query_timestamp} ns, reference {msg.reference_timestamp} ns"
    return rr.TextLog(f"pair {msg.pair_index}: {said} by {msg.scored_method}; label {msg.label}, "
                      f"{msg.distance_m:.1f} m ({where})", level=level)


def pair_feature_values(msg) -> dict[str, float]:
    """The plotted ``vpr.PairFeatures`` fields (NaN score: no model) as floats, NaNs left out."""
    values = {name: float(getattr(msg, name)) for name in PAIR_FEATURE_SERIES}
    return {name: v for name, v in values.items() if not math.isnan(v)}
