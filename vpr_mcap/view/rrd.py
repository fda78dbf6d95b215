"""``vpr-mcap view``: a drive (annotated or not) as a Rerun recording (``.rrd``), in one streaming pass.

Rerun's own MCAP importer turns ``foxglove.ImageAnnotations`` and ``vpr.PairFeatures`` into raw structs;
here each message becomes the archetype that draws it (:mod:`vpr_mcap.view.archetypes`), on the
``log_time`` timeline (the MCAP log time, as Rerun's importer names it). The drive is any log the source layer
reads (a vpr-mcap file, a ROS 2 or ROS 1 bag, a Foxglove log); its sensor messages are drawn from their records:

- every camera topic at its topic path (EncodedImage as stored; a raw ROS image as RGB pixels), with a Pinhole
  from the calibration of the same ``frame_id``;
- the annotate image's overlays below it: match points by fate (Points2D, class ids = fates), line
  annotations (LineStrips2D), detection boxes (Boxes2D), texts (labels);
- every point cloud (the ``/vpr/submap`` in the camera frame, the raw scans) as Points3D in its
  ``frame_id``; ``/tf`` and the latched transform topics as named-frame Transform3Ds, hence the camera's pose;
- ``vpr.PairFeatures`` fields as time series, and a scored pair's decision as a line of a TextLog
  (``/vpr/pair_features/decisions``, its level the decision); satellite fixes on the map;
- a blueprint (:mod:`vpr_mcap.view.layout`): the query image large, the pair image beside it, the 3-D view
  of the submap around the camera and one plot of the pair features, instead of Rerun's automatic grid.

A message that cannot be shown (a point cloud that does not read, a calibration that describes no camera,
a non-finite transform, bytes that do not parse) is skipped through :mod:`vpr_mcap.io.problems` and counted
in the recording's ``vpr_mcap_problems`` property. The file is written beside the target and renamed when
complete; the Rerun SDK saves into a pipe that this process copies into it, so a full disk is an error
naming the output like any other writer's.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from vpr_mcap.config import check, parse_json, setting
from vpr_mcap.contract import METADATA_ANNOTATE, TOPIC_DETECTIONS, TOPIC_MATCHES, TOPIC_SUBMAP, TOPIC_TF_STATIC
from vpr_mcap.errors import UnusableMessage
from vpr_mcap.io.atomic import atomic_output
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.sources.records import Calibration, Cloud, Fix, Image, Transforms
from vpr_mcap.io.sources.roles import OLD_SYNC_TOPICS, Role
from vpr_mcap.io.sources.source import LogSource, open_source
from vpr_mcap.messages import PointsAnnotation
from vpr_mcap.text import count
from vpr_mcap.timing import Timer
from vpr_mcap.view import archetypes as arch
from vpr_mcap.view.layout import Arrangement, how_to_open, rerun_blueprint

TIMELINE = "log_time"
DECISIONS_ENTITY = "decisions"  # under a pair-features topic: one TextLog line per scored pair
PROBLEMS_PROPERTY = "vpr_mcap_problems"  # recording property: what io.problems counted
# progress(messages read so far)
Progress = Callable[[int], None]


@dataclass
class ViewConfig:
    """What goes into the recording."""

    image_topic: str | None = setting(None, non_empty=True)  # camera under the /vpr overlays; None: the annotate run's
    static_topics: tuple[str, ...] = (TOPIC_TF_STATIC,)  # logged as static (valid at every time)
    skip_topics: tuple[str, ...] = ()  # e.g. ("/lms_rear/points",) to keep the file small
    application_id: str = setting("vpr-mcap", non_empty=True)

    def __post_init__(self) -> None:
        check(self)


@dataclass
class ViewReport:
    """What was written: rows per entity, topics left out (schema with no archetype), wall time."""

    output: Path
    entities: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)  # topic -> schema
    messages: int = 0
    seconds: float = 0.0
    problems: MessageProblems = field(default_factory=MessageProblems)
    arrangement: Arrangement = field(default_factory=Arrangement)  # the panels' topics (the Foxglove layout's too)

    def summary(self) -> str:
        return (f"wrote {self.output}: {count(self.messages, 'message')} as {count(sum(self.entities.values()), 'row')}"
                f" on {count(len(self.entities), 'entity', 'entities')} in {self.seconds:.1f} s; "
                f"{self.problems.summary()}; open it with: {how_to_open(self.output)}")


def recorded_roles(source: LogSource) -> dict[str, str]:
    """The topic of each role the annotate run recorded (files annotated before the roles: their ``sync.*_topic``
    keys; none: {})."""
    record = source.metadata().get(METADATA_ANNOTATE, {})
    try:  # the whole configuration under "config"; files annotated before it kept "sync" apart
        roles = parse_json(record.get("roles", "{}"))
        sync = (parse_json(record["config"]).get("sync", {}) if "config" in record
                else parse_json(record.get("sync", "{}")))
        before = {role: sync.get(key) for key, role in OLD_SYNC_TOPICS.items() if role}
        return {k: str(v) for k, v in {**before, **roles}.items() if v}
    except (ValueError, AttributeError):  # bad JSON (or nested too deeply), not a table
        return {}


def arrangement_of(source: LogSource, config: ViewConfig) -> Arrangement:
    """The panels' topics for this log: the camera the overlays belong to (the option, the annotate run's
    camera, else the one the roles find, else vpr-mcap's), its calibration and LiDAR likewise, and the frame of
    ``/vpr/submap`` (its first message's) for the 3-D view to follow."""
    recorded, default = recorded_roles(source), Arrangement()

    def topic(role: Role, fallback: str) -> str:
        return recorded.get(role.value) or source.roles.topic(role) or fallback

    camera_frame = default.camera_frame
    for raw in source.raw_messages([TOPIC_SUBMAP]):
        cloud = source.decode(raw, MessageProblems())  # a bad one is the stream's to report
        if isinstance(cloud, Cloud) and cloud.frame_id:
            camera_frame = cloud.frame_id
        break
    return Arrangement(image_topic=config.image_topic or topic(Role.IMAGE, default.image_topic),
                       calibration_topic=topic(Role.CAMERA_INFO, default.calibration_topic),
                       camera_frame=camera_frame, lidar_topic=topic(Role.LIDAR, default.lidar_topic))


class _RecordingWriter:
    """Turns decoded messages into archetypes on entities; remembers what each entity last got. A drive's sensor
    messages arrive as records (any dialect), the ``/vpr/*`` overlays and pair features as protobuf messages."""

    def __init__(self, rec: rr.RecordingStream, image_entity: str, config: ViewConfig,
                 problems: MessageProblems | None = None, source: str | Path = "<stream>",
                 static_topics: Collection[str] = ()) -> None:
        self.rec, self.image_entity, self.config = rec, image_entity, config
        self.problems, self.source = problems if problems is not None else MessageProblems(), source
        self.static_topics = {*config.static_topics, *static_topics}
        self.report_entities: dict[str, int] = {}
        self.skipped: dict[str, str] = {}
        self._calibrations: dict[str, Calibration] = {}  # frame_id -> latest calibration
        self._image_entities: dict[str, str] = {}  # frame_id -> image entity
        self._logged_pinholes: dict[str, bytes] = {}  # entity -> _calibration_key of the Pinhole logged there
        self._frames: dict[str, str] = {}  # entity -> CoordinateFrame logged there
        self._records: dict[type, Callable[[str, Any], None]] = {
            Transforms: self._transforms, Calibration: self._calibration, Image: self._image, Cloud: self._cloud,
            Fix: self._fix}
        self._messages: dict[str, Callable[[str, Any], None]] = {
            "foxglove.ImageAnnotations": self._annotations, "vpr.PairFeatures": self._pair_features}
        rec.log(f"{image_entity}/matches", arch.fate_annotation_context(), static=True)

    def _handler(self, topic: str, msg: Any) -> Callable[[str, Any], None] | None:
        """What draws ``msg`` (None: nothing does, or ``topic`` is left out)."""
        if topic in self.config.skip_topics:
            return None
        found = self._records.get(type(msg))
        if found is None and hasattr(type(msg), "DESCRIPTOR"):
            found = self._messages.get(type(msg).DESCRIPTOR.full_name)
        return found

    def write(self, topic: str, log_time_ns: int, msg: Any, schema: str = "") -> None:
        handler = self._handler(topic, msg)
        if handler is None:
            self.skipped[topic] = schema or type(msg).__name__
            return
        self.rec.set_time(TIMELINE, timestamp=np.datetime64(int(log_time_ns), "ns"))
        try:
            handler(topic, msg)
        except UnusableMessage as exc:
            self.problems.skip(self.source, topic, log_time_ns, str(exc))

    def _log(self, entity: str, archetype, static: bool = False) -> None:
        self.rec.log(entity, archetype, static=static)
        self.report_entities[entity] = self.report_entities.get(entity, 0) + 1

    def _in_frame(self, entity: str, frame_id: str) -> None:
        if self._frames.get(entity) != frame_id:
            self._log(entity, rr.CoordinateFrame(frame_id))
            self._frames[entity] = frame_id

    def _transforms(self, topic: str, record: Transforms) -> None:
        drawn = [(edge, arch.transform(edge)) for edge in record.transforms]  # all checked before any is logged
        for edge, archetype in drawn:
            self._log(f"/transforms/{edge.child}", archetype, static=topic in self.static_topics)

    def _calibration(self, topic: str, record: Calibration) -> None:
        arch.pinhole(record)  # one that describes no camera is skipped here, not with the images it would go with
        self._calibrations[record.frame_id] = record
        if record.frame_id in self._image_entities:
            self._pinhole(self._image_entities[record.frame_id], record.frame_id)

    def _pinhole(self, entity: str, frame_id: str) -> None:
        calibration = self._calibrations.get(frame_id)
        if calibration is None:
            return
        blob = _calibration_key(calibration)
        if self._logged_pinholes.get(entity) != blob:
            self._log(entity, arch.pinhole(calibration))
            self._logged_pinholes[entity] = blob

    def _image(self, topic: str, record: Image) -> None:
        archetype = arch.image(record)
        if record.frame_id:
            self._image_entities[record.frame_id] = topic
            self._pinhole(topic, record.frame_id)
        self._log(topic, archetype)

    def _annotations(self, topic: str, msg) -> None:
        base = f"{self.image_entity}/{topic.rstrip('/').rsplit('/', 1)[-1]}"
        if topic == TOPIC_DETECTIONS:
            self._log(base, arch.boxes(msg))
            return
        if topic == TOPIC_MATCHES or any(a.type == PointsAnnotation.POINTS for a in msg.points):
            self._log(base, arch.match_points(msg))
        if any(a.type in arch.LINE_KINDS for a in msg.points):
            self._log(f"{base}/lines", arch.line_strips(msg))
        if msg.texts:
            self._log(f"{base}/text", arch.texts(msg))

    def _cloud(self, topic: str, record: Cloud) -> None:
        self._in_frame(topic, record.frame_id)
        self._log(topic, arch.points3d(record))

    def _fix(self, topic: str, record: Fix) -> None:
        self._log(topic, arch.geo_point(record))

    def _pair_features(self, topic: str, msg) -> None:
        for name, value in arch.pair_feature_values(msg).items():
            self._log(f"{topic}/{name}", rr.Scalars(value))
        if (line := arch.decision_log(msg)) is not None:  # a scored pair: what the verifier decided, in words
            self._log(f"{topic}/{DECISIONS_ENTITY}", line)


def _calibration_key(calibration: Calibration) -> bytes:
    """What a Pinhole shows of a calibration: K, width, height, frame."""
    return (np.array([*np.ravel(calibration.K), calibration.width, calibration.height], dtype=np.float64).tobytes()
            + calibration.frame_id.encode())


@contextlib.contextmanager
def _pipe_into(handle) -> Iterator[Path]:
    """A FIFO for the Rerun SDK to save into, copied into ``handle`` by a thread: a full disk (or any write error)
    is then Python's OSError naming the output, not a Rerun log line and a 'writer thread shut down' error.
    After an error the pipe is drained to its end, so the SDK finishes normally."""
    folder = Path(tempfile.mkdtemp(prefix="vpr-mcap-rrd-"))
    pipe = folder / "recording.rrd"
    os.mkfifo(pipe)
    failed: list[OSError] = []

    def copy() -> None:
        with open(pipe, "rb") as source:
            for block in iter(lambda: source.read(1 << 20), b""):
                if not failed:
                    try:
                        handle.write(block)
                    except OSError as exc:
                        failed.append(exc)

    pump = threading.Thread(target=copy, name="rrd-writer", daemon=True)
    pump.start()
    try:
        yield pipe
    finally:
        if pump.is_alive():  # a copy still waiting for the SDK to open the pipe (an error came first) ends
            with contextlib.suppress(OSError):
                os.close(os.open(pipe, os.O_WRONLY | os.O_NONBLOCK))
        pump.join()
        shutil.rmtree(folder, ignore_errors=True)
    if failed:
        raise failed[0]


def write_rrd(drive: str | Path, output: str | Path, config: ViewConfig | None = None,
              progress: Progress | None = None, problems: MessageProblems | None = None) -> ViewReport:
    """Write ``drive`` (any log the source layer reads, annotated or not) as the Rerun recording ``output``; a
    message that cannot be shown is skipped through ``problems`` (default: with a warning)."""
    cfg = config or ViewConfig()
    source = open_source(drive, strict=False)  # what each topic is; no role has to be unique to draw it
    output = Path(output)
    arrangement = arrangement_of(source, cfg)
    image_entity = arrangement.image_topic
    report = ViewReport(output=output, problems=problems if problems is not None else MessageProblems(),
                        arrangement=arrangement)
    static = [t.name for t in source.topics.values() if t.static]
    with Timer() as timer, atomic_output(output) as (_tmp, handle), _pipe_into(handle) as pipe:
        rec = rr.RecordingStream(cfg.application_id)
        rec.set_log_time_enabled(False)  # the wall clock of this run is no time of the drive
        rec.save(pipe)
        try:
            with rec:
                rec.send_recording_name(source.name)
                rec.send_blueprint(rerun_blueprint(arrangement))  # what the viewer opens on
                writer = _RecordingWriter(rec, image_entity, cfg, report.problems, source.path, static)
                for raw in source.raw_messages():
                    report.messages += 1
                    if progress and report.messages % 256 == 0:
                        progress(report.messages)
                    schema = raw.schema.name if raw.schema else ""
                    # a topic left out, or whose first message nothing draws, is not decoded again
                    if raw.topic in writer.skipped or raw.topic in cfg.skip_topics:
                        writer.skipped.setdefault(raw.topic, schema)
                        continue
                    msg = source.decode(raw, report.problems)
                    if msg is not None:
                        writer.write(raw.topic, raw.log_time_ns, msg, schema)
                # rerun's stub matches **values against drop_untyped_nones:
                rec.send_property(PROBLEMS_PROPERTY, rr.AnyValues(**report.problems.record()))  # pyright: ignore[reportArgumentType]
        finally:
            rec.disconnect()  # the SDK closes the pipe: the copy ends
        report.entities, report.skipped = writer.report_entities, writer.skipped
    report.seconds = timer.seconds
    return report
