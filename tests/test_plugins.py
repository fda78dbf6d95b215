"""One plugin registry: the project's own plugins, and a third-party distribution found without code changes."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

from vpr_mcap import registry
from vpr_mcap.cli import main
from vpr_mcap.matching import get_method

TOY = '''
"""A third party's plugins: an extractor of corner patches and a processor counting frames."""
from dataclasses import dataclass

import cv2
import numpy as np

from vpr_mcap.matching.base import Features, options_key, to_gray_uint8
from vpr_mcap.messages import ImageAnnotations, TextAnnotation
from vpr_mcap.processors.base import Emitted, Processor


@dataclass
class PatchConfig:
    max_keypoints: int = 300
    patch: int = 8


class PatchExtractor:
    """Shi-Tomasi corners, the raw gray patch around each as a binary descriptor."""

    name = "toy-patches"
    Config = PatchConfig

    def __init__(self, **options):
        self.config = PatchConfig(**options)

    def config_key(self):
        return options_key(self.name, "1", {"max_keypoints": self.config.max_keypoints, "patch": self.config.patch})

    def extract(self, image_rgb):
        gray = to_gray_uint8(image_rgb)
        r = self.config.patch // 2
        pts = cv2.goodFeaturesToTrack(gray, self.config.max_keypoints, 0.01, 5)
        pts = np.zeros((0, 2), np.float32) if pts is None else pts.reshape(-1, 2)
        h, w = gray.shape
        pts = pts[(pts[:, 0] >= r) & (pts[:, 1] >= r) & (pts[:, 0] < w - r) & (pts[:, 1] < h - r)]
        desc = np.array([gray[int(y) - r:int(y) + r, int(x) - r:int(x) + r].ravel() for x, y in pts], np.uint8)
        return Features(pts, desc.reshape(len(pts), -1), np.ones(len(pts)), (w, h))


class KeypointCount(Processor):
    """After annotate's frames processor: how many keypoints each query frame has, as a text over the image."""

    name = "toy-keypoints"
    topics = ("@prepared",)
    produces = ("/toy/keypoints",)

    def __init__(self, prefix="keypoints"):
        self.prefix = prefix

    def process(self, topic, log_time_ns, frame):
        text = TextAnnotation(text=f"{self.prefix} {len(frame.result.features)}")
        text.timestamp.FromNanoseconds(frame.timestamp_ns)
        return [Emitted("/toy/keypoints", frame.timestamp_ns, ImageAnnotations(texts=[text]))]
'''


@pytest.fixture
def third_party(tmp_path, monkeypatch):
    """A throwaway distribution 'toy-vpr-plugins' (module + dist-info with entry points) on the path."""
    site = tmp_path / "site"
    (site / "toy_vpr_plugins").mkdir(parents=True)
    (site / "toy_vpr_plugins" / "__init__.py").write_text(textwrap.dedent(TOY))
    info = site / "toy_vpr_plugins-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-vpr-plugins\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[vpr_mcap.extractors]\ntoy-patches = toy_vpr_plugins:PatchExtractor\n\n"
                                           "[vpr_mcap.processors]\ntoy-keypoints = toy_vpr_plugins:KeypointCount\n")
    monkeypatch.syspath_prepend(str(site))
    return site


def test_every_kind_has_the_projects_own_plugins():
    assert set(registry.names("extractor")) >= {"sift", "orb", "superpoint", "aliked", "disk"}
    assert set(registry.names("matcher")) >= {"nn-ratio", "nn-mutual", "superglue", "lightglue"}
    assert set(registry.names("detector")) >= {"none", "yolo"}
    assert "robotcar" in registry.names("converter") and "submap" in registry.names("processor")
    assert registry.plugins("extractor")["sift"].distribution == "vpr-mcap"
    with pytest.raises(ValueError, match="unknown matcher 'surf'; installed: "):
        registry.load("matcher", "surf")
    with pytest.raises(ValueError, match="unknown option bogus for extractor 'sift' \\(options: max_keypoints"):
        registry.build("extractor", "sift", {"bogus": 1})
    with pytest.raises(ValueError, match="unknown plugin kind"):
        registry.names("widget")


def test_a_third_party_extractor_is_found_listed_and_combined_by_configuration(third_party, capsys):
    assert registry.plugins("extractor")["toy-patches"].distribution == "toy-vpr-plugins"
    capsys.readouterr()
    assert main(["plugins", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    toy = next(p for p in listed["plugins"] if p["name"] == "toy-patches")
    assert toy["kind"] == "extractor" and toy["options"] == "max_keypoints, patch"
    method = get_method("nn-mutual", extractor="toy-patches", extractor_options={"patch": 6})
    assert method.name == "toy-patches-nn-mutual" and method.extractor.config.patch == 6
    rng = np.random.default_rng(0)
    image = np.kron(rng.integers(0, 255, (30, 40, 1), dtype=np.uint8), np.ones((8, 8, 3), np.uint8))
    a, b = method.extract(image), method.extract(np.ascontiguousarray(image[:, 16:]))
    m = method.match(a, b)
    shift = a.keypoints[m.indices[:, 0]] - b.keypoints[m.indices[:, 1]]
    assert len(a) > 50 and len(m) > 30
    assert np.median(shift[:, 0]) == 16 and np.median(shift[:, 1]) == 0  # the crop's known offset


def test_a_third_party_processor_and_extractor_run_through_annotate(third_party, tmp_path):
    """No line of the project changes: the distribution on the path, its names in a configuration file."""
    from annotate_golden import drives

    from vpr_mcap.io.reader import iter_messages
    from vpr_mcap.learn.export import iter_pair_features

    d = drives(tmp_path)
    config = tmp_path / "toy.toml"
    config.write_text(
        'processors = ["submap", "frames", "detections", "matches", "pair-features", "pair-image", "toy-keypoints"]\n'
        '[processor_options.toy-keypoints]\nprefix = "corners"\n'
        '[matching]\nextractor = "toy-patches"\nmatcher = "nn-mutual"\ndetector = "none"\n'
        '[matching.extractor_options]\nmax_keypoints = 200\n'
        '[pairs]\npositive_radius_m = 3.0\nnegative_radius_m = 10.0\nmax_pairs = 12\n')
    out = tmp_path / "toy.vpr.mcap"
    assert main(["annotate", str(d["a"]), "--reference", str(d["b"]), "-o", str(out), "--cache-dir",
                 str(tmp_path / "cache"), "--config", str(config), "-q"]) == 0
    pairs = list(iter_pair_features(out))
    assert {p.method for p in pairs} == {"toy-patches-nn-mutual"} and len(pairs) == 12
    keypoints = {p.query_timestamp: p.n_keypoints_query for p in pairs}
    counted = {t: ann.texts[0].text for _, t, ann in iter_messages(out, ["/toy/keypoints"])}
    assert counted == {t: f"corners {n}" for t, n in keypoints.items()}  # one per query frame, its own count
    assert all(0 < n <= 200 for n in keypoints.values())
    assert max(p.n_matches_ransac for p in pairs) > 10  # the patches really match


def test_a_plugin_without_options_refuses_one_by_name():
    for kind, name in (("detector", "none"), ("matcher", "nn-mutual")):
        assert registry.options_of(registry.load(kind, name)) == {}
        assert registry.build(kind, name).config == registry.NoOptions()
        with pytest.raises(ValueError, match=rf"^unknown option bogus for {kind} '{name}' \(it takes none\)$"):
            registry.build(kind, name, {"bogus": 1})
