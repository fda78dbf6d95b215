"""What a viewer draws: match points by fate, detection boxes, the query frame's pairs side by side.

One message per query frame on each image and annotation topic, at the query image's log time and with its
timestamp (so the image panel overlays it), holding every pair of that frame: a viewer shows one message per
topic per instant, so one message per pair would hide all but the last (docs/annotate.md).

All pixel coordinates are in the image *as stored* in the drive (the matcher's crop/resize undone via
``FrameResult.to_original``), so the annotations sit on ``/stereo/centre/image`` exactly.

A query frame with more than :data:`DRAWN_PAIRS` pairs has its first :data:`DRAWN_PAIRS` drawn, and the
picture and the legend say how many more there are (every pair still gets its ``/vpr/pair_features``): a
picture of 300 pairs would pass OpenCV's 65,500-pixel limit, and nobody reads 300 legend lines. A picture
larger than that limit either way (huge frames) is scaled down to fit.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vpr_mcap.annotate.frames import PreparedFrame
from vpr_mcap.annotate.verify import QueryPairs, VerifiedPair
from vpr_mcap.contract import FATE_COLORS, FATE_DYNAMIC, FATE_KEPT, FATE_NO_DEPTH, FATE_RANSAC, TOPIC_PAIR_FEATURES
from vpr_mcap.io.codecs import encode_image
from vpr_mcap.io.sources.images import rgb_pixels
from vpr_mcap.matching.detectors.yolo import COCO_IDS
from vpr_mcap.messages import Color, CompressedImage, ImageAnnotations, Point2, PointsAnnotation, TextAnnotation

BOX_COLOR = (0.1, 0.6, 1.0, 1.0)
PAIR_IMAGE_FRAME = ""  # the composite is no camera's picture: no frame (and nothing a transform tree lacks)
LEGEND_LINE_PX = 14
DRAWN_PAIRS = 8  # pairs of one query frame drawn in its /vpr/matches and /vpr/pair_image
MAX_PICTURE_PX = 65_500  # OpenCV's JPEG encoder refuses a side longer than this
_COCO_NAMES = {v: k for k, v in COCO_IDS.items()}


def stored_pixels(frame: PreparedFrame) -> np.ndarray:
    """The RGB pixels of a frame's image as read (a frame kept without it is a programming error, said so)."""
    if frame.stored is None:
        raise ValueError(f"frame {frame.timestamp_ns} ns was kept without its image: a processor that draws it "
                         "declares needs_image")
    return rgb_pixels(frame.stored)


def _color(rgba: tuple[float, float, float, float]) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _points_annotation(kind: PointsAnnotation.Type.ValueType, xy: np.ndarray, rgba, timestamp_ns: int,
                       thickness: float) -> PointsAnnotation:
    ann = PointsAnnotation(type=kind, outline_color=_color(rgba), thickness=thickness)
    ann.timestamp.FromNanoseconds(int(timestamp_ns))
    ann.points.extend(Point2(x=float(x), y=float(y)) for x, y in xy)
    return ann


def _text(xy: tuple[float, float], text: str, rgba, timestamp_ns: int, size: float = 12.0) -> TextAnnotation:
    ann = TextAnnotation(text=text, font_size=size, text_color=_color(rgba), background_color=_color((0, 0, 0, 0.6)))
    ann.timestamp.FromNanoseconds(int(timestamp_ns))
    ann.position.x, ann.position.y = float(xy[0]), float(xy[1])
    return ann


def more_pairs(frame: QueryPairs) -> str:
    """``pairs 1-8 of 300 drawn; every pair is on /vpr/pair_features`` ("" when all are drawn)."""
    if frame.count <= len(frame.pairs):
        return ""
    return f"pairs 1-{len(frame.pairs)} of {frame.count} drawn; every pair is on {TOPIC_PAIR_FEATURES}"


def legend(index: int, count: int, pair: VerifiedPair) -> str:
    """``pair 1/3: 2.1 m, label 1  kept 12  no_depth 3  ransac 20  dynamic 0``."""
    head = f"pair {index + 1}/{count}: {pair.pair.distance_m:.1f} m, label {pair.pair.label}"
    return "  ".join([head, *(f"{fate} {int((pair.fates == fate).sum())}" for fate in FATE_COLORS)])


def matches_annotation(frame: QueryPairs) -> ImageAnnotations:
    """The query frame's match points of every pair of this batch, one POINTS annotation per pair and fate
    (pair-list order, empty fates left out), one legend line per pair with its counts, and a last line when
    the frame has more pairs than are drawn (:func:`more_pairs`)."""
    query, t = frame.query, frame.query.timestamp_ns
    msg = ImageAnnotations()
    for i, pair in enumerate(frame.pairs):
        xy = query.result.to_original(pair.match.pts_a)
        for fate, rgba in FATE_COLORS.items():
            sel = pair.fates == fate
            if sel.any():
                msg.points.append(_points_annotation(PointsAnnotation.POINTS, xy[sel], rgba, t, 4.0))
        msg.texts.append(_text((4, LEGEND_LINE_PX * (i + 1)), legend(frame.first + i, frame.count, pair),
                               (1, 1, 1, 1), t))
    if more := more_pairs(frame):
        msg.texts.append(_text((4, LEGEND_LINE_PX * (len(frame.pairs) + 1)), more, (1, 1, 1, 1), t))
    return msg


def detections_annotation(frame: PreparedFrame) -> ImageAnnotations:
    """Dynamic-object boxes as LINE_LOOPs with the class name (and confidence) above each."""
    t = frame.timestamp_ns
    det = frame.result.detections
    msg = ImageAnnotations()
    for box, cls, score in zip(det.boxes, det.class_ids, det.scores, strict=True):
        (x0, y0), (x1, y1) = frame.result.to_original(box.reshape(2, 2))
        corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        msg.points.append(_points_annotation(PointsAnnotation.LINE_LOOP, corners, BOX_COLOR, t, 2.0))
        msg.texts.append(_text((x0, max(y0 - 4, 10)), f"{_COCO_NAMES.get(int(cls), str(int(cls)))} {score:.2f}",
                               BOX_COLOR, t))
    return msg


def _rgb255(rgba) -> tuple[int, int, int]:
    r, g, b = (int(255 * c) for c in rgba[:3])  # RGB order: the canvas is RGB
    return r, g, b


def caption(pair: VerifiedPair) -> str:
    """INS distance, label, kept / raw matches and, when scored, the score, probability and decision."""
    msg = pair.features
    return (f"{pair.pair.distance_m:.1f} m  label {pair.pair.label}  kept {msg.n_matches}/{len(pair.match.matches)}"
            + ("" if math.isnan(msg.score) else f"  score {msg.score:.2f}")
            + ("" if math.isnan(msg.probability) else f"  p {msg.probability:.2f}")
            + {1: "  accepted", 0: "  rejected"}.get(msg.accepted, ""))


# what the pair image's legend calls each fate, in the order it lists them (kept first: what ICP used)
FATE_LEGEND = {FATE_KEPT: "kept (ICP)", FATE_NO_DEPTH: "no LiDAR depth", FATE_RANSAC: "RANSAC outlier",
               FATE_DYNAMIC: "on a vehicle"}
OTHER_LINES_OPACITY = 0.45  # the matches ICP did not use are drawn thin and faded under the kept ones


def _legend_box(canvas: np.ndarray, counts: dict[str, int]) -> None:
    """A colour legend in the top-left corner: a swatch of each fate's colour, its name and its count."""
    scale, thick, line_h = 0.38, 1, 13
    width = 14 + max(cv2.getTextSize(f"{FATE_LEGEND[f]} {counts.get(f, 0)}", cv2.FONT_HERSHEY_SIMPLEX, scale,
                                     thick)[0][0]
                     for f in FATE_LEGEND) + 26
    height = 6 + line_h * len(FATE_LEGEND)
    region = canvas[2:2 + height, 2:2 + width]
    region[:] = (region * 0.35).astype(np.uint8)  # a dark box, so the legend reads on any picture
    for i, fate in enumerate(FATE_LEGEND):
        y = 2 + 4 + line_h * i + line_h // 2
        color = _rgb255(FATE_COLORS[fate])
        cv2.rectangle(canvas, (8, y - 1), (26, y + 1), color, -1)  # a swatch of the line colour
        cv2.putText(canvas, f"{FATE_LEGEND[fate]} {counts.get(fate, 0)}", (32, y + 4), cv2.FONT_HERSHEY_SIMPLEX,
                    scale, (255, 255, 255), thick, cv2.LINE_AA)


def pair_canvas(query: PreparedFrame, query_rgb: np.ndarray, pair: VerifiedPair) -> np.ndarray:
    """Query | reference side by side (stored images), a line per match coloured by fate (the kept ones, which
    ICP used, bold and on top of the others, which are thin and faded), a colour legend and the caption."""
    a, b = query_rgb, stored_pixels(pair.reference)
    h = max(a.shape[0], b.shape[0])
    canvas = np.zeros((h, a.shape[1] + b.shape[1], 3), dtype=np.uint8)
    canvas[: a.shape[0], : a.shape[1]] = a
    canvas[: b.shape[0], a.shape[1]:] = b
    pa = query.result.to_original(pair.match.pts_a)
    pb = pair.reference.result.to_original(pair.match.pts_b) + np.array([a.shape[1], 0.0])
    kept = pair.fates == FATE_KEPT
    others = canvas.copy()
    for i in np.flatnonzero(~kept)[::-1]:  # the others first, faded onto the picture
        color = _rgb255(FATE_COLORS[str(pair.fates[i])])
        p, q = tuple(int(round(v)) for v in pa[i]), tuple(int(round(v)) for v in pb[i])
        cv2.line(others, p, q, color, 1, cv2.LINE_AA)
    canvas[:] = cv2.addWeighted(others, OTHER_LINES_OPACITY, canvas, 1 - OTHER_LINES_OPACITY, 0)
    color = _rgb255(FATE_COLORS[FATE_KEPT])
    for i in np.flatnonzero(kept):  # then the kept ones, bold, on top
        p, q = tuple(int(round(v)) for v in pa[i]), tuple(int(round(v)) for v in pb[i])
        cv2.line(canvas, p, q, color, 2, cv2.LINE_AA)
        cv2.circle(canvas, p, 2, color, -1)
        cv2.circle(canvas, q, 2, color, -1)
    _legend_box(canvas, {fate: int((pair.fates == fate).sum()) for fate in FATE_LEGEND})
    cv2.putText(canvas, caption(pair), (4, h - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return canvas


def pair_image(frame: QueryPairs) -> CompressedImage:
    """The pairs of this batch, one row each (pair-list order): query | reference with its match lines; under
    them a line saying how many more the frame has (:func:`more_pairs`). Scaled down when a side would pass
    :data:`MAX_PICTURE_PX`."""
    query_rgb = stored_pixels(frame.query)
    rows = [pair_canvas(frame.query, query_rgb, pair) for pair in frame.pairs]
    width = max(r.shape[1] for r in rows)
    if more := more_pairs(frame):
        banner = np.zeros((2 * LEGEND_LINE_PX, width, 3), dtype=np.uint8)
        cv2.putText(banner, more, (4, LEGEND_LINE_PX + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1,
                    cv2.LINE_AA)
        rows.append(banner)
    canvas = np.vstack([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows])
    if max(canvas.shape[:2]) > MAX_PICTURE_PX:
        s = MAX_PICTURE_PX / max(canvas.shape[:2])
        size = (max(1, int(canvas.shape[1] * s)), max(1, int(canvas.shape[0] * s)))
        canvas = cv2.resize(canvas, size, interpolation=cv2.INTER_AREA)
    return encode_image(canvas, frame.query.timestamp_ns, PAIR_IMAGE_FRAME, lossless=False)
