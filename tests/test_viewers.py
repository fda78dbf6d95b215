"""What viewers read: a converted and an annotated drive through Rerun's own MCAP importer (issue 8, section 2).

Rerun (like Foxglove's 3D panel) holds translations in float32. Posed in UTM ``world`` (northing 5.7e6 m,
float32 steps 0.5 m) the vehicle path lost its centimetre steps (731 distinct ``/tf`` x values became 234)
and ``rerun rrd verify`` failed on null point-cloud translations and fix colours. These tests run the real
importer (``rerun mcap convert``), its verifier, and read the recording back with the Rerun SDK.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig, annotate
from vpr_mcap.io.codecs import transform_from_msg
from vpr_mcap.io.plugins import ConvertConfig, convert
from vpr_mcap.io.reader import iter_messages
from vpr_mcap.matching import MatchingConfig
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

rerun_chunk = pytest.importorskip("rerun.chunk", reason="rerun-sdk (the [rerun] extra) is not installed")
pytest.importorskip("rerun_cli", reason="rerun-sdk (the [rerun] extra) ships no CLI here")


def rerun_cli(*args: str) -> subprocess.CompletedProcess:
    """The rerun CLI of the installed rerun-sdk, run as a module (no PATH lookup)."""
    return subprocess.run([sys.executable, "-m", "rerun_cli", *args], capture_output=True, text=True, timeout=300)


def to_rrd(mcap: Path) -> Path:
    """``rerun mcap convert`` then ``rerun rrd verify``: the verifier must report no error."""
    rrd = mcap.with_suffix(".rrd")
    done = rerun_cli("mcap", "convert", str(mcap), "-o", str(rrd))
    assert done.returncode == 0, done.stderr[-2000:]
    verified = rerun_cli("rrd", "verify", str(rrd))
    assert verified.returncode == 0 and "without error" in verified.stdout + verified.stderr, verified.stderr[-3000:]
    return rrd


def rrd_column(rrd: Path, entity: str, component: str) -> list:
    """``(log_time_ns, first value)`` of one component of one entity, as the Rerun SDK reads the recording."""
    rows = []
    for chunk in rerun_chunk.RrdReader(rrd).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names:
            continue
        times = batch.column("message_log_time").cast("int64").to_pylist()
        rows += [(t, v[0]) for t, v in zip(times, batch.column(component).to_pylist(), strict=True) if v]
    return sorted(rows, key=lambda row: row[0])


@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> dict[str, Path]:
    """A converted drive and an annotated one (SIFT, a few automatic pairs against a second traversal)."""
    root = tmp_path_factory.mktemp("viewers")
    out = {}
    for name, seed in (("a", 1), ("b", 2)):
        folder = write_traversal(root / "src", SynthConfig(frames=4, seed=seed, image_size=(160, 120), margin_m=8.0))
        out[name] = root / f"{name}.mcap"
        convert(folder, out[name], ConvertConfig(workers=1))
    out["annotated"] = root / "a.vpr.mcap"
    config = AnnotateConfig(matching=MatchingConfig(matcher="sift", detector="none"), cache_dir=root / "cache",
                            pairs=PairSelectionConfig(positive_radius_m=3.0, negative_radius_m=5.0))
    annotate(out["a"], out["annotated"], out["b"], config=config)
    return out


@pytest.mark.parametrize("name", ["a", "annotated"])
@pytest.mark.slow
def test_rerun_imports_and_verifies_the_drive_with_centimetre_vehicle_steps(drives, name):
    mcap = drives[name]
    rrd = to_rrd(mcap)
    tf = [(t, m) for _, t, m in iter_messages(mcap, ["/tf"])]
    exact = np.array([[m.translation.x, m.translation.y, m.translation.z] for _, m in tf])
    got = rrd_column(rrd, "/tf", "Transform3D:translation")
    assert [t for t, _ in got] == [t for t, _ in tf]
    path = np.array([v for _, v in got], dtype=np.float64)
    # float32 holds map coordinates (metres from the first fix) to micrometres: every step survives
    assert np.abs(path - exact).max() < 1e-4
    assert len(np.unique(path[:, 0])) == len(np.unique(exact[:, 0])) == len(tf)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert 0.05 < np.median(steps) < 0.5 and steps.min() > 0  # 8 m/s at 50 Hz: 16 cm, none lost
    # the UTM offset is the static world -> map transform, whole metres: exact in float32 too
    static = {m.child_frame_id: m for _, _, m in iter_messages(mcap, ["/tf_static"])}
    offset = transform_from_msg(static["map"])[:3, 3]
    assert static["map"].parent_frame_id == "world" and offset[0] > 5e6
    children = [v for _, v in rrd_column(rrd, "/tf_static", "Transform3D:child_frame")]
    translations = [v for _, v in rrd_column(rrd, "/tf_static", "Transform3D:translation")]
    np.testing.assert_array_equal(translations[children.index("map")], offset)
