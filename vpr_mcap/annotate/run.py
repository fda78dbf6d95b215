"""``annotate``: from one or two drives and a pair list to an annotated MCAP (docs/annotate.md).

1. Pairs: each drive's image times (message indexes) and INS track (pose topic); pairs from a file or
   drawn automatically.
2. Reference pass: one streaming read of the reference drive prepares the frames the pairs need into the
   frame store (features, boxes, 3-D points; cached).
3. Query pass: one streaming read of the query drive copies every message and runs the processor chain on
   it (submap, frames, detections, matches, pair features, pair image, and any added by name); everything
   is written in log-time order, atomically.

Messages that cannot be used are skipped, and pairs whose frame was skipped dropped, through one
:class:`~vpr_mcap.io.problems.MessageProblems` (``strict``: an error instead); what it counted is in the
report and the output's ``vpr_mcap.problems`` record.
"""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vpr_mcap import registry
from vpr_mcap.annotate.candidates import (
    LabelledPair,
    PairSelectionConfig,
    Track,
    automatic_pairs,
    read_track,
    resolve_list,
    why_no_pairs,
)
from vpr_mcap.annotate.config import AnnotateConfig, default_cache_dir
from vpr_mcap.annotate.context import AnnotateContext, Progress
from vpr_mcap.annotate.executors import PassExecutor
from vpr_mcap.annotate.frames import Drive, FramePass, FrameStore, open_drive, preflight_drive
from vpr_mcap.annotate.lanes import ForMethod, lane_chain, lane_contexts
from vpr_mcap.annotate.methods import lane_models, method_configs, method_stages
from vpr_mcap.annotate.processors import FramesProcessor, StoreProcessor
from vpr_mcap.choices import AnnotationEncoding
from vpr_mcap.config import from_dict, parse_json, to_json
from vpr_mcap.contract import METADATA_ANNOTATE, METADATA_PROBLEMS, METADATA_PROVENANCE
from vpr_mcap.errors import InputError
from vpr_mcap.io.bag import log_files
from vpr_mcap.io.inputs import reading_once
from vpr_mcap.io.outputs import refuse_overlap
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.provenance import provenance_record
from vpr_mcap.io.reader import read_metadata
from vpr_mcap.io.sources.roles import Role
from vpr_mcap.io.sources.source import LogSource, announce_roles, open_source
from vpr_mcap.io.sync import SyncConfig
from vpr_mcap.matching import FrameCache, FrameMatchingStage, MatchingConfig
from vpr_mcap.matching.pipeline import announce
from vpr_mcap.pairs import read_pairs
from vpr_mcap.processors.base import PAIRS, Processor, StreamContext
from vpr_mcap.processors.runner import run_processors
from vpr_mcap.processors.submap import SubmapProcessor
from vpr_mcap.text import count
from vpr_mcap.timing import Timer
from vpr_mcap.verifier import load_verifier
from vpr_mcap.version import __version__


@dataclass
class AnnotateReport:
    """What a run did: pair counts, per-frame work actually done, cache use, wall time per step."""

    output: Path
    n_pairs: int
    n_positive: int
    n_negative: int
    n_frames: int  # distinct frames the pairs need
    extractions: int  # feature extractions computed (cache misses)
    depth_lookups: int
    cache_hits: int
    cache_misses: int
    seconds: dict[str, float] = field(default_factory=dict)  # select, reference, stream; frames, pairs (work)
    method: str = ""  # the matcher, or the matchers comma-separated (``sift,orb``)
    frame_loads: int = 0  # reference frames loaded back from the disk cache in the pair pass (LRU misses)
    problems: MessageProblems = field(default_factory=MessageProblems)  # messages skipped, pairs dropped

    @property
    def pairs_per_s(self) -> float:
        return self.n_pairs / max(self.seconds.get("pairs", 0.0), 1e-9)

    def summary(self) -> str:
        """The run in one line: pairs, method, frames and cache use, work and wall time, what was skipped."""
        s = self.seconds
        return (f"wrote {self.output}: {count(self.n_pairs, 'pair')} ({self.n_positive}+ / {self.n_negative}-) with "
                f"{' and '.join(self.method.split(','))}, {self.frames_said()}; "
                f"frames {s['frames']:.1f} s, pairs {s['pairs']:.1f} s of work ({self.pairs_per_s:.1f} pairs/s per "
                f"worker), {s['reference'] + s['stream']:.1f} s wall; {self.problems.summary()}")

    def frames_said(self) -> str:
        """``40 frames (0 extracted, 40 from the frame cache)``: each frame's features computed or read back (the
        cache's own hits count its entries, features and 3-D points of each frame: -v says them)."""
        methods = len(self.method.split(","))
        cached = max(self.n_frames * methods - self.extractions, 0)
        each = f", for each of {methods} methods" if methods > 1 else ""
        return f"{count(self.n_frames, 'frame')} ({self.extractions} extracted, {cached} from the frame cache{each})"

    def details(self) -> str:
        """Cache use (in entries: a frame's features and its 3-D points are two), depth lookups, reloads and the
        seconds of each step, in a line."""
        return (f"  frame cache: {self.cache_hits} entries read, {self.cache_misses} missing (a frame's features and "
                f"its 3-D points are an entry each); {self.depth_lookups} depth lookups; "
                f"{count(self.frame_loads, 'frame')} reloaded; "
                + ", ".join(f"{k} {v:.2f} s" for k, v in self.seconds.items()))

    def as_dict(self) -> dict[str, Any]:
        """The report as JSON values (what ``--json`` prints), without the output's path."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("output", "problems")}
        return {**out, "pairs_per_s": self.pairs_per_s, "problems": self.problems.record()}


@dataclass
class Plan:
    """The pairs of a run (index: place in the pair list) and what they need from each drive; ``skipped``:
    the pairs that will not be annotated, by index, and why (listed twice, a frame without a pose)."""

    pairs: list[LabelledPair]
    query: Track
    reference: Track
    skipped: dict[int, str] = field(default_factory=dict)

    def usable(self) -> list[tuple[int, LabelledPair]]:
        return [(i, p) for i, p in enumerate(self.pairs) if i not in self.skipped]

    @property
    def query_times(self) -> set[int]:
        return {p.query_timestamp for _, p in self.usable()}

    @property
    def reference_times(self) -> set[int]:
        return {p.reference_timestamp for _, p in self.usable()}

    def by_query(self) -> dict[int, list[tuple[int, LabelledPair]]]:
        """(index in the pair list, pair) grouped by query frame, pair-list order kept within a frame."""
        out: dict[int, list[tuple[int, LabelledPair]]] = {}
        for i, p in self.usable():
            out.setdefault(p.query_timestamp, []).append((i, p))
        return out


def select_pairs(query_source: LogSource, reference_source: LogSource, same_drive: bool, pairs_file: Path | None,
                 cfg: PairSelectionConfig, sync: SyncConfig | None = None,
                 problems: MessageProblems | None = None) -> Plan:
    """The run's pairs, resolved to image timestamps and labelled (reads the indexes and the poses' topics)."""
    query = read_track(query_source, sync, problems)
    reference = query if same_drive else read_track(reference_source, sync, problems)
    if pairs_file is not None:
        resolved = resolve_list(read_pairs(pairs_file), query, reference, cfg, Path(pairs_file))
        return Plan(resolved.pairs, query, reference, resolved.skipped)
    if query.world != reference.world:
        raise InputError(reference_source.path, f"placed in {reference.world!r}, the query drive in {query.world!r}: "
                                                "their positions do not compare, so no automatic pairs (give "
                                                "--pairs, or drives with a common world frame or satellite fixes)")
    query_path = query_source.path
    pairs = automatic_pairs(query, reference, cfg, same_drive)
    if not pairs:
        raise InputError(query_path, f"no automatic pairs: {why_no_pairs(query, reference, cfg, same_drive)} "
                                     f"(or give --pairs)")
    return Plan(pairs, query, reference)


def _config_record(cfg: AnnotateConfig, query: Path, reference: Path, pairs_file: Path | None, model: Path | None,
                   method: str, n_pairs: int) -> dict[str, str]:
    """The ``vpr_mcap.annotate`` record: the inputs, and under ``config`` every field of the configuration."""
    return {"query": str(query), "reference": str(reference), "pairs_file": str(pairs_file or ""),
            "pairs": "file" if pairs_file else "automatic", "n_pairs": str(n_pairs), "model": str(model or ""),
            "matcher": method, "smoothing": cfg.sync.smoothing, "config": to_json(cfg)}


def resolved(cfg: AnnotateConfig, stage: FrameMatchingStage | list[FrameMatchingStage]) -> AnnotateConfig:
    """The configuration with what ``auto`` chose written in (the method, the detector and its options, the
    precision), so a run from the record repeats this one even where the machine's defaults differ. The device
    stays as given: ``auto`` lets each worker use its own GPU. Several stages (one per method): each one's
    method, in order, and the precision where all chose the same."""
    if isinstance(stage, list):
        if len(stage) > 1:
            each = [resolved(dataclasses.replace(cfg, matching=s.config), s).matching for s in stage]
            precisions = {m.precision for m in each}
            m = dataclasses.replace(each[0], matcher=",".join(m.matcher for m in each),
                                    precision=precisions.pop() if len(precisions) == 1 else cfg.matching.precision)
            return dataclasses.replace(cfg, matching=m)
        stage = stage[0]
    m = cfg.matching
    if m.extractor is None and m.matcher == "auto":
        m = dataclasses.replace(m, matcher=stage.method.name)
    if m.precision == "auto":
        m = dataclasses.replace(m, precision=stage.method.runtime()["matcher_precision"])
    if m.detector == "auto":
        options = getattr(stage.detector, "config", None)  # a detector passed in may have none
        m = dataclasses.replace(m, detector=stage.detector.name,
                                detector_options=dataclasses.asdict(options)
                                if dataclasses.is_dataclass(options) and not isinstance(options, type) else {})
    return dataclasses.replace(cfg, matching=m)


def run_record(cfg: AnnotateConfig, stage: FrameMatchingStage | list[FrameMatchingStage], query: Path,
               reference: Path, pairs_file: Path | None, model: Path | None, n_pairs: int) -> dict[str, str]:
    """The ``vpr_mcap.annotate`` record of a run of ``cfg`` with ``stage`` (its ``auto`` choices written in), and
    under ``runtime`` where each network ran and in what dtype (several methods: by method)."""
    stages = stage if isinstance(stage, list) else [stage]
    method = ",".join(s.method.name for s in stages)
    runtime = stages[0].method.runtime() if len(stages) == 1 else {s.method.name: s.method.runtime() for s in stages}
    record = _config_record(resolved(cfg, stages), query, reference, pairs_file, model, method, n_pairs)
    return {**record, "runtime": json.dumps(runtime, sort_keys=True)}


def recorded_config(path: str | Path) -> AnnotateConfig:
    """The configuration an annotated file was made with (its ``vpr_mcap.annotate`` record), less what describes
    the machine it was made on (the cache folder, weights folders: this machine's own apply)."""
    record = read_metadata(path, METADATA_ANNOTATE)
    if "config" not in record:
        raise InputError(path, f"the {METADATA_ANNOTATE} record has no configuration (annotated by an older version)")
    try:  # made elsewhere: the method and its parameters, never this machine's paths (``local`` fields)
        return from_dict(AnnotateConfig, parse_json(record["config"]), received=True)
    except ValueError as exc:  # bad JSON, a ConfigError
        raise InputError(path, f"recorded configuration: {exc}") from None


def annotation_encoding(source: LogSource, choice: AnnotationEncoding) -> AnnotationEncoding:
    """What the ``/vpr/*`` messages are written as: ``auto`` is ROS 2 when the drive's camera is a ROS 2 topic (so
    ``ros2 bag play`` republishes them beside it), else Foxglove protobuf."""
    if choice != AnnotationEncoding.AUTO:
        return choice
    image = source.roles.topic(Role.IMAGE)
    ros2 = image is not None and source.topics[image].dialect == "ros2"
    return AnnotationEncoding.ROS2 if ros2 else AnnotationEncoding.PROTOBUF


def weights_of(matching: MatchingConfig) -> list[Path]:
    """The weights folders and files a run of ``matching`` reads
    (:func:`~vpr_mcap.matching.weights.weights_locations`)."""
    from vpr_mcap.matching.weights import weights_locations

    return weights_locations(matching.matcher_options, matching.extractor_options, matching.detector_options)


def reference_pass(contexts: list[AnnotateContext], source: LogSource, drive: Drive, track: Track,
                   needed: set[int]) -> float:
    """Prepare the ``needed`` frames of ``drive`` into each method's store in one streaming read (stops when all
    are); the seconds of work it took."""
    first = contexts[0]
    ref = StreamContext(source, first.sync, track.poses, needed, first.problems)
    chain: list[Processor] = [SubmapProcessor.create(ref, every=0)]
    frames: list[FramesProcessor] = []
    for c in contexts:
        f = FramesProcessor(c.frames, drive, needed, c.ticker(f"frames {drive.label}"), c.executor, c.problems)
        frames.append(f)
        c.ticker(f"frames {drive.label}")(0, len(needed))
        store, method = StoreProcessor(c.store), c.stage.method.name
        chain += [f, store] if len(contexts) == 1 else [ForMethod(f, method), ForMethod(store, method)]
    run_processors(source, None, chain, copy_input=False, until=lambda: not any(f.missing for f in frames),
                   problems=first.problems)
    return sum(f.seconds for f in frames)


def processor_classes(names: list[str]) -> list[type[Processor]]:
    """The processor plugin of each name; one unknown, broken or registered twice is refused (before any work)."""
    classes = []
    for name in names:
        try:
            classes.append(registry.load("processor", name))
        except ValueError as exc:
            raise InputError("processors", f"{name!r}: {exc}") from None
    return classes


def needs_images(classes: list[type[Processor]]) -> bool:
    """Whether a processor of the chain declares it reads the reference frames' stored images (``needs_image``:
    the frame store then keeps them beside their features)."""
    return any(getattr(cls, "needs_image", False) for cls in classes)


def query_chain(contexts: list[AnnotateContext], classes: list[type[Processor]]) -> list[Processor]:
    """The configured processors (``classes``: theirs, in ``config.processors`` order), built with annotate's
    context (one per method: :func:`~vpr_mcap.annotate.lanes.lane_chain`) and each one's options."""
    chain = []
    first = contexts[0]
    for name, cls in zip(first.config.processors, classes, strict=True):
        try:
            chain += lane_chain(contexts, lambda c, cls=cls, name=name: cls.create(c, **c.options_for(name)))
        except (ValueError, TypeError) as exc:
            raise InputError("processors", f"{name!r}: {exc}") from None
    return chain


def work_seconds(chain: list[Processor], reference_frames: float) -> dict[str, float]:
    """Seconds of work per step of the report: ``frames`` (the reference pass's, then each processor's declaring
    ``report_step = "frames"``), ``pairs``, and any other step a processor declares."""
    seconds = {"frames": reference_frames, "pairs": 0.0}
    for p in chain:
        if (step := getattr(p, "report_step", None)) is not None:
            seconds[step] = seconds.get(step, 0.0) + getattr(p, "seconds", 0.0)
    return seconds


def verified_labels(chain: list[Processor]) -> Counter[int] | None:
    """The labels of the pairs verified (what the output holds), counted by the processor that makes ``@pairs``;
    None when none counts them."""
    return next((labels for p in chain if any(t == PAIRS or t.startswith(PAIRS + "/") for t in p.produces)
                 and isinstance(labels := getattr(p, "labels", None), Counter)), None)


@reading_once()  # the pair list and the model are read once, and hashed from what was read
def annotate(query_path: str | Path, output: str | Path, reference_path: str | Path | None = None,
             pairs_file: str | Path | None = None, model_path: str | Path | None = None,
             config: AnnotateConfig | None = None, progress: Progress | None = None,
             stage: FrameMatchingStage | list[FrameMatchingStage] | None = None, executor: PassExecutor | None = None,
             problems: MessageProblems | None = None) -> AnnotateReport:
    """Annotate ``query_path`` against ``reference_path`` (default: itself, revisits) into ``output``.

    ``executor`` runs the frame and pair passes (:mod:`vpr_mcap.annotate.executors`; default inline); it is
    left open for the caller's next run. Workers build their own stage from ``config.matching``; a ``stage``
    given is the writer's (its cache, and the frames found there; a list: one per method of
    ``config.matching``). ``problems`` decides what happens to a message that cannot be used (default: skipped,
    with a warning; ``MessageProblems(strict=True)``: an error).
    """
    cfg = config or AnnotateConfig()
    problems = problems if problems is not None else MessageProblems()
    tick = progress or (lambda *_: None)
    output = Path(output)
    query_files = log_files(query_path)
    reference_files = log_files(reference_path) if reference_path is not None else query_files
    same_drive = [f.resolve() for f in reference_files.files] == [f.resolve() for f in query_files.files]
    refuse_overlap(output, [*query_files.files, *reference_files.files, pairs_file, model_path,
                            *weights_of(cfg.matching)])
    classes = processor_classes(cfg.processors)  # each one installed and loadable, before any work
    model = load_verifier(model_path) if model_path is not None else None
    query_source = open_source(query_files, cfg.topics)
    reference_source = query_source if same_drive else open_source(reference_files, cfg.topics)
    query_path, reference_path = query_source.path, reference_source.path
    encoding = annotation_encoding(query_source, cfg.annotation_encoding)  # recorded as chosen, beside the config
    seconds: dict[str, float] = {}

    clock = Timer()
    tick("pairs", 0, None)
    for source in dict.fromkeys((query_source, reference_source)):
        preflight_drive(source, problems)
    plan = select_pairs(query_source, reference_source, same_drive, Path(pairs_file) if pairs_file else None,
                        cfg.pairs, cfg.sync, problems)
    for index, why in plan.skipped.items():
        problems.skip_pair(index, why)
    seconds["select"] = clock.lap()
    tick("pairs", len(plan.pairs), len(plan.pairs))

    if stage is None:
        cache_dir = cfg.cache_dir if cfg.cache_dir is not None else default_cache_dir()
        try:
            stages = method_stages(cfg.matching, FrameCache(cache_dir))
        except ValueError as exc:  # unknown matcher or detector name, bad options, a method twice
            raise InputError("matching", str(exc)) from None
        announcing = True
    else:
        stages = stage if isinstance(stage, list) else [stage]
        announcing = False  # a stage given: its maker says what it chose
    methods = [s.method.name for s in stages]
    try:
        models = lane_models(model, methods)
    except ValueError as exc:
        raise InputError(model_path or "model", str(exc)) from None
    frames = FramePass(stages[0], cfg.sync, cfg.depth)
    executor = executor or PassExecutor()
    if executor.builds_stage and [s.config for s in stages] != method_configs(cfg.matching):
        raise ValueError("workers build their stage from config.matching; the stage given has another configuration")
    # workers elsewhere choose as this one did, and build every method (each scored by its own model)
    executor.bind(frames, model if executor.builds_stage else models[0], resolved(cfg, stages).matching)
    query_drive, reference_drive = open_drive(query_source), open_drive(reference_source)
    store = FrameStore(frames, cfg.frame_lru_size, with_image=needs_images(classes))
    context = AnnotateContext(source=query_source, sync=cfg.sync, poses=plan.query.poses,
                              times=plan.query_times, problems=problems, config=cfg, drive=query_drive,
                              reference=reference_drive, stage=stages[0], frames=frames, store=store,
                              executor=executor, image_times=plan.query.times_ns, pairs_by_query=plan.by_query(),
                              model=models[0], model_path=Path(model_path) if model_path else None, progress=progress)
    lanes = lane_contexts(context, stages, models)

    for source in dict.fromkeys((query_source, reference_source)):
        announce_roles(source)  # the topic of each role: after the checks, before the work
    if announcing:
        for s in stages:
            announce(s)  # what auto chose and what will not run: after the checks, before the work
    clock.restart()  # the stage, the model and the context are no step
    ref_seconds = reference_pass(lanes, reference_source, reference_drive, plan.reference, plan.reference_times)
    seconds["reference"] = clock.lap()

    chain = query_chain(lanes, classes)
    record = run_record(cfg, stages, query_path, reference_path, Path(pairs_file) if pairs_file else None,
                        Path(model_path) if model_path else None, len(plan.pairs))
    provenance = provenance_record({
        "query": (query_path, True), "reference": (reference_path, True),
        "pairs_file": (Path(pairs_file) if pairs_file else None, False),
        "model": (Path(model_path) if model_path else None, False)}, __version__)
    # what the inputs decided (view and layouts show the roles' topics): beside the configuration, which keeps "auto"
    record["roles"] = json.dumps(query_source.roles.as_dict(), sort_keys=True)
    record["encoding"] = encoding.value
    run_processors(query_source, output, chain, metadata={METADATA_ANNOTATE: record, METADATA_PROVENANCE: provenance},
                   processor_records=False, problems=problems, encoding=encoding.value,
                   closing_metadata=lambda: {METADATA_PROBLEMS: problems.record()})
    seconds["stream"] = clock.lap()
    seconds.update(work_seconds(chain, ref_seconds))
    labels = verified_labels(chain)
    if labels is None:  # no processor verified pairs: the pair list's
        labels = Counter(p.label for _, p in plan.usable())
    distinct = {(query_drive.drive_id, t) for t in plan.query_times} | \
               {(reference_drive.drive_id, t) for t in plan.reference_times}
    return AnnotateReport(
        output=output, n_pairs=sum(labels.values()), n_positive=labels[1], n_negative=labels[0], n_frames=len(distinct),
        extractions=sum(s.extractions for s in stages), depth_lookups=sum(c.frames.depth_lookups for c in lanes),
        cache_hits=stages[0].cache.stats.hits, cache_misses=stages[0].cache.stats.misses, seconds=seconds,
        method=",".join(methods), frame_loads=sum(c.store.loads for c in lanes), problems=problems,
    )
