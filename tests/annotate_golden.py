"""A fixed annotate scenario and what its outputs contain, to compare a refactored annotate with the output
of the code it replaced (``tests/data/annotate_golden.json``, written from main at e723230, before annotate
became a streaming pass of processors; its pair features equal those of be6b7a3, the submaps moved in the
last float32 digit with a more exact so3_log).

The scenario: two synthetic day traversals of one street (seeds 1 and 3, 0.5 m apart), SIFT, no detector;
annotated drive against drive, the drive against itself (revisits), and once more scored by an SVM trained on
the first run's export; plus a small demo (SIFT) whose held-out table is kept. Only what the refactor must
not change is recorded: every pair's features, the Parquet rows, the detections and submap of every query
frame, every pair's match points by fate, a coarse picture of every pair image, and the demo table.

Values are recorded as values, not as digests of their bits, and compared by :func:`assert_same`: counts,
labels, names and decisions exactly, floats to a relative :data:`RTOL` (what another CPU's kernels move them
by is far less, what a changed result moves them by far more: see there), pixel coordinates to :data:`PIXEL_ATOL`.

Regenerate only for a deliberate change of the results (say why in the commit), from the code whose output
is the reference::

    VPR_MCAP_WRITE_GOLDEN=1 .venv/bin/python -m pytest -q tests/test_annotate_golden.py

(for another tree, e.g. ``git archive main | tar -x -C /tmp/main``: copy this file and the test there and run
the same from that folder with ``PYTHONPATH=/tmp/main``).
"""

from __future__ import annotations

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

# How far a float of the recorded outputs may move, and why. Every float here is float64 arithmetic on the same
# inputs (SIFT keypoints, the submap's float32 points) in an order that another CPU's kernels may change: numpy's
# AVX-512 loops sum in 16 lanes where AVX2 sums in 8, OpenBLAS and MKL block a product by the register width.
# Each such reordering moves a result by a few units in the last place (2.2e-16 relative) times the conditioning
# of what follows: the 3x3 SVD of matched ICP (a well-spread point set: singular values within a factor 10^3),
# Euler angles of a near-identity rotation, the SVM's dot products. Measured under the AVX2 emulation
# (tests/cpu_emulation.py) against this AVX-512 machine: at most 6.3e-15 relative (sum_euler_deg 1.215882189894028
# against 1.2158821898940204). RTOL leaves five orders of magnitude above that; a changed result (one match more
# or less, another ICP, another submap) moves these values by 1e-4 relative or more (tests/test_annotate_golden.py
# checks that a value moved by 10 RTOL fails).
RTOL = 1e-9
ATOL = 1e-12  # for values that are 0 in one run (a translation component): 1e-12 m, rad or deg
# SIFT keypoints are float32 pixel coordinates from OpenCV's own code (the same on every x86-64 CPU measured);
# recorded to 1e-4 px, compared to 2e-3 px: a float32 ulp at 640 px is 6e-5 px, a different keypoint is >= 0.5 px.
PIXEL_DIGITS, PIXEL_ATOL = 4, 2e-3


def assert_same(got, want, where: str = "", rtol: float = RTOL, atol: float = ATOL) -> None:
    """``got`` equals ``want`` (JSON values): strings, ints, bools and None exactly, floats to ``rtol``/``atol``,
    lists of numbers as arrays (numpy.testing.assert_allclose), dicts key by key (the keys of ``want``: a field
    added since is not compared). The AssertionError names the place (``where``)."""
    if isinstance(want, dict):
        assert isinstance(got, dict), f"{where}: {got!r} is no dict"
        for key, value in want.items():
            assert key in got, f"{where}: no {key!r}"
            assert_same(got[key], value, f"{where}.{key}", rtol, atol)
    elif isinstance(want, list) and want and all(_is_float(v) for v in want):
        assert isinstance(got, list) and len(got) == len(want), f"{where}: {len(got)} values, recorded {len(want)}"
        np.testing.assert_allclose(np.asarray(got, dtype=float), np.asarray(want, dtype=float), rtol=rtol, atol=atol,
                                   err_msg=where)
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), f"{where}: {got!r} != {want!r}"
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            assert_same(g, w, f"{where}[{i}]", rtol, atol)
    elif isinstance(want, float) and not isinstance(got, bool) and isinstance(got, (int, float)):
        assert math.isclose(got, want, rel_tol=rtol, abs_tol=atol), f"{where}: {got!r} != {want!r} (rtol {rtol:g})"
    else:  # str (NaN is 'NaN' or 'nan'), int, bool, None: exact
        assert type(got) is type(want) and got == want, f"{where}: {got!r} != {want!r}"


def _is_float(value) -> bool:
    return isinstance(value, float) or (isinstance(value, int) and not isinstance(value, bool))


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


def as_values(message) -> dict:
    """A message as JSON values (int64 as strings, NaN as 'NaN': protobuf's JSON mapping)."""
    return MessageToDict(message, preserving_proto_field_name=True)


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


def match_points(points) -> list[list[float]]:
    """A points annotation's (x, y) pixels, to :data:`PIXEL_DIGITS` decimals."""
    return [[round(p.x, PIXEL_DIGITS), round(p.y, PIXEL_DIGITS)] for p in points.points]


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
            fates = [fate for fate, c in counts.items() if c]  # the non-empty fates, in the legend's order
            out.append({
                "features": as_values(feats[i]),
                "match_points": {fate: match_points(p) for fate, p in zip(fates, ann.points[start:], strict=False)},
                "legend": counts,
                "pair_image": coarse_picture(picture[row * height:(row + 1) * height]),
            })
            start += len(fates)
            i += 1
    assert i == len(feats)
    return out


def submap_summary(cloud) -> str:
    """Point count, frame and mean x, y, z (mm) of a submap: a wrong window or frame changes it, the last
    float32 digit of a point (e.g. a more exact pose interpolation) does not."""
    points, _ = array_from_pointcloud(cloud)
    mean = points[:, :3].astype(np.float64).mean(axis=0) if len(points) else np.zeros(3)
    return f"{len(points)} {cloud.frame_id} " + " ".join(f"{v:.3f}" for v in mean)


def per_query_frame(path: Path) -> dict[str, dict]:
    """Detections (as values) and submap summary of every query frame, by log time."""
    out: dict[str, dict] = {}
    for topic, t, msg in iter_messages(path, ["/vpr/detections", "/vpr/submap"]):
        out.setdefault(str(t), {})[topic] = submap_summary(msg) if topic == "/vpr/submap" else as_values(msg)
    return out


def parquet_columns(path: Path) -> dict:
    """Every column of the export (rows in order; NaN as 'nan'), without the file path."""
    table = export_table([path])
    return {name: [_finite(v) for v in table.column(name).to_pylist()]
            for name in table.column_names if name != "source"} | {"rows": str(table.num_rows)}


def annotated(path: Path) -> dict:
    return {"pairs": per_pair(path), "frames": per_query_frame(path), "parquet": parquet_columns(path)}


def demo_table(root: Path) -> list[dict]:
    """The small demo's held-out table (SIFT: fast and the same on every machine with this OpenCV)."""
    from vpr_mcap.demo import TEST_LIST, DemoConfig, run_demo

    result = run_demo(root, DemoConfig(frames=12, matching=MatchingConfig(matcher="sift", ransac_method="paper"),
                                       pairs=PairSelectionConfig(positive_radius_m=POS, negative_radius_m=NEG),
                                       loop_frames=0))  # the loop trains no model: the held-out table is the same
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
