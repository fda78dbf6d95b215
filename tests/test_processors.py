"""The processor runner: one read, a chain checked for what it reads, output in log-time order; processors alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from annotate_golden import street
from vpr_mcap.annotate.frames import FramePass, open_drive
from vpr_mcap.annotate.processors import DetectionsProcessor, FramesProcessor
from vpr_mcap.contract import TOPIC_DETECTIONS, TOPIC_IMAGE, TOPIC_SUBMAP
from vpr_mcap.io.index import topic_log_times
from vpr_mcap.io.reader import iter_messages, iter_raw_messages, open_reader
from vpr_mcap.io.sync import SyncConfig
from vpr_mcap.matching import Detections, FrameCache, FrameMatchingStage, MatchingConfig, get_method
from vpr_mcap.messages import TextAnnotation
from vpr_mcap.processors.base import FRAMES, Emitted, Processor
from vpr_mcap.processors.runner import check_chain, run_processors
from vpr_mcap.processors.submap import SubmapProcessor


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    return street(tmp_path_factory).drives["a"]


class LateEcho(Processor):
    """Holds every image back for ``hold`` later images, then emits a text at the image's own time."""

    name = "late-echo"
    topics = (TOPIC_IMAGE,)
    produces = ("/echo",)

    def __init__(self, hold: int = 3, honest: bool = True) -> None:
        self.hold, self.honest, self.held = hold, honest, []

    def process(self, topic, log_time_ns, message):
        self.held.append(log_time_ns)
        return self._release(len(self.held) > self.hold)

    def flush(self):
        return self._release(True, everything=True)

    def pending_since(self):
        return self.held[0] if self.held and self.honest else None

    def _release(self, ready, everything=False):
        out = []
        while self.held and (ready or everything):
            t = self.held.pop(0)
            out.append(Emitted("/echo", t, TextAnnotation(text=str(t))))
            ready = False
        return out


@pytest.mark.slow
def test_output_in_log_time_order_even_when_a_processor_emits_into_the_past(drive, tmp_path):
    out = tmp_path / "echo.mcap"
    report = run_processors(drive, out, [LateEcho(hold=3)])
    images = topic_log_times(drive, TOPIC_IMAGE)
    assert report.emitted == {"/echo": len(images)}
    with open_reader(out) as reader:
        stored = [(m.log_time, ch.topic) for _, ch, m in reader.iter_messages(log_time_order=False)]
        chunks = sorted((c.message_start_time, c.message_end_time) for c in reader.get_summary().chunk_indexes)
    assert [t for t, _ in stored] == sorted(t for t, _ in stored)  # written in log-time order
    assert all(end <= start for (_, end), (start, _) in zip(chunks, chunks[1:], strict=False))
    assert [t for t, topic in stored if topic == "/echo"] == images.tolist()
    n_in = sum(1 for _ in iter_raw_messages(drive))
    assert len(stored) == n_in + len(images)


def test_a_processor_that_hides_what_it_holds_is_caught(drive, tmp_path):
    with pytest.raises(RuntimeError, match="processor 'late-echo' emitted /echo at .* pending_since was wrong"):
        run_processors(drive, tmp_path / "bad.mcap", [LateEcho(hold=3, honest=False)])
    assert not (tmp_path / "bad.mcap").exists()


def test_a_chain_must_make_what_a_processor_reads_before_it():
    with pytest.raises(ValueError, match="processor 'detections' reads @prepared, which nothing before it makes"):
        check_chain([DetectionsProcessor()])
    with pytest.raises(ValueError, match="processor 'frames' reads @frames, which nothing before it makes"):
        check_chain([FramesProcessor(None, None, ()), SubmapProcessor()])
    check_chain([SubmapProcessor(), FramesProcessor(None, None, ()), DetectionsProcessor()])


class CornerBox:
    """A detector finding one known box: the top-left quarter of the image it is given."""

    name = "corner-box"

    def config_key(self) -> str:
        return "corner-box"

    def detect(self, image):
        h, w = image.shape[:2]
        return Detections(np.array([[0, 0, w / 4, h / 4]]), [2], [0.5])


def test_submap_frames_and_detections_processors_alone_put_boxes_on_a_drive(drive, tmp_path):
    """No annotate: three processors over one read of a drive, boxes drawn in the stored image's pixels."""
    stage = FrameMatchingStage(MatchingConfig(max_side=160), FrameCache(None), method=get_method("sift"),
                               detector=CornerBox())
    images = topic_log_times(drive, TOPIC_IMAGE)
    chain = [SubmapProcessor(SyncConfig(), every=2),
             FramesProcessor(FramePass(stage), open_drive(drive), images[::3]),
             DetectionsProcessor()]
    out = tmp_path / "boxes.mcap"
    report = run_processors(drive, out, chain)
    assert report.emitted == {TOPIC_SUBMAP: (len(images) + 1) // 2, TOPIC_DETECTIONS: len(images[::3])}
    width, height = 320, 240
    prepared_h = height - round(160 * height / 960)  # the bonnet crop, before the resize
    for _, t, ann in iter_messages(out, [TOPIC_DETECTIONS]):
        assert t in images[::3]
        (box,) = ann.points
        xy = np.array([(p.x, p.y) for p in box.points])
        # the detector saw 160 x 107 px; its box is the quarter of that, mapped back to 320 x 200
        np.testing.assert_allclose(xy.max(axis=0), [width / 4, prepared_h / 4], atol=1.0)
        assert ann.texts[0].text == "car 0.50"


def test_frames_that_never_come_are_skipped_naming_the_drive_or_with_strict_an_error(drive, tmp_path):
    from vpr_mcap.errors import InputError
    from vpr_mcap.io.problems import MessageProblems

    stage = FrameMatchingStage(MatchingConfig(matcher="sift", detector="none"), FrameCache(None))
    problems = MessageProblems()
    chain = [SubmapProcessor(SyncConfig()),
             FramesProcessor(FramePass(stage), open_drive(drive), [123], problems=problems)]
    run_processors(drive, None, chain, copy_input=False)
    assert chain[1].skipped == {123} and problems.skipped == {(str(drive), "/stereo/centre/image"): 1}
    assert "never got a pose" in problems.first[(str(drive), "/stereo/centre/image")]
    assert FRAMES in chain[0].produces
    strict = [SubmapProcessor(SyncConfig()),
              FramesProcessor(FramePass(stage), open_drive(drive), [123], problems=MessageProblems(strict=True))]
    with pytest.raises(InputError, match=r"a\.mcap: /stereo/centre/image at 123 ns: never got a pose"):
        run_processors(drive, None, strict, copy_input=False)
