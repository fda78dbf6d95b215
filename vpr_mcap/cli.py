"""The ``vpr-mcap`` command. Thin: parse arguments, call the library, show progress.

Each command lives in the section of its layer below; library code never prints. The conventions all
commands share (exit status, -q/-v/--json/--overwrite, progress off a terminal, signals) are in
:mod:`vpr_mcap.cli_support` and ``docs/cli.md``. Errors the user can fix
(:class:`~vpr_mcap.errors.InputError`, :class:`~vpr_mcap.errors.OfflineError`, bad options) become one
line on stderr and exit status 2.
"""

from __future__ import annotations

from collections.abc import Callable

import errno
import inspect
import sys
import time
from pathlib import Path

import typer
from rich.text import Text
from typer.core import TyperCommand

from vpr_mcap.cli_support import (
    EXIT_BAD_INPUT,
    EXIT_INTERRUPTED,
    Interrupted,
    Ui,
    _console,
    command,
    signals_interrupt,
)
from vpr_mcap.contract import SMOOTHING_MODES
from vpr_mcap.errors import InputError, OfflineError, WorkerLost
from vpr_mcap.io.atomic import check_output

app = typer.Typer(
    name="vpr-mcap",
    help="Visual place recognition verification on robot drive logs stored as MCAP.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,
    rich_markup_mode=None,  # plain help: flags shown as flags, nothing boxed or wrapped in a pipe
    context_settings={"max_content_width": 120},
)

# environment failures (not bugs, not bad input files) that still deserve one line and exit status 2
_ENVIRONMENT_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM}


def _version(value: bool) -> None:
    if value:
        from vpr_mcap import __version__

        typer.echo(f"vpr-mcap {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", is_eager=True, callback=_version, help="print the version and exit"),
) -> None:
    """Visual place recognition verification on robot drive logs stored as MCAP."""


# ---------------------------------------------------------------- option checks (before any work)


def _at_least(minimum: float, name: str):
    def check(value):
        if value is not None and value < minimum:
            raise typer.BadParameter(f"must be at least {minimum}, not {value}", param_hint=name)
        return value

    return check


def _positive(name: str):
    def check(value):
        if value is not None and not value > 0:
            raise typer.BadParameter(f"must be > 0, not {value}", param_hint=name)
        return value

    return check


def _matcher_names() -> list[str]:
    from vpr_mcap.matching import available_methods

    return ["auto", *available_methods()]


def _check_matcher(value: str | None) -> str | None:
    if value is None:
        return value
    names = _matcher_names()
    if value not in names:
        raise typer.BadParameter(f"unknown matcher {value!r}; choose one of {', '.join(names)}", param_hint="--matcher")
    return value


MATCHER_HELP = "one of {names} (auto: the best one available offline)"


def _check_smoothing(value: str | None) -> str | None:
    if value is not None and value not in SMOOTHING_MODES:
        raise typer.BadParameter(f"unknown smoothing {value!r}; choose one of {', '.join(SMOOTHING_MODES)}",
                                 param_hint="--smoothing")
    return value


def _smoothing_option(default: str | None = "fixed_lag") -> typer.models.OptionInfo:
    return typer.Option(default, "--smoothing", callback=_check_smoothing,
                        help="INS smoothing under the LiDAR submap: fixed_lag (the default; streaming, 1-2 s behind), "
                             "rts (offline, one more pass over the poses) or none (raw INS)")


def _matcher_option(default: str | None = "auto") -> typer.models.OptionInfo:
    return typer.Option(default, "--matcher", callback=_check_matcher,
                        autocompletion=lambda incomplete: [n for n in _matcher_names() if n.startswith(incomplete)],
                        help=MATCHER_HELP.format(names="a named method, see `vpr-mcap plugins`"))


def _one_of(flag: str, choices: Callable[[], tuple[str, ...] | dict], what: str, check=None):
    """A callback refusing a value not in ``choices()`` (looked up only when the option is given)."""

    def callback(value: str | None) -> str | None:
        if value is None:
            return None
        names = list(choices())
        if value not in names:
            raise typer.BadParameter(f"unknown {what} {value!r}; choose one of {', '.join(names)}", param_hint=flag)
        if check is not None:
            check(value)
        return value

    return callback


def _ransac_names() -> dict:
    from vpr_mcap.matching.ransac import RANSAC_METHODS

    return RANSAC_METHODS


def _ransac_option() -> typer.models.OptionInfo:
    return typer.Option(None, "--ransac", callback=_one_of("--ransac", _ransac_names, "estimator"),
                        help="essential-matrix estimator: magsac (default) or paper (the paper's cv2.RANSAC)")


def _device_names() -> tuple[str, ...]:
    from vpr_mcap.matching.runtime import DEVICES

    return DEVICES


def _device_present(value: str) -> None:
    from vpr_mcap.matching.runtime import resolve_device

    try:
        resolve_device(value)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--device") from None


def _device_option() -> typer.models.OptionInfo:
    return typer.Option(None, "--device", callback=_one_of("--device", _device_names, "device", _device_present),
                        help="where the networks run: auto (default: CUDA if present), cpu, cuda")


def _precision_names() -> tuple[str, ...]:
    from vpr_mcap.matching.runtime import PRECISIONS

    return PRECISIONS


def _precision_option() -> typer.models.OptionInfo:
    return typer.Option(None, "--precision", callback=_one_of("--precision", _precision_names, "precision"),
                        help="matcher precision: fp32 (default, the reference), bf16, auto (bf16 where measured safe)")


def _given(**options: object) -> dict[str, object]:
    """The options the user gave (not None), so that a config keeps its own defaults for the rest."""
    return {k: v for k, v in options.items() if v is not None}


def _check_executor(value: str) -> str:
    if value not in ("local", "ray"):
        raise typer.BadParameter(f"unknown executor {value!r}; choose local or ray", param_hint="--executor")
    return value


class _ListsMatchers(TyperCommand):
    """A command whose --help names the --matcher choices, looked up only then (the matchers import torch)."""

    def format_help(self, ctx, formatter) -> None:
        for param in self.params:
            if param.name == "matcher":
                param.help = MATCHER_HELP.format(names=", ".join(_matcher_names()))
        super().format_help(ctx, formatter)


def _split_names(value: str | None) -> list[str] | None:
    return [v.strip() for v in value.split(",") if v.strip()] if value else None


def _names_option(default: str | None, help: str):
    def check(value):
        if value is not None and not _split_names(value):
            raise typer.BadParameter("give at least one name (comma-separated)")
        return value

    return typer.Option(default, callback=check, help=help)


def _image_size(value: str) -> tuple[int, int]:
    """Parse ``WxH`` (e.g. 320x240)."""
    try:
        w, h = (int(p) for p in value.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"expected WxH, e.g. 320x240, not {value!r}", param_hint="--image-size") from None
    if w < 1 or h < 1:
        raise typer.BadParameter(f"width and height must be positive, not {value!r}", param_hint="--image-size")
    return w, h


# ---------------------------------------------------------------- synth / convert / info (issue 2)


@command(app, "synth")
def synth_cmd(
    ui: Ui,
    out_dir: Path = typer.Option(..., "-o", "--output", help="folder to write the traversal folder into (named by its start time)"),
    frames: int = typer.Option(20, callback=_at_least(1, "--frames"), help="camera frames"),
    condition: str = typer.Option("day", help="day or night"),
    lateral_offset: float = typer.Option(0.0, "--lateral-offset", help="metres right of the usual driving line"),
    seed: int = typer.Option(0, help="traversal seed: INS noise, parked cars, start time, speed"),
    world_seed: int = typer.Option(0, "--world-seed", help="street seed (same for traversals of one place)"),
    image_size: str = typer.Option("320x240", "--image-size", help="WxH; the published 1280x960 intrinsics are scaled"),
    camera_hz: float = typer.Option(4.0, "--camera-hz", help="camera frame rate"),
    speed: float = typer.Option(8.0, help="mean speed, m/s"),
    start_m: float = typer.Option(0.0, "--start-m", help="along-street position of the first frame, metres"),
    velodyne_hz: float = typer.Option(0.0, "--velodyne-hz", callback=_at_least(0, "--velodyne-hz"),
                                      help="also write both HDL-32E as raw PNG scans at this rate (0: none)"),
) -> dict:
    """Write a synthetic RobotCar traversal (images, LMS, LD-MRS, INS, models, extrinsics, ground truth)."""
    from converters.synthetic import SynthConfig, write_traversal
    from converters.synthetic.writer import folder_name, start_time_us

    try:
        cfg = SynthConfig(
            frames=frames, condition=condition, lateral_offset=lateral_offset, seed=seed, world_seed=world_seed,
            image_size=_image_size(image_size), camera_hz=camera_hz, speed=speed, start_m=start_m,
            velodyne_hz=velodyne_hz,
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    ui.output(out_dir / folder_name(start_time_us(cfg)), folder=True)
    t0 = time.perf_counter()
    with ui.bar("synth") as update:
        folder = write_traversal(out_dir, cfg, update, ui.overwrite)
    ui.say(f"wrote {folder} ({frames} frames, {condition})")
    ui.detail(f"  seed {seed}, world seed {world_seed}, {image_size}, {camera_hz} Hz, {speed} m/s, "
              f"{time.perf_counter() - t0:.1f} s")
    return {"written": [str(folder)], "frames": frames, "condition": condition, "seconds": time.perf_counter() - t0}


@command(app, "convert")
def convert_cmd(
    ui: Ui,
    source: Path = typer.Argument(..., help="dataset folder, e.g. a RobotCar traversal"),
    output: Path = typer.Option(..., "-o", "--output", help="MCAP file to write"),
    sensors: str | None = typer.Option(None, help="comma-separated sensors (default: all present), e.g. stereo_centre,lms_front,ins"),
    start: float | None = typer.Option(None, help="window start, seconds after the first record"),
    end: float | None = typer.Option(None, help="window end (exclusive), seconds after the first record"),
    undistort: bool = typer.Option(False, "--undistort", help="undistort images with the models' LUT"),
    crop_bottom: int = typer.Option(0, "--crop-bottom", callback=_at_least(0, "--crop-bottom"),
                                    help="image rows to remove at the bottom (bonnet; GV-Bench: 160)"),
    lossless: bool = typer.Option(False, "--lossless", help="store png instead of jpeg images"),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="skip bad records, list them at the end"),
    converter: str | None = typer.Option(None, help="converter plugin name (default: the first that recognises SOURCE)"),
    workers: int = typer.Option(0, callback=_at_least(0, "--workers"),
                                help="threads decoding images ahead of the writer (0: one per CPU, 2 to 4; 1: none)"),
) -> dict:
    """Pack a dataset folder into one MCAP file (written atomically)."""
    ui.output(output)
    from vpr_mcap.io.plugins import ConvertConfig, convert

    config = ConvertConfig(
        sensors=tuple(s.strip() for s in sensors.split(",") if s.strip()) if sensors else None,
        start_s=start, end_s=end, undistort=undistort, crop_bottom=crop_bottom,
        lossless=lossless, skip_bad=skip_bad, workers=workers,
    )
    t0 = time.perf_counter()
    with ui.bar("convert") as update:
        report = convert(source, output, config, converter, update)
    seconds = time.perf_counter() - t0
    written = sum(report.messages.values())
    span = (report.end_ns - report.start_ns) / 1e9 if report.start_ns is not None else 0.0
    ui.say(f"wrote {output}: {written} messages on {len(report.messages)} topics, {span:.1f} s")
    for topic, n in sorted(report.messages.items()):
        ui.detail(f"  {topic}: {n}")
    if report.skipped:
        ui.say(f"skipped {len(report.skipped)} bad record(s):")
        for line in report.skipped:
            ui.say(f"  {line}")
    return {"written": [str(output)], "bytes": output.stat().st_size, "messages": report.messages,
            "start_ns": report.start_ns, "end_ns": report.end_ns, "duration_s": span, "skipped": report.skipped,
            "seconds": seconds}


@command(app, "info", writes=False, reads_mcap=True)
def info_cmd(
    ui: Ui,
    path: Path = typer.Argument(..., help="MCAP file"),
    as_json: bool = typer.Option(False, "--json", help="print machine-readable JSON on stdout"),
) -> None:
    """Topics, schemas, message counts, rates, time range and metadata of an MCAP file (its CRCs checked)."""
    import json

    from rich.table import Table

    from vpr_mcap.io.info import describe

    info = describe(path)
    if as_json:
        typer.echo(json.dumps(info.to_dict(), indent=2))
        return
    ui.out.print(f"{info.path}: {info.size_bytes / 1e6:.1f} MB, {info.messages} messages in {info.chunks} chunks, "
                 f"{info.duration_s:.2f} s [{info.start_ns} .. {info.end_ns}] ns, library {info.library!r}",
                 highlight=False, soft_wrap=True)
    table = Table("topic", "schema", "messages", "rate (Hz)")
    for ch in info.channels:
        table.add_row(ch.topic, ch.schema, str(ch.messages), f"{ch.rate_hz:.2f}")
    ui.out.print(table)
    for name, data in info.metadata.items():
        ui.out.print(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in data.items()), highlight=False,
                     soft_wrap=True, markup=False)


@command(app, "plugins", writes=False)
def plugins_cmd(
    ui: Ui,
    as_json: bool = typer.Option(False, "--json", help="print machine-readable JSON on stdout"),
) -> None:
    """Installed plugins: converters, importers, processors, extractors, matchers, detectors (and named methods)."""
    import json

    from rich.table import Table

    from vpr_mcap import registry
    from vpr_mcap.matching.methods import METHODS

    rows = []
    for kind in registry.KINDS:
        for name, plugin in sorted(registry.plugins(kind).items()):
            try:
                options = ", ".join(registry.options_of(plugin.load()))
            except ImportError as exc:  # an optional extra that is not installed
                options = f"(not importable: {exc})"
            rows.append({"kind": kind, "name": name, "target": plugin.target, "distribution": plugin.distribution,
                         "options": options})
    methods = {name: f"{spec.extractor} + {spec.matcher}" for name, spec in METHODS.items()}
    if as_json:
        typer.echo(json.dumps({"plugins": rows, "methods": methods}, indent=2))
        return
    table = Table("kind", "name", "distribution", "options")
    for r in rows:
        table.add_row(r["kind"], r["name"], r["distribution"], r["options"])
    ui.out.print(table)
    ui.out.print("methods (--matcher NAME): " + "; ".join(f"{n} = {m}" for n, m in methods.items()), highlight=False,
                 soft_wrap=True)


# ---------------------------------------------------------------- geometry (issue 3)


@command(app, "submap", reads_mcap=True, reads_messages=True)
def submap_cmd(
    ui: Ui,
    drive: Path = typer.Argument(..., help="drive MCAP written by `vpr-mcap convert`"),
    output: Path = typer.Option(..., "-o", "--output", help="output MCAP: the input plus /vpr/submap"),
    every: int = typer.Option(1, "--every", callback=_at_least(1, "--every"), help="publish the submap of every N-th camera frame"),
    radius: float = typer.Option(20.0, "--radius", callback=_positive("--radius"), help="LMS-front scans within this distance along the path, m"),
    smoothing: str = _smoothing_option(),
) -> dict:
    """Add the rolling LMS-front submap of selected frames (foxglove.PointCloud, camera frame) on /vpr/submap."""
    ui.output(output)
    from vpr_mcap.contract import METADATA_PROBLEMS
    from vpr_mcap.io.problems import MessageProblems
    from vpr_mcap.io.reader import open_reader, require_topics
    from vpr_mcap.io.sync import SyncConfig, synchroniser_for
    from vpr_mcap.processors.runner import run_processors
    from vpr_mcap.processors.submap import SubmapProcessor

    try:
        cfg = SyncConfig(submap_radius_m=radius, smoothing=smoothing)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    require_topics(drive, cfg.topics, "the submap")
    problems = MessageProblems(strict=ui.strict)
    processor = SubmapProcessor(cfg, every=every, synchroniser=synchroniser_for(drive, cfg, problems=problems))
    with open_reader(drive) as reader:
        summary = reader.get_summary()
        stats = summary.statistics if summary else None
    start, end = (stats.message_start_time, stats.message_end_time) if stats else (0, 0)
    t0 = time.perf_counter()
    with ui.bar("submap") as update:  # progress in seconds of log time
        report = run_processors(drive, output, [processor],
                                progress=lambda t: update(int((t - start) / 1e9), int((end - start) / 1e9)),
                                problems=problems, closing_metadata=lambda: {METADATA_PROBLEMS: problems.record()})
    n, seconds = report.emitted.get(processor.topic, 0), time.perf_counter() - t0
    ui.say(f"wrote {output}: {n} submaps on {processor.topic}, {report.read} input messages copied; "
           f"{problems.summary()}")
    ui.detail(f"  radius {radius} m, smoothing {smoothing}, every {every} frame(s); {seconds:.2f} s")
    return {"written": [str(output)], "submaps": n, "input_messages": report.read, "seconds": seconds,
            "problems": problems.record()}


# ---------------------------------------------------------------- annotate / export / train / evaluate / demo (issue 5)


def _option(name: str, annotation: object, default: typer.models.OptionInfo) -> inspect.Parameter:
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=annotation, default=default)


def _annotate_options() -> list[inspect.Parameter]:
    """The options annotate and batch share: model, configuration (--config, --config-from and the shortcuts
    that override it) and where the passes run."""
    return [
        _option("model", Path | None, typer.Option(None, "--model", help="SVM model JSON ('vpr-mcap train') to "
                                                                          "score each pair")),
        _option("matcher", str | None, _matcher_option(None)),
        _option("positive_radius", float | None, typer.Option(
            None, "--positive-radius", callback=_at_least(0, "--positive-radius"),
            help="label 1 at most this INS distance (m; default 5)")),
        _option("negative_radius", float | None, typer.Option(
            None, "--negative-radius", callback=_at_least(0, "--negative-radius"),
            help="label 0 at least this INS distance (m; default 20)")),
        _option("cache_dir", Path | None, typer.Option(None, "--cache-dir", help="per-frame cache (default "
                                                                                 "~/.cache/vpr-mcap/frames)")),
        _option("max_pairs", int | None, typer.Option(None, "--max-pairs", callback=_at_least(1, "--max-pairs"),
                                                      help="keep a seeded random subset of this many pairs")),
        _option("max_side", int | None, typer.Option(None, "--max-side", callback=_at_least(1, "--max-side"),
                                                     help="resize frames so the longer side is at most this")),
        _option("ransac", str | None, _ransac_option()),
        _option("device", str | None, _device_option()),
        _option("precision", str | None, _precision_option()),
        _option("seed", int | None, typer.Option(None, "--seed", help="seed of the automatic pair draw (default 0)")),
        _option("smoothing", str | None, _smoothing_option(None)),
        _option("config_file", Path | None, typer.Option(
            None, "--config", help="TOML or JSON file setting any field of AnnotateConfig (docs/annotate.md); the "
                                   "options above override it")),
        _option("config_from", Path | None, typer.Option(
            None, "--config-from", help="the configuration recorded in an annotated file (*.vpr.mcap), to repeat "
                                        "that run; options override it")),
        _option("workers", int | None, typer.Option(
            None, "--workers", callback=_at_least(1, "--workers"),
            help="processes (--executor ray: actors) running the frame and pair passes, each with its own model and "
                 "cores/N torch threads (default: 1, this process; ray: as the cluster's CPUs allow)")),
        _option("executor", str, typer.Option(
            "local", "--executor", callback=_check_executor,
            help="local (this process, or --workers processes) or ray (Ray actors; pip install 'vpr-mcap[ray]')")),
        _option("ray_address", str | None, typer.Option(
            None, "--ray-address", help="Ray cluster to join, e.g. ray://head:10001 or auto (default: start a local "
                                        "Ray instance)")),
        _option("cpus_per_worker", float | None, typer.Option(
            None, "--cpus-per-worker", callback=_positive("--cpus-per-worker"),
            help="CPUs each Ray worker requests, and its torch threads (default 1)")),
        _option("gpus_per_worker", float | None, typer.Option(
            None, "--gpus-per-worker", callback=_at_least(0, "--gpus-per-worker"),
            help="GPUs each Ray worker requests (default 0)")),
    ]


def _with_annotate_options(fn):
    """Give the command ``fn(ui, ..., **options)`` annotate's shared options (:func:`_annotate_options`)."""
    own = [p for p in inspect.signature(fn).parameters.values() if p.kind is not inspect.Parameter.VAR_KEYWORD]
    fn.__signature__ = inspect.Signature(own + _annotate_options())
    return fn


def _annotate_config(matcher=None, positive_radius=None, negative_radius=None, cache_dir=None, max_pairs=None,
                     max_side=None, ransac=None, device=None, precision=None, seed=None, smoothing=None,
                     config_file=None, config_from=None, **_execution):
    """The AnnotateConfig of the shared options: the file's (or the recorded one), the shortcuts over it."""
    from vpr_mcap.annotate import AnnotateConfig
    from vpr_mcap.annotate.run import recorded_config
    from vpr_mcap.config import ConfigError, load_config, override

    if config_file is not None and config_from is not None:
        raise typer.BadParameter("give one of --config and --config-from", param_hint="--config")
    base = (load_config(AnnotateConfig, config_file) if config_file is not None
            else recorded_config(config_from) if config_from is not None else AnnotateConfig())
    try:
        return override(base, {"matching.matcher": matcher, "matching.max_side": max_side,
                               "matching.ransac_method": ransac, "matching.device": device,
                               "matching.precision": precision, "cache_dir": cache_dir,
                               "pairs.positive_radius_m": positive_radius, "pairs.negative_radius_m": negative_radius,
                               "pairs.max_pairs": max_pairs, "pairs.seed": seed,
                               "sync.smoothing": smoothing})
    except ConfigError as exc:
        raise typer.BadParameter(str(exc), param_hint="--positive-radius/--negative-radius") from None


def _executor_config(workers=None, executor="local", ray_address=None, cpus_per_worker=None, gpus_per_worker=None,
                     **_configuration):
    """The ExecutorConfig of the shared options; the Ray ones need --executor ray."""
    from vpr_mcap.annotate.executors import ExecutorConfig

    if executor != "ray" and (ray_address is not None or cpus_per_worker is not None or gpus_per_worker is not None):
        raise typer.BadParameter("--ray-address, --cpus-per-worker and --gpus-per-worker need --executor ray",
                                 param_hint="--executor")
    return ExecutorConfig(executor=executor, workers=workers, ray_address=ray_address,
                          **_given(cpus_per_worker=cpus_per_worker, gpus_per_worker=gpus_per_worker))


def _annotate_line(output: Path, report) -> str:
    """The summary line of one annotated file."""
    s = report.seconds
    return (f"wrote {output}: {report.n_pairs} pairs ({report.n_positive}+ / {report.n_negative}-) with "
            f"{report.method}, {report.n_frames} frames ({report.extractions} extracted, {report.cache_hits} cache "
            f"hits); frames {s['frames']:.1f} s, pairs {s['pairs']:.1f} s of work ({report.pairs_per_s:.1f} pairs/s "
            f"per worker), {s['reference'] + s['stream']:.1f} s wall; {report.problems.summary()}")


def _annotate_result(report) -> dict:
    """The JSON of one annotated file's report."""
    return {"n_pairs": report.n_pairs, "n_positive": report.n_positive, "n_negative": report.n_negative,
            "method": report.method, "n_frames": report.n_frames, "extractions": report.extractions,
            "depth_lookups": report.depth_lookups, "cache_hits": report.cache_hits,
            "cache_misses": report.cache_misses, "frame_loads": report.frame_loads, "seconds": report.seconds,
            "pairs_per_s": report.pairs_per_s, "problems": report.problems.record()}


@command(app, "annotate", reads_mcap=True, reads_messages=True, cls=_ListsMatchers)
@_with_annotate_options
def annotate_cmd(
    ui: Ui,
    drive: Path = typer.Argument(..., help="query drive (MCAP from 'vpr-mcap convert')"),
    output: Path = typer.Option(..., "-o", "--output", help="annotated MCAP to write (e.g. drive.vpr.mcap)"),
    reference: Path | None = typer.Option(None, "--reference", help="reference drive (default: DRIVE itself, revisits)"),
    pairs: Path | None = typer.Option(None, "--pairs", help="pair list (CSV or EE5346 text); default: automatic from INS"),
    **options,
) -> dict:
    """Match, filter, ICP and score pairs; write matches, boxes, pair images and pair features (docs/annotate.md)."""
    ui.output(output)
    from vpr_mcap.annotate import annotate
    from vpr_mcap.annotate.executors import make_executor
    from vpr_mcap.io.problems import MessageProblems

    config, execution = _annotate_config(**options), _executor_config(**options)
    with ui.progress("annotate") as progress, make_executor(execution) as passes:
        report = annotate(drive, output, reference, pairs, options["model"], config, progress, executor=passes,
                          problems=MessageProblems(strict=ui.strict))
    s = report.seconds
    ui.say(_annotate_line(output, report))
    ui.detail(f"  cache: {report.cache_hits} hits, {report.cache_misses} misses; {report.depth_lookups} depth "
              f"lookups; {report.frame_loads} frames reloaded; " + ", ".join(f"{k} {v:.2f} s" for k, v in s.items()))
    return {"written": [str(output)], **_annotate_result(report)}


@command(app, "batch", reads_mcap=True, reads_messages=True, cls=_ListsMatchers)
@_with_annotate_options
def batch_cmd(
    ui: Ui,
    manifest: Path = typer.Argument(..., help="CSV with a header: query,reference,pairs,output (one annotate job per "
                                              "row; reference and pairs may be empty)"),
    output: Path | None = typer.Option(None, "-o", "--output", help="folder for the rows' relative outputs (default: "
                                                                    "the manifest's folder)"),
    **options,
) -> dict:
    """Annotate every row of a manifest (one MCAP each, atomically); finished rows are skipped (docs/annotate.md).

    Idempotent: an output made from the same inputs and settings is kept; one made otherwise is refused
    unless --overwrite. A row that fails leaves no output; the others go on, and the exit status is 2."""
    from vpr_mcap.annotate.batch import read_manifest, run_batch
    from vpr_mcap.annotate.executors import make_executor

    config, execution = _annotate_config(**options), _executor_config(**options)
    if output is not None:
        check_output(output, overwrite=True, folder=True)  # a folder; its finished outputs stay
    rows = read_manifest(manifest, output)
    with ui.progress("batch") as progress, make_executor(execution) as passes:
        results = run_batch(rows, config, options["model"], passes, ui.overwrite, progress, ui.strict)
    for r in results:
        if r.status == "written":
            ui.say(_annotate_line(r.row.output, r.report))
        elif r.status == "skipped":
            ui.detail(f"skipped {r.row.output}: finished (same inputs and settings)")
    failed = [r for r in results if r.status == "failed"]
    for r in failed:
        ui.say(f"failed: {manifest}:{r.row.line}: {r.error}")
    counts = {status: sum(r.status == status for r in results) for status in ("written", "skipped", "failed")}
    ui.say(f"{manifest}: {counts['written']} written, {counts['skipped']} skipped (finished), {counts['failed']} failed")
    if failed:
        raise InputError(manifest, f"{len(failed)} of {len(results)} rows failed (line "
                                   f"{', '.join(str(r.row.line) for r in failed)}); the others are written")
    return {"written": [str(r.row.output) for r in results if r.status == "written"],
            "skipped": [str(r.row.output) for r in results if r.status == "skipped"],
            "rows": [{"line": r.row.line, "output": str(r.row.output), "status": r.status,
                      **(_annotate_result(r.report) if r.report else {})} for r in results]}


def _column_names(methods: list[str]) -> tuple[str, list[str]]:
    """Short column names for a terminal: ``(matcher, ["count", "+icp", ...])`` when every method is one
    matcher's variant (``M``, ``M+icp``, ...), else ``("", methods)``."""
    base = min(methods, key=len)
    if len(methods) > 1 and all(m == base or m.startswith(base + "+") for m in methods):
        return base, ["count" if m == base else m[len(base):] for m in methods]
    return "", methods


_SCORED_BY = {"svm": "SVM decision value", "logistic": "logistic log-odds", "gbm": "boosted-trees log-odds",
              "n_matches": "match count"}


def _show_tables(evaluation, ui: Ui) -> None:
    """One rich table per pair list on stdout: rows F1/AP/R@100P in percent, one column per method."""
    from rich.table import Table

    from vpr_mcap.learn.evaluate import as_percent_rows

    for pair_list, rows in evaluation.results.items():
        matcher, names = _column_names([r.method for r in rows])
        by_kind: dict[str, list[str]] = {}
        for name, r in zip(names, rows):
            by_kind.setdefault(r.scored_by, []).append(name)
        title = f"{pair_list} ({rows[0].scores.n_positive}+ / {rows[0].scores.n_negative}-), percent"
        caption = "; ".join(f"{', '.join(cols)}: {_SCORED_BY.get(kind, kind + ' score')}" for kind, cols in by_kind.items())
        table = Table(title=title + (f", {matcher}" if matcher else ""), caption=caption)
        table.add_column("")
        for name in names:
            table.add_column(name, justify="right", overflow="fold")
        for name, values in as_percent_rows(rows):
            table.add_row(name, *values)
        ui.show(table)


def _show_feature_summary(summary: list[tuple[str, float, float]], ui: Ui) -> None:
    """The features the paper did not have: median over same-place and other pairs."""
    from rich.table import Table

    table = Table(title="our pipeline's extra features, held-out pairs, full variant",
                  caption="median; ICP RMSE where ICP ran")
    for column in ("", "same place", "not"):
        table.add_column(column, justify="right" if column else "left")
    for name, same, other in summary:
        table.add_row(name, *(f"{v:.3g}" for v in (same, other)))
    ui.show(table)


@command(app, "demo", cls=_ListsMatchers)
def demo_cmd(
    ui: Ui,
    out: Path = typer.Option(Path("vpr-mcap-demo"), "-o", "--output", help="folder for drives, annotated MCAP, models, report"),
    frames: int = typer.Option(50, "--frames", callback=_at_least(8, "--frames"), help="camera frames per synthetic traversal (2 m apart)"),
    image_size: str = typer.Option("320x240", "--image-size", help="WxH of the synthetic camera"),
    matcher: str = _matcher_option(),
    ransac: str | None = _ransac_option(),
    device: str | None = _device_option(),
    precision: str | None = _precision_option(),
    workers: int = typer.Option(1, "--workers", callback=_at_least(1, "--workers"),
                                help="processes running annotate's frame and pair passes, each with its own model "
                                     "and cores/N torch threads (same output)"),
) -> dict:
    """Synthesise day + night drives, convert, annotate, export, train, evaluate; print the table."""
    ui.output(out, folder=True)
    from vpr_mcap.demo import DemoConfig, run_demo

    w, h = _image_size(image_size)
    demo = DemoConfig(frames=frames, image_size=(w, h), matcher=matcher, workers=workers,
                      **_given(ransac_method=ransac, device=device, precision=precision))
    start = time.perf_counter()
    with ui.progress("demo") as progress:
        result = run_demo(out, demo, progress)
    _show_tables(result.evaluation, ui)
    _show_feature_summary(result.feature_summary, ui)
    if result.raw_ins_annotated is not None:
        ui.say("3-D points from the fixed-lag-smoothed INS (annotate's default); @raw-ins: the same pairs and "
               "matches with raw INS (--smoothing none)")
    a = result.annotate_report
    ui.say(f"{a.n_pairs} pairs ({a.n_positive}+ / {a.n_negative}-) with {a.method}; SVMs and verifier trained on the "
           f"first half of the street, evaluated on the rest; {time.perf_counter() - start:.0f} s in all ("
           + ", ".join(f"{k} {v:.0f} s" for k, v in result.seconds.items())
           + f"; annotate {a.pairs_per_s:.2f} pairs/s)")
    ui.say(f"annotated MCAP: {result.annotated}  (open in Foxglove with docs/foxglove-layout.json)")
    ui.say(f"PR figure:      {result.pr_figure}")
    ui.say(f"report:         {result.out_dir / 'report' / 'results.md'}")
    return {"written": [str(result.annotated), str(result.features), *map(str, result.report_files)],
            "output": str(result.out_dir), "n_pairs": a.n_pairs, "method": a.method, "seconds": result.seconds,
            "pairs_per_s": a.pairs_per_s, "feature_summary": result.feature_summary, **result.evaluation.as_dict()}


@command(app, "export", reads_mcap=True, reads_messages=True)
def export_cmd(
    ui: Ui,
    inputs: list[Path] = typer.Argument(..., help="annotated files (*.vpr.mcap)"),
    output: Path = typer.Option(..., "-o", "--output", help="Parquet file to write"),
    list_name: str | None = typer.Option(None, "--list-name", help="pair-list name written on every row (default: each file's name)"),
) -> dict:
    """Write one Parquet row per pair and method variant from /vpr/pair_features (docs/learn.md)."""
    ui.output(output)
    from vpr_mcap.io.problems import MessageProblems
    from vpr_mcap.learn.export import ExportConfig, export

    with ui.bar("export") as update:
        done = iter(range(1, len(inputs) + 1))

        def exported(path: Path, n: int) -> None:
            update(next(done), len(inputs))
            ui.detail(f"  {path}: {n} pairs")

        problems = MessageProblems(strict=ui.strict)
        table = export(inputs, output, ExportConfig(pair_list=list_name), exported, problems)
    ui.say(f"wrote {table.num_rows} rows to {output}; {problems.summary()}")
    return {"written": [str(output)], "rows": table.num_rows, "inputs": [str(p) for p in inputs],
            "problems": problems.record()}


@command(app, "view", reads_mcap=True, reads_messages=True)
def view_cmd(
    ui: Ui,
    drive: Path = typer.Argument(..., help="MCAP file, annotated (*.vpr.mcap) or not"),
    output: Path = typer.Option(..., "-o", "--output", help="Rerun recording to write (.rrd)"),
    image_topic: str | None = typer.Option(None, "--image-topic", help="camera under the /vpr overlays "
                                                                      "(default: the annotate run's)"),
) -> dict:
    """Write a Rerun recording: images, match fates, boxes, submap, poses, pair features (docs/view.md)."""
    try:
        from vpr_mcap.view.rrd import ViewConfig, write_rrd
    except ImportError as exc:
        raise InputError("view", f"needs the Rerun SDK ({exc.name}): pip install 'vpr-mcap[rerun]'") from None

    from vpr_mcap.io.problems import MessageProblems

    ui.output(output)
    with ui.bar("view (messages)") as update:
        report = write_rrd(drive, output, ViewConfig(image_topic=image_topic), lambda n: update(n, None),
                           MessageProblems(strict=ui.strict))
    ui.say(f"wrote {output}: {report.messages} messages as {sum(report.entities.values())} rows on "
           f"{len(report.entities)} entities in {report.seconds:.1f} s; {report.problems.summary()}; open it with: "
           f"rerun {output}")
    return {"written": [str(output)], "messages": report.messages, "entities": report.entities,
            "skipped_topics": report.skipped, "seconds": report.seconds, "problems": report.problems.record()}


@command(app, "train")
def train_cmd(
    ui: Ui,
    features_file: Path = typer.Argument(..., help="pair-features Parquet file"),
    output: Path = typer.Option(..., "-o", "--output", help="model.json, or a folder for one model per method"),
    features: str = _names_option("n_matches,sum_euler_deg,norm_t_m",
                                  "comma-separated features: column, log1p(column), column/column, icp_failed"),
    method: str | None = typer.Option(None, help="method to train (default: the only one / all, for a folder)"),
    pair_lists: str | None = _names_option(None, "comma-separated pair lists to train on (default: all)"),
    kind: str = typer.Option("svm", "--kind", help="svm (the paper's linear SVM), logistic, or gbm (monotone boosted trees)"),
    c: float = typer.Option(1.0, "--C", callback=_positive("--C"), help="regularisation C (> 0; svm, logistic)"),
    max_depth: int = typer.Option(3, "--max-depth", callback=_at_least(1, "--max-depth"), help="tree depth (gbm)"),
    max_iter: int = typer.Option(100, "--max-iter", callback=_at_least(1, "--max-iter"), help="boosting rounds (gbm)"),
    learning_rate: float = typer.Option(0.1, "--learning-rate", callback=_positive("--learning-rate"),
                                        help="learning rate (> 0; gbm)"),
    target_precision: float = typer.Option(1.0, "--target-precision", callback=_positive("--target-precision"),
                                           help="precision (0, 1] the accept threshold aims at, out of fold on the training rows"),
    name: str | None = typer.Option(None, "--name", help="what tables call the model (default: its method)"),
    decision_rule: str | None = typer.Option(None, "--decision-rule", help="accept/reject/undecided by a rule of "
                                             "docs/learn.md, e.g. 'margin 2' (default: the --target-precision "
                                             "threshold, accept or reject)"),
) -> dict:
    """Train a verifier (default: the paper's linear SVM), calibrate it and choose its accept threshold; save as JSON."""
    to_dir = output.is_dir() or output.suffix.lower() != ".json"
    ui.output(output, folder=to_dir)
    from vpr_mcap.learn.decision import parse_rule
    from vpr_mcap.learn.schema import read_table
    from vpr_mcap.learn.train import TrainConfig, train, trainable_methods

    try:
        config = TrainConfig(kind=kind, C=c, max_depth=max_depth, max_iter=max_iter, learning_rate=learning_rate,
                             target_precision=target_precision)
    except ValueError as exc:
        raise InputError("--kind/--target-precision", str(exc)) from None
    table = read_table(features_file)
    names, lists = _split_names(features), _split_names(pair_lists)
    methods, skipped = ([method], {}) if method or not to_dir else trainable_methods(table, names)
    if not methods:
        raise InputError(features_file, f"no method has every feature {names} (each is null on every row of "
                                        f"{', '.join(skipped)})")
    for m, missing in skipped.items():
        ui.say(f"skipped {m}: no {', '.join(missing)} (null on every row)")
    ui.detail(f"  features {', '.join(names)}; {kind}, C {c}; pair lists {', '.join(lists) if lists else 'all'}; "
              f"methods {', '.join(m or '(the only one)' for m in methods)}")
    written, summaries = [], []
    rule = parse_rule(decision_rule) if decision_rule else None
    for model in [train(table, names, m, lists, config, features_file, name or "", rule) for m in methods]:
        target = output / f"{model.name}.json" if to_dir else output
        model.save(target)
        s = model.summary
        threshold = "" if model.threshold is None else (
            f", accepts {s['oof_accepted']} out of fold (precision "
            + ("-" if s["oof_precision_at_threshold"] is None else f"{100 * s['oof_precision_at_threshold']:.1f}")
            + f", recall {100 * s['oof_recall_at_threshold']:.1f})")
        ui.say(f"{model.name}: {s['n_positive']}+ / {s['n_negative']}- pairs, train AP "
               f"{100 * s['train_ap']:.1f}, R@100P {100 * s['train_r_at_100p']:.1f}{threshold} -> {target}")
        written.append(str(target))
        summaries.append({"method": model.method, "name": model.name, "path": str(target), **s})
    return {"written": written, "models": summaries, "skipped": skipped}


@command(app, "evaluate")
def evaluate_cmd(
    ui: Ui,
    features_file: Path = typer.Argument(..., help="pair-features Parquet file"),
    model: list[Path] = typer.Option([], "--model", help="model JSON file or folder of them (repeatable)"),
    output: Path = typer.Option(..., "-o", "--output", help="report folder (results.md/json, PR PNGs)"),
    pair_lists: str | None = _names_option(None, "comma-separated pair lists (default: all labelled)"),
) -> dict:
    """F1, AP and R@100P per method and pair list; scored by a model where one is given, else by n_matches."""
    ui.output(output, folder=True)
    from vpr_mcap.learn.evaluate import evaluate, write_report
    from vpr_mcap.learn.schema import read_table
    from vpr_mcap.verifier import load_verifier

    table = read_table(features_file)
    files = [f for p in model for f in (sorted(p.glob("*.json")) if p.is_dir() else [p])]
    models = {}
    for f in files:
        loaded = load_verifier(f)
        if loaded.name in models:
            raise InputError(f, f"a second model named {loaded.name!r}")
        models[loaded.name] = loaded
        ui.detail(f"  {loaded.name}: {loaded.kind} from {f}")
    evaluation = evaluate(table, models, pair_lists=_split_names(pair_lists), source=features_file)
    if not evaluation.results:
        raise InputError(features_file, "no labelled pairs to evaluate")
    written = write_report(evaluation, output)
    _show_tables(evaluation, ui)
    ui.say(f"report: {', '.join(str(p) for p in written)}")
    return {"written": [str(p) for p in written], **evaluation.as_dict()}


@command(app, "import-ee5346")
def import_ee5346_cmd(
    ui: Ui,
    data_dir: Path = typer.Argument(..., help="the EE5346 folder (pairs/, published_features/, external_counts/)"),
    output: Path = typer.Option(..., "-o", "--output", help="Parquet file to write"),
    scores: list[str] = typer.Option([], "--scores", help="a further per-pair score source NAME=FOLDER (its "
                                                          "<method>/<prefix><pair list file> files; repeatable)"),
) -> dict:
    """Import the EE5346 pair lists, the paper's features and per-pair scores into the pair-features schema."""
    ui.output(output)
    from vpr_mcap.importers import import_table, parse_score_sources
    from vpr_mcap.learn.schema import write_table

    lists: dict[str, int] = {}

    def listed(name: str, n: int) -> None:
        lists[name] = n
        ui.detail(f"{name}: {n} rows")

    table = import_table("ee5346", data_dir, {"scores": parse_score_sources(scores)}, listed)
    write_table(table, output)
    ui.say(f"wrote {table.num_rows} rows to {output}")
    return {"written": [str(output)], "rows": table.num_rows, "pair_lists": lists}


@command(app, "download-ee5346", overwrite=False)
def download_ee5346_cmd(
    ui: Ui,
    output: Path | None = typer.Option(None, "-o", "--output", help="folder (default: ~/.cache/vpr-mcap/ee5346)"),
    mirror: str | None = typer.Option(None, "--mirror", help="base URL laid out as pairs/, published_features/, "
                                                            "external_counts/ (default: the three public GitHub "
                                                            "repositories)"),
) -> dict:
    """Download the EE5346 pair lists, the paper's published features and the per-pair counts, each checked by its
    SHA-256.

    Idempotent, so no --overwrite: files whose SHA-256 matches are kept, the others fetched again."""
    from vpr_mcap.importers.ee5346_sources import FILES, ensure_ee5346

    if output is not None:
        check_output(output, overwrite=True, folder=True)  # a folder (not a file); its verified files stay
    folder, downloaded = ensure_ee5346(output, mirror)
    ui.say(f"{folder}: {len(FILES)} files verified, {downloaded} downloaded")
    return {"written": [str(folder / relative) for relative in FILES], "downloaded": downloaded}


@command(app, "reproduce-ee5346")
def reproduce_ee5346_cmd(
    ui: Ui,
    data_dir: Path | None = typer.Argument(None, help="the EE5346 folder (pairs/ and published_features/); "
                                                      "default: downloaded into ~/.cache/vpr-mcap/ee5346"),
    output: Path = typer.Option(..., "-o", "--output", help="folder for tables, PR figures and models"),
    protocol: str = typer.Option("paper", "--protocol",
                                 help="paper: SVMs trained on easy, tested on easy+diff; cross: train on one "
                                      "traversal's lists, test on the other's, plus a verifier chosen by CV"),
    c: float = typer.Option(1.0, "--C", callback=_positive("--C"), help="the paper SVMs' regularisation C (> 0)"),
) -> dict:
    """The published features under the paper's protocol or the cross-traversal one (docs/results.md)."""
    ui.output(output, folder=True)
    from vpr_mcap.importers import import_table
    from vpr_mcap.importers.ee5346_sources import ensure_ee5346
    from vpr_mcap.learn import protocol as protocols
    from vpr_mcap.learn.evaluate import write_report
    from vpr_mcap.learn.decision import write_rule_choices
    from vpr_mcap.learn.select import write_selection
    from vpr_mcap.learn.train import TrainConfig

    if protocol not in ("paper", "cross"):
        raise InputError("--protocol", f"must be paper or cross, not {protocol!r}")
    if data_dir is None:
        data_dir, _ = ensure_ee5346()
    ui.detail(f"  pair lists and published features from {data_dir}")
    table = import_table("ee5346", data_dir)
    cross = protocol == "cross"
    with ui.progress(f"reproduce ({protocol})") as progress:
        progress(f"{protocol} protocol", 0, None)
        result = protocols.run_protocol(
            table, protocols.EE5346_CROSS_SPLITS if cross else protocols.EE5346_SPLITS,
            features=protocols.EE5346_PAPER_FEATURES, config=TrainConfig(C=c), source=data_dir,
            verifiers=protocols.EE5346_VERIFIERS if cross else ())
        progress(f"{protocol} protocol", 1, 1)
    written = [model.save(output / "models" / f"{split}_{name}.json") for (split, name), model in result.models.items()]
    title = ("EE5346: cross-traversal protocol on the published features" if cross
             else "EE5346: the paper's protocol on its published features")
    written += write_report(result.evaluation, output, title=title)
    if result.selections:
        written += write_selection(result.selections, output)
    if result.rules:
        written += write_rule_choices(result.rules, output)
    _show_tables(result.evaluation, ui)
    ui.say(f"report: {', '.join(str(p) for p in written)}")
    return {"written": [str(p) for p in written], **result.evaluation.as_dict()}


# ---------------------------------------------------------------- entry point


def _error(text: str) -> None:
    """The one stderr line of a failed command."""
    _console(stderr=True).print(Text.assemble(("error:", "bold red"), " ", text), soft_wrap=True, highlight=False)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default: ``sys.argv[1:]``) and return the exit status (docs/cli.md)."""
    with signals_interrupt():
        try:
            status = app(args=argv, prog_name="vpr-mcap", standalone_mode=False)
        except Interrupted as exc:
            _error(f"interrupted by {exc.name}; the output being written was removed")
            return exc.exit_code
        except KeyboardInterrupt:  # raised by something other than our handler
            _error("interrupted; the output being written was removed")
            return EXIT_INTERRUPTED
        except typer.Exit as exc:
            return exc.exit_code
        except typer.TyperException as exc:  # usage errors: bad option, missing argument
            if type(exc).__name__ == "NoArgsIsHelpError":  # bare `vpr-mcap` or a group without a command
                _console(stderr=True).print(exc.format_message(), highlight=False, markup=False)
                return exc.exit_code
            ctx = getattr(exc, "ctx", None)
            hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
            _error(exc.format_message().replace("\n", " ") + hint)
            return exc.exit_code
        except typer.Abort:
            _error("aborted")
            return EXIT_INTERRUPTED
        except (InputError, OfflineError, WorkerLost) as exc:
            _error(str(exc))
            return EXIT_BAD_INPUT
        except OSError as exc:
            if exc.errno not in _ENVIRONMENT_ERRNOS:
                raise  # a bug: let the traceback show (exit status 1)
            _error(f"{exc.filename or ''}: {exc.strerror}".lstrip(": "))
            return EXIT_BAD_INPUT
    return status if isinstance(status, int) else 0


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())
