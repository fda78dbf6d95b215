"""What a viewer opens on: one arrangement of five panels, as a Rerun blueprint (sent with every ``.rrd``) and as
the Foxglove layout (``docs/foxglove-layout.json``, the copy the demo writes beside its output, and
``vpr-mcap view --foxglove-layout`` for the topics of any annotated log).

::

    ┌───────────────────────────────┬─────────────────────┐
    │ query image: matches by fate, │ pair image: query | │   3 parts high
    │ vehicle boxes (large)         │ reference per pair  │
    ├───────────────────────────────┼─────────────────────┤
    │ 3-D: LiDAR submap, scans and  │ plot: Norm(t),      │   2 parts high
    │ the camera frustum            │ distance, score     │
    │                               ├─────────────────────┤
    │                               │ plot: Sum(Euler) deg│
    └───────────────────────────────┴─────────────────────┘

Without it Rerun lays out every entity in its automatic grid (13 panels: one plot per pair feature, the pair
image in a corner, the legend text of the matches drawn over the 3-D view). Both viewers get the panels, their
titles, their split and what each shows from here, so the two cannot drift apart; this module needs neither
viewer (rerun is imported only to build the blueprint).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vpr_mcap.contract import (
    TOPIC_CAMERA_INFO,
    TOPIC_DETECTIONS,
    TOPIC_IMAGE,
    TOPIC_LMS_FRONT,
    TOPIC_MATCHES,
    TOPIC_PAIR_FEATURES,
    TOPIC_PAIR_IMAGE,
    TOPIC_SUBMAP,
)
from vpr_mcap.io.atomic import atomic_output

__all__ = ["Arrangement", "PLOT_FIELDS", "ANGLE_FIELDS", "TITLES", "ROW_SHARES", "COLUMN_SHARES", "rerun_blueprint",
           "foxglove_layout", "write_foxglove_layout", "FOXGLOVE_LAYOUT_DOC", "how_to_open"]

# the pair features in the first plot: the paper's translation feature, the INS distance and the verifier's score
# (the match counts, hundreds, would flatten them; they stay in the recording, one click away)
PLOT_FIELDS = {"norm_t_m": "Norm(t) m", "distance_m": "INS distance m", "score": "verifier score"}
# Sum(Euler) on a plot of its own: a wrong ICP sums to hundreds of degrees, which flattened metres and scores
ANGLE_FIELDS = {"sum_euler_deg": "Sum(Euler) deg"}
TITLES = {"image": "query image: matches by fate (green kept), vehicle boxes",
          "pair": "the query frame's pairs: query | reference, match lines by fate",
          "3d": "LiDAR submap and scans around the camera",
          "plot": "pair features: Norm(t), INS distance, score",
          "angles": "pair features: Sum(Euler) rotation, deg"}
ROW_SHARES = (3, 2)  # the images' row, the 3-D view's and plot's row
COLUMN_SHARES = (3, 2)  # left: the query image, the 3-D view; right: the pair image, the plot
FOXGLOVE_LAYOUT_DOC = Path(__file__).parents[2] / "docs" / "foxglove-layout.json"


@dataclass(frozen=True)
class Arrangement:
    """The topics (entities) the panels show and the camera frame the 3-D view follows."""

    image_topic: str = TOPIC_IMAGE  # the camera the /vpr overlays belong to (annotate's image topic)
    calibration_topic: str = TOPIC_CAMERA_INFO
    camera_frame: str = "stereo_centre"  # the frame of /vpr/submap; the 3-D view follows it
    lidar_topic: str = TOPIC_LMS_FRONT  # the scans the submap is made of, shown beside it

    def overlay_entities(self) -> tuple[str, ...]:
        """Where ``vpr-mcap view`` puts the overlays of the query image (under its entity)."""
        return tuple(f"{self.image_topic}/{t.rsplit('/', 1)[-1]}" for t in (TOPIC_MATCHES, TOPIC_DETECTIONS))


def rerun_blueprint(arrangement: Arrangement | None = None) -> Any:
    """The Rerun blueprint of the arrangement (a ``rerun.blueprint.Blueprint``)."""
    import rerun.blueprint as rrb

    a = arrangement or Arrangement()
    not_in_3d = [f"- {entity}/**" for entity in a.overlay_entities()]  # 2-D overlays and their legend text
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(origin=a.image_topic, name=TITLES["image"]),
                rrb.Spatial2DView(origin=TOPIC_PAIR_IMAGE, name=TITLES["pair"]),
                column_shares=list(COLUMN_SHARES)),
            rrb.Horizontal(
                rrb.Spatial3DView(origin="/", name=TITLES["3d"],
                                  contents=[f"+ {TOPIC_SUBMAP}/**", f"+ {a.lidar_topic}/**", f"+ {a.image_topic}",
                                            "+ /transforms/**", *not_in_3d],
                                  spatial_information=rrb.SpatialInformation(target_frame=a.camera_frame)),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin=TOPIC_PAIR_FEATURES, name=TITLES["plot"],
                                       contents=[f"{TOPIC_PAIR_FEATURES}/{field}" for field in PLOT_FIELDS]),
                    rrb.TimeSeriesView(origin=TOPIC_PAIR_FEATURES, name=TITLES["angles"],
                                       contents=[f"{TOPIC_PAIR_FEATURES}/{field}" for field in ANGLE_FIELDS])),
                column_shares=list(COLUMN_SHARES)),
            row_shares=list(ROW_SHARES)),
        collapse_panels=True)  # the views only: no blueprint, selection or time panel over them at first


def how_to_open(rrd: str | Path) -> str:
    """How to open a recording, with a display and without one (``rerun`` alone fails there with a winit error):
    ``--serve-web`` serves the viewer to a browser (from another machine: forward ports 9090 and 9876)."""
    return (f"rerun {rrd} (no display: rerun --serve-web {rrd}, then open the http://127.0.0.1:9090 address it "
            "prints in a browser)")


def _split(shares: tuple[int, int]) -> float:
    return round(100 * shares[0] / sum(shares), 1)


def _foxglove_plot(fields: dict[str, str], title: str) -> dict:
    """A Foxglove Plot panel of pair-features fields (``field: label``) against time."""
    return {"paths": [{"value": f"{TOPIC_PAIR_FEATURES}.{field}", "enabled": True, "timestampMethod": "receiveTime",
                       "label": label} for field, label in fields.items()],
            "showLegend": True, "legendDisplay": "floating", "showXAxisLabels": True, "showYAxisLabels": True,
            "isSynced": True, "xAxisVal": "timestamp", "foxglovePanelTitle": title}


def foxglove_layout(arrangement: Arrangement | None = None) -> dict:
    """The Foxglove layout of the arrangement (Layouts → Import from file)."""
    a = arrangement or Arrangement()
    config = {
        "Image!vprquery": {"imageMode": {"imageTopic": a.image_topic, "calibrationTopic": a.calibration_topic,
                                         "annotations": {TOPIC_MATCHES: {"visible": True},
                                                         TOPIC_DETECTIONS: {"visible": True}}},
                           "foxglovePanelTitle": TITLES["image"]},
        "Image!vprpair": {"imageMode": {"imageTopic": TOPIC_PAIR_IMAGE}, "foxglovePanelTitle": TITLES["pair"]},
        "3D!vprsubmap": {"followTf": a.camera_frame,
                         "topics": {TOPIC_SUBMAP: {"visible": True, "colorField": "x", "colorMode": "colormap",
                                                   "colorMap": "turbo", "pointSize": 2},
                                    a.lidar_topic: {"visible": True, "pointSize": 3},
                                    a.calibration_topic: {"visible": True}},
                         "foxglovePanelTitle": TITLES["3d"]},
        "Plot!vprfeatures": _foxglove_plot(PLOT_FIELDS, TITLES["plot"]),
        "Plot!vprangles": _foxglove_plot(ANGLE_FIELDS, TITLES["angles"]),
    }
    columns = _split(COLUMN_SHARES)
    layout = {"direction": "column",
              "first": {"direction": "row", "first": "Image!vprquery", "second": "Image!vprpair",
                        "splitPercentage": columns},
              "second": {"direction": "row", "first": "3D!vprsubmap",
                         "second": {"direction": "column", "first": "Plot!vprfeatures", "second": "Plot!vprangles",
                                    "splitPercentage": 50.0},
                         "splitPercentage": columns},
              "splitPercentage": _split(ROW_SHARES)}
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1},
            "layout": layout}


def layout_text(arrangement: Arrangement | None = None) -> str:
    """The layout as the JSON text written to a file (2-space indent, a final newline)."""
    return json.dumps(foxglove_layout(arrangement), indent=2, ensure_ascii=False) + "\n"


def write_foxglove_layout(target: str | Path, arrangement: Arrangement | None = None) -> Path:
    """Write the Foxglove layout JSON atomically to ``target``."""
    with atomic_output(target, "w") as (_tmp, handle):
        handle.write(layout_text(arrangement))
    return Path(target)
