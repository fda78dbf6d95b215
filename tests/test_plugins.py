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


def reference_sizes(pairs):
    """(reference time, bytes of its stored image or None) of each pair of a batch of @pairs."""
    return [(p.pair.reference_timestamp, None if p.reference.stored is None else len(p.reference.stored.data))
            for p in pairs.pairs]


class UndeclaredReferenceImages(Processor):
    """After annotate's matches processor: the stored image of each pair's reference frame, written as before
    needs_image and report_step existed (their defaults apply)."""

    name = "toy-reference-images-undeclared"
    topics = ("@pairs",)
    produces = ("@toy-sizes",)

    def process(self, topic, log_time_ns, pairs):
        return [Emitted("@toy-sizes", log_time_ns, reference_sizes(pairs))]


class ReferenceImages(UndeclaredReferenceImages):
    """The same, declaring that it needs the images; its work (one second a batch, so the test can count it)
    goes to the report's "drawing" step."""

    name = "toy-reference-images"
    needs_image = True
    report_step = "drawing"

    def __init__(self):
        self.seconds = 0.0

    def process(self, topic, log_time_ns, pairs):
        self.seconds += 1.0
        return super().process(topic, log_time_ns, pairs)


class SizesText(Processor):
    """Reads what another plugin makes on an internal topic; writes it as a text on /toy/reference_sizes."""

    name = "toy-sizes-text"
    topics = ("@toy-sizes",)
    produces = ("/toy/reference_sizes",)

    def process(self, topic, log_time_ns, sizes):
        text = TextAnnotation(text=" ".join(f"{t}:{n}" for t, n in sizes))
        text.timestamp.FromNanoseconds(log_time_ns)
        return [Emitted("/toy/reference_sizes", log_time_ns, ImageAnnotations(texts=[text]))]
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
                                           "[vpr_mcap.processors]\ntoy-keypoints = toy_vpr_plugins:KeypointCount\n"
                                           "toy-reference-images = toy_vpr_plugins:ReferenceImages\n"
                                           "toy-reference-images-undeclared = "
                                           "toy_vpr_plugins:UndeclaredReferenceImages\n"
                                           "toy-sizes-text = toy_vpr_plugins:SizesText\n")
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


@pytest.mark.slow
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


@pytest.mark.slow  # 8 s: two annotate runs of the golden scenario
def test_a_third_party_processor_is_wired_by_what_it_declares(third_party, tmp_path):
    """``needs_image``: the pairs it reads carry their reference frame's stored image (a disk cache keeps it only
    then, pair-image being out of the chain); ``produces``: another plugin reads its internal topic and what that
    one produces is a channel of the output; ``report_step``: its seconds are a step of the report. The same
    class without the declarations gets the defaults: no images, no step."""
    import dataclasses

    from annotate_golden import config, drives
    from vpr_mcap.annotate import annotate
    from vpr_mcap.contract import TOPIC_IMAGE
    from vpr_mcap.io.reader import iter_messages, topic_message_counts

    d = drives(tmp_path)
    stored = {t: len(image.data) for _, t, image in iter_messages(d["b"], [TOPIC_IMAGE])}

    def run(stage):
        out = tmp_path / f"{stage}.vpr.mcap"
        cfg = dataclasses.replace(config(tmp_path / "cache", max_pairs=12),
                                  processors=["submap", "frames", "matches", stage, "toy-sizes-text"])
        report = annotate(d["a"], out, d["b"], config=cfg)
        texts = [ann.texts[0].text for _, _, ann in iter_messages(out, ["/toy/reference_sizes"])]
        return report, out, texts, [(int(t), n) for text in texts for t, n in (p.split(":") for p in text.split())]

    report, out, texts, sizes = run("toy-reference-images")
    assert len(sizes) == report.n_pairs == 12
    assert sizes == [(t, str(stored[t])) for t, _ in sizes]  # each reference frame's own image, as stored
    counts = topic_message_counts(out)
    assert (counts["/toy/reference_sizes"] == len(texts) and counts["/vpr/matches"] > 0
            and "/vpr/pair_image" not in counts)
    assert report.seconds["drawing"] == len(texts) > 0  # one second per batch of pairs it was given

    report, _, texts, sizes = run("toy-reference-images-undeclared")
    assert len(sizes) == report.n_pairs == 12 and {n for _, n in sizes} == {"None"}  # no image kept for it
    assert "drawing" not in report.seconds and report.seconds["pairs"] > 0


def test_annotates_processors_refuse_a_context_that_is_not_annotates(tmp_path):
    """A processor that needs annotate's context says so when built from a plain stream's, naming itself."""
    from vpr_mcap.annotate.processors import FramesProcessor, MatchesProcessor, PairFeaturesProcessor
    from vpr_mcap.io.sync import SyncConfig
    from vpr_mcap.processors.base import StreamContext
    from vpr_mcap.processors.submap import SubmapProcessor

    plain = StreamContext(tmp_path / "drive.mcap", SyncConfig(smoothing="none"))
    for cls in (FramesProcessor, MatchesProcessor, PairFeaturesProcessor):
        with pytest.raises(TypeError, match=f"processor '{cls.name}' runs in annotate's chain: it needs an "
                                            "AnnotateContext .*got StreamContext"):
            cls.create(plain)
    assert SubmapProcessor.create(None, every=0).every == 0  # a stream's processor needs none


def test_a_plugin_without_options_refuses_one_by_name():
    for kind, name in (("detector", "none"), ("matcher", "nn-mutual")):
        assert registry.options_of(registry.load(kind, name)) == {}
        assert registry.build(kind, name).config == registry.NoOptions()
        with pytest.raises(ValueError, match=rf"^unknown option bogus for {kind} '{name}' \(it takes none\)$"):
            registry.build(kind, name, {"bogus": 1})
