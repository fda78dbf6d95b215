"""Two tiny synthetic drives of one street, converted, annotated and exported once per test session.

Shared by the CLI and fuzz tests so that the clean runs they compare against cost one build.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

from vpr_mcap.cli import main
from vpr_mcap.io.reader import iter_raw_messages
from vpr_mcap_converters.synthetic import SynthConfig, write_traversal

IMAGE_SIZE = (160, 120)


@dataclass(frozen=True)
class TinyDrives:
    root: Path
    src_a: Path  # the synthetic RobotCar folder of drive a
    a: Path  # query drive
    b: Path  # reference drive (other seed, 0.5 m to the side)
    cache: Path  # frame cache warmed by the clean annotate run (later runs of other tests add to it)
    clean_cache: Path  # a copy of ``cache`` as the clean run left it: read it, copy it, never write it
    annotated: Path  # a annotated against b
    parquet: Path  # export of ``annotated`` with --list-name tiny

    def annotate_args(self, query: Path, reference: Path, output: Path, *extra: str) -> list[str]:
        return ["annotate", str(query), "--reference", str(reference), "-o", str(output), "--matcher", "sift",
                "--positive-radius", "3", "--negative-radius", "10", "--cache-dir", str(self.cache), *extra]


_built: dict[str, TinyDrives] = {}


def tiny_drives(tmp_path_factory) -> TinyDrives:
    """Build (once per session) and return the drives and their clean outputs."""
    if "drives" in _built:
        return _built["drives"]
    root = tmp_path_factory.mktemp("tiny_drives")
    folders = [write_traversal(root / "src", SynthConfig(frames=6, seed=seed, lateral_offset=offset, margin_m=10.0,
                                                         image_size=IMAGE_SIZE))
               for seed, offset in ((1, 0.0), (3, 0.5))]
    a, b = root / "a.mcap", root / "b.mcap"
    for folder, drive in zip(folders, (a, b), strict=True):
        assert main(["convert", str(folder), "-o", str(drive), "-q"]) == 0
    drives = TinyDrives(root, folders[0], a, b, root / "cache", root / "clean-cache", root / "a.vpr.mcap",
                        root / "a.parquet")
    assert main(drives.annotate_args(a, b, drives.annotated, "-q")) == 0
    shutil.copytree(drives.cache, drives.clean_cache)
    assert main(["export", str(drives.annotated), "-o", str(drives.parquet), "--list-name", "tiny", "-q"]) == 0
    _built["drives"] = drives
    return drives


def messages(path: Path) -> list[tuple[str, int, bytes]]:
    """Every message of an MCAP file as (topic, log time, bytes), in file order."""
    return [(r.topic, r.log_time_ns, r.data) for r in iter_raw_messages(path)]


@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> TinyDrives:
    """The session's tiny drives as a fixture (``from tests.tiny_drives import drives``)."""
    return tiny_drives(tmp_path_factory)


@pytest.fixture(scope="module")
def model(drives, tmp_path_factory) -> Path:
    """A linear SVM (sift+icp) trained on the clean export, as a fixture."""
    out = tmp_path_factory.mktemp("model") / "m.json"
    assert main(["train", str(drives.parquet), "-o", str(out), "--method", "sift+icp", "-q"]) == 0
    return out
