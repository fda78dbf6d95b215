"""A fixed annotate scenario and what its outputs contain, to compare a refactored annotate with the output
of the code it replaced (``tests/data/annotate_golden.json``, written from main at e723230, before annotate
became a streaming pass of processors; its pair features equal those of be6b7a3, the submaps moved in the
last float32 digit with a more exact so3_log).

The scenario: two synthetic day traversals of one street (seeds 1 and 3, 0.5 m apart), SIFT, no detector;
annotated drive against drive, the drive against itself (revisits), and once more scored by an SVM trained on
the first run's export; plus a small demo (SIFT) whose held-out table is kept. Only what the refactor must
not change is recorded: every pair's features, the Parquet rows, the detections and submap of every query
frame, every pair's match points by fate, a coarse picture of every pair image, and the demo table.

Regenerate only for a deliberate change of the results (say why in the commit), from the code whose output
is the reference::

    VPR_MCAP_WRITE_GOLDEN=1 .venv/bin/python -m pytest -q tests/test_annotate_golden.py

(for another tree, e.g. ``git archive main | tar -x -C /tmp/main``: copy this file and the test there and run
the same from that folder with ``PYTHONPATH=/tmp/main``).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from google.protobuf.json_format import MessageToDict

from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig, annotate
from vpr_mcap.io.codecs import array_from_pointcloud, decode_image
from vpr_mcap.io.plugins import convert
from vpr_mcap.io.reader import iter_messages
from vpr_mcap.learn.export import export_table
from vpr_mcap.matching import MatchingConfig
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

GOLDEN = Path(__file__).parent / "data" / "annotate_golden.json"
POS, NEG = 3.0, 10.0
BLOCKS = (4, 8)  # rows x columns of the coarse picture of a pair image (mean RGB per block)


def config(cache: Path, **pairs) -> AnnotateConfig:
    """SIFT, no detector, the paper's RANSAC (what the recorded code ran), the test radii."""
    return AnnotateConfig(matching=MatchingConfig(matcher="sift", detector="none", ransac_method="paper"),
                          pairs=PairSelectionConfig(positive_radius_m=POS, negative_radius_m=NEG, **pairs),
                          cache_dir=cache)


def drives(root: Path) -> dict[str, Path]:
    """The two converted traversals."""
    return street_in(root).drives


@dataclass(frozen=True)
class Street:
    """The scenario's two traversals: the synthetic RobotCar folders and the converted drives, by name."""

    folders: dict[str, Path]
    drives: dict[str, Path]


def street_in(root: Path) -> Street:
    """Write and convert the two traversals under ``root``."""
    folders, out = {}, {}
    for name, seed, offset in (("a", 1, 0.0), ("b", 3, 0.5)):
        folders[name] = write_traversal(root / "src", SynthConfig(frames=14, seed=seed, lateral_offset=offset))
        out[name] = root / f"{name}.mcap"
        convert(folders[name], out[name])
    return Street(folders, out)


_street: list[Street] = []


def street(tmp_path_factory) -> Street:
    """The two traversals, written once per test session (read them, never change them: other modules share
    them)."""
    if not _street:
        _street.append(street_in(tmp_path_factory.mktemp("street")))
    return _street[0]


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def fields(values: dict) -> dict:
    """Scalars as they are, lists and messages as a digest of their JSON: short, and a diff names the field."""
    return {k: v if isinstance(v, (int, str, float, bool)) else sha(json.dumps(v, sort_keys=True).encode())
            for k, v in values.items()}


def _finite(value):
    """JSON-safe floats: NaN as the string 'nan' (json.dump would write a bare NaN)."""
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    return value


def coarse_picture(image_rgb: np.ndarray) -> str:
    """Mean of each channel over a BLOCKS grid, one decimal: survives JPEG re-encoding, not a wrong picture."""
    h, w = image_rgb.shape[:2]
    rows, cols = BLOCKS
    out = []
    for i in range(rows):
        for j in range(cols):
            block = image_rgb[i * h // rows:(i + 1) * h // rows, j * w // cols:(j + 1) * w // cols]
            out.extend(f"{v:.1f}" for v in block.reshape(-1, 3).mean(axis=0))
    return " ".join(out)


def legend_counts(text: str) -> dict[str, int]:
    """``pair 1/3: 2.1 m, label 1  kept 3  no_depth 1  ransac 2  dynamic 0`` -> counts by fate."""
    return {fate: int(n) for fate, n in (part.rsplit(" ", 1) for part in text.split("  ")[1:])}


def per_pair(path: Path) -> list[dict]:
    """For every pair (export order): its features, its match points by fate, a coarse pair image.

    One ``/vpr/matches`` and one ``/vpr/pair_image`` message per query frame: the frame's pairs in pair-list
    order, a legend line and the non-empty fates' point sets per pair, one picture row per pair.
    """
    feats = [m for _, _, m in iter_messages(path, ["/vpr/pair_features"])]
    matches = [m for _, _, m in iter_messages(path, ["/vpr/matches"])]
    images = [m for _, _, m in iter_messages(path, ["/vpr/pair_image"])]
    assert len(matches) == len(images) == len({f.query_timestamp for f in feats})
    out, i = [], 0
    for ann, img in zip(matches, images, strict=True):
        picture, start = decode_image(img), 0
        height = picture.shape[0] // len(ann.texts)
        for row, text in enumerate(ann.texts):
            counts = legend_counts(text.text)
            n = sum(1 for c in counts.values() if c)
            out.append({
                "features": fields(MessageToDict(feats[i], preserving_proto_field_name=True)),
                "match_points": [sha(p.SerializeToString()) for p in ann.points[start:start + n]],
                "legend": counts,
                "pair_image": coarse_picture(picture[row * height:(row + 1) * height]),
            })
            start += n
            i += 1
    assert i == len(feats)
    return out


def submap_summary(cloud) -> str:
    """Point count, frame and mean x, y, z (mm) of a submap: a wrong window or frame changes it, the last
    float32 digit of a point (e.g. a more exact pose interpolation) does not."""
    points, _ = array_from_pointcloud(cloud)
    mean = points[:, :3].astype(np.float64).mean(axis=0) if len(points) else np.zeros(3)
    return f"{len(points)} {cloud.frame_id} " + " ".join(f"{v:.3f}" for v in mean)


def per_query_frame(path: Path) -> dict[str, dict[str, str]]:
    """Detections and submap message of every query frame, by log time."""
    out: dict[str, dict[str, str]] = {}
    for topic, t, msg in iter_messages(path, ["/vpr/detections", "/vpr/submap"]):
        out.setdefault(str(t), {})[topic] = (submap_summary(msg) if topic == "/vpr/submap"
                                             else sha(msg.SerializeToString()))
    return out


def parquet_columns(path: Path) -> dict[str, str]:
    """A digest of every column of the export (rows in order), without the file path."""
    table = export_table([path])
    return {name: sha(json.dumps([_finite(v) for v in table.column(name).to_pylist()]).encode())
            for name in table.column_names if name != "source"} | {"rows": str(table.num_rows)}


def annotated(path: Path) -> dict:
    return {"pairs": per_pair(path), "frames": per_query_frame(path), "parquet": parquet_columns(path)}


def demo_table(root: Path) -> list[dict]:
    """The small demo's held-out table (SIFT: fast and the same on every machine with this OpenCV)."""
    from vpr_mcap.demo import TEST_LIST, DemoConfig, run_demo

    result = run_demo(root, DemoConfig(frames=12, matching=MatchingConfig(matcher="sift", ransac_method="paper"),
                                       pairs=PairSelectionConfig(positive_radius_m=POS, negative_radius_m=NEG)))
    return [{"method": r.method, **{k: _finite(float(v)) for k, v in r.scores.as_dict().items()}}
            for r in result.evaluation.results[TEST_LIST]]


def scenario(root: Path) -> dict:
    """Run the whole scenario under ``root`` and return what is compared."""
    from vpr_mcap.learn.train import train

    d = drives(root)
    cross = root / "a.vpr.mcap"
    annotate(d["a"], cross, d["b"], config=config(root / "cache"))
    same = root / "a-self.vpr.mcap"
    annotate(d["a"], same, None, config=config(root / "cache", min_gap_s=1.0))
    model = train(export_table([cross]), ("n_matches", "sum_euler_deg", "norm_t_m"), "sift+icp")
    model.save(root / "model.json")
    scored = root / "a-scored.vpr.mcap"
    annotate(d["a"], scored, d["b"], model_path=root / "model.json", config=config(root / "cache"))
    return {"cross": annotated(cross), "same_drive": annotated(same),
            "scored": [p["features"]["score"] for p in per_pair(scored)],
            "scored_decisions": [p["features"].get("decision") for p in per_pair(scored)],
            "demo": demo_table(root / "demo")}
