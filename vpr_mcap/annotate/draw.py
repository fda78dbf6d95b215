"""What a viewer draws: match points by fate, detection boxes, a side-by-side match image (docs/annotate.md).

All pixel coordinates are in the image *as stored* in the drive (the matcher's crop/resize undone via
``FrameResult.to_original``), so the annotations sit on ``/stereo/centre/image`` exactly.
"""

from __future__ import annotations

import cv2
import numpy as np

from vpr_mcap.annotate.frames import PreparedFrame
from vpr_mcap.contract import FATE_DYNAMIC, FATE_KEPT, FATE_NO_DEPTH, FATE_RANSAC
from vpr_mcap.io.codecs import decode_image, encode_image, pointcloud_from_array
from vpr_mcap.matching import PairMatchResult
from vpr_mcap.matching.detectors.yolo import COCO_IDS
from vpr_mcap.messages import Color, ImageAnnotations, Point2, PointCloud, PointsAnnotation, TextAnnotation

# fate -> RGBA (0..1): kept green, no depth yellow, dropped by RANSAC red, dropped as dynamic magenta
FATE_COLORS = {
    FATE_KEPT: (0.1, 0.9, 0.2, 1.0),
    FATE_NO_DEPTH: (1.0, 0.85, 0.0, 1.0),  # survived every filter but one end has no 3-D point: not used by ICP
    FATE_RANSAC: (0.95, 0.15, 0.1, 1.0),
    FATE_DYNAMIC: (0.9, 0.1, 0.9, 1.0),
}
BOX_COLOR = (0.1, 0.6, 1.0, 1.0)
PAIR_IMAGE_FRAME = "vpr_pair_image"
_COCO_NAMES = {v: k for k, v in COCO_IDS.items()}


def match_fates(match: PairMatchResult, has_depth: np.ndarray) -> np.ndarray:
    """Fate per match: ``dynamic``, ``ransac``, ``kept`` (used by ICP) or ``no_depth``."""
    fates = match.fates.astype("<U8").copy()
    fates[(fates == FATE_KEPT) & ~has_depth] = FATE_NO_DEPTH
    return fates


def _color(rgba: tuple[float, float, float, float]) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _points_annotation(kind: int, xy: np.ndarray, rgba, timestamp_ns: int, thickness: float) -> PointsAnnotation:
    ann = PointsAnnotation(type=kind, outline_color=_color(rgba), thickness=thickness)
    ann.timestamp.FromNanoseconds(int(timestamp_ns))
    ann.points.extend(Point2(x=float(x), y=float(y)) for x, y in xy)
    return ann


def _text(xy: tuple[float, float], text: str, rgba, timestamp_ns: int, size: float = 12.0) -> TextAnnotation:
    ann = TextAnnotation(text=text, font_size=size, text_color=_color(rgba), background_color=_color((0, 0, 0, 0.6)))
    ann.timestamp.FromNanoseconds(int(timestamp_ns))
    ann.position.x, ann.position.y = float(xy[0]), float(xy[1])
    return ann


def matches_annotation(query: PreparedFrame, match: PairMatchResult, fates: np.ndarray) -> ImageAnnotations:
    """The query frame's match points, one POINTS annotation per fate, and a legend with the counts."""
    t = query.timestamp_ns
    xy = query.result.to_original(match.pts_a)
    msg = ImageAnnotations()
    legend = []
    for fate, rgba in FATE_COLORS.items():
        sel = fates == fate
        legend.append(f"{fate} {int(sel.sum())}")
        if sel.any():
            msg.points.append(_points_annotation(PointsAnnotation.POINTS, xy[sel], rgba, t, 4.0))
    msg.texts.append(_text((4, 14), "  ".join(legend), (1, 1, 1, 1), t))
    return msg


def detections_annotation(frame: PreparedFrame) -> ImageAnnotations:
    """Dynamic-object boxes as LINE_LOOPs with the class name (and confidence) above each."""
    t = frame.timestamp_ns
    det = frame.result.detections
    msg = ImageAnnotations()
    for box, cls, score in zip(det.boxes, det.class_ids, det.scores):
        (x0, y0), (x1, y1) = frame.result.to_original(box.reshape(2, 2))
        corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        msg.points.append(_points_annotation(PointsAnnotation.LINE_LOOP, corners, BOX_COLOR, t, 2.0))
        msg.texts.append(_text((x0, max(y0 - 4, 10)), f"{_COCO_NAMES.get(int(cls), str(int(cls)))} {score:.2f}", BOX_COLOR, t))
    return msg


def _bgr255(rgba) -> tuple[int, int, int]:
    return tuple(int(255 * c) for c in rgba[:3])  # RGB order: the canvas is RGB


def pair_image(query: PreparedFrame, reference: PreparedFrame, match: PairMatchResult, fates: np.ndarray,
               caption: str) -> object:
    """Query | reference side by side (stored images), a line per match coloured by fate, a caption."""
    a, b = decode_image(query.compressed), decode_image(reference.compressed)
    h = max(a.shape[0], b.shape[0])
    canvas = np.zeros((h, a.shape[1] + b.shape[1], 3), dtype=np.uint8)
    canvas[: a.shape[0], : a.shape[1]] = a
    canvas[: b.shape[0], a.shape[1]:] = b
    pa = query.result.to_original(match.pts_a)
    pb = reference.result.to_original(match.pts_b) + np.array([a.shape[1], 0.0])
    order = np.argsort([list(FATE_COLORS).index(f) for f in fates])[::-1]  # kept drawn last (on top)
    for i in order:
        color = _bgr255(FATE_COLORS[fates[i]])
        p, q = tuple(int(round(v)) for v in pa[i]), tuple(int(round(v)) for v in pb[i])
        cv2.line(canvas, p, q, color, 1, cv2.LINE_AA)
        cv2.circle(canvas, p, 2, color, -1)
        cv2.circle(canvas, q, 2, color, -1)
    cv2.putText(canvas, caption, (4, h - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return encode_image(canvas, query.timestamp_ns, PAIR_IMAGE_FRAME, lossless=False)


def submap_cloud(points_camera: np.ndarray, timestamp_ns: int, frame_id: str, max_points: int) -> PointCloud:
    """The frame's LiDAR submap (camera frame), evenly thinned to at most ``max_points``."""
    pts = np.asarray(points_camera, dtype=np.float32).reshape(-1, 3)
    if len(pts) > max_points > 0:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(np.int64)]
    return pointcloud_from_array(pts, ("x", "y", "z"), timestamp_ns, frame_id)
