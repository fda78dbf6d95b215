"""The ``vpr-mcap`` command: each command parses its options, calls one library function and shows the result.

What all commands share (exit status, -q/-v/--json/--overwrite, progress, signals) is :mod:`vpr_mcap.cli_support`
(``docs/cli.md``); the options that set configuration fields, in groups, are :mod:`vpr_mcap.cli_options`.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path


def _interrupted_while_loading(signum: int, _frame: object) -> None:
    """A signal before the command has started, its modules still loading: the line and status a signal gets once
    it runs (:func:`vpr_mcap.cli_support.run_app`), not a traceback from inside an import."""
    sys.stderr.write(f"error: interrupted by {signal.Signals(signum).name}; the output being written was removed\n")
    sys.stderr.flush()
    os._exit(128 + signum)


def _guard_loading() -> None:
    """In the ``vpr-mcap`` process itself (its console script, or ``python -c`` importing this module to run it),
    SIGINT, SIGTERM and SIGHUP end it with one line while the rest of the command loads (seconds: torch, OpenCV);
    a program that imports this module keeps its own handlers."""
    if Path(sys.argv[0]).name not in ("vpr-mcap", "-c"):
        return
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None and signal.getsignal(sig) in (signal.SIG_DFL, signal.default_int_handler):
            signal.signal(sig, _interrupted_while_loading)


_guard_loading()  # before the imports below, which take the time

import typer

from vpr_mcap.choices import Protocol
from vpr_mcap.cli_options import (
    TOPIC_HELP,
    AnnotateOptions,
    ConvertOptions,
    DemoOptions,
    ExecutorOptions,
    ExportOptions,
    ReproduceOptions,
    SubmapOptions,
    SynthOptions,
    TrainOptions,
    VerifyOptions,
    ViewOptions,
    topics_given,
)
from vpr_mcap.cli_support import Ui, command, names_option, run_app, shown_size, split_names, table, topic_table
from vpr_mcap.memory import skip_exit_collections, tune_for_batch_job
from vpr_mcap.text import count
from vpr_mcap.timing import Timer

app = typer.Typer(
    name="vpr-mcap",
    help="Visual place recognition verification on robot drive logs stored as MCAP.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,
    rich_markup_mode=None,  # plain help: flags shown as flags, nothing boxed or wrapped in a pipe
    context_settings={"max_content_width": 120},
)


def _version(value: bool) -> None:
    if value:
        from vpr_mcap import __version__

        typer.echo(f"vpr-mcap {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", is_eager=True, callback=_version,
                                 help="print the version and exit"),
) -> None:
    """Visual place recognition verification on robot drive logs stored as MCAP."""


@command(app, "synth")
def synth_cmd(
    ui: Ui,
    out_dir: Path = typer.Option(..., "-o", "--output", help="folder to write the traversal folder into (named by its "
                                                            "start time)"),
    options: SynthOptions = SynthOptions(),
) -> dict:
    """Write a synthetic RobotCar traversal (images, LMS, LD-MRS, INS, models, extrinsics, ground truth)."""
    from vpr_mcap.io.synthesizers import synthesizer

    cfg, street = options.config(), synthesizer()
    ui.output(street.target(out_dir, cfg), folder=True, inputs=())
    with ui.bar("synth") as update, Timer() as timer:
        folder = street.write(out_dir, cfg, update, ui.overwrite)
    ui.say(f"wrote {folder} ({count(cfg.frames, 'frame')}, {cfg.condition})")
    ui.detail(f"  seed {cfg.seed}, world seed {cfg.world_seed}, {shown_size(cfg.image_size)}, {cfg.camera_hz} Hz, "
              f"{cfg.speed} m/s, {timer.seconds:.1f} s")
    return {"written": [str(folder)], "frames": cfg.frames, "condition": cfg.condition, "seconds": timer.seconds}


@command(app, "convert")
def convert_cmd(
    ui: Ui,
    source: Path = typer.Argument(..., help="dataset folder, e.g. a RobotCar traversal"),
    output: Path = typer.Option(..., "-o", "--output", help="MCAP file to write"),
    converter: str | None = typer.Option(None, help="converter plugin (default: the first that recognises SOURCE)"),
    options: ConvertOptions = ConvertOptions(),
) -> dict:
    """Pack a dataset folder into one MCAP file (written atomically)."""
    from vpr_mcap.io.plugins import convert

    config = options.config()
    ui.output(output, inputs=[source])
    with ui.bar("convert") as update, Timer() as timer:
        report = convert(source, output, config, converter, update)
    ui.say(report.summary(output, timer.seconds))
    ui.detail("\n".join(f"  {topic}: {n}" for topic, n in sorted(report.messages.items())))
    return {"written": [str(output)], "bytes": output.stat().st_size, **report.as_dict(), "seconds": timer.seconds}


@command(app, "info", writes=False, reads_mcap=True)
def info_cmd(ui: Ui, path: Path = typer.Argument(..., help="MCAP file or rosbag2 folder"),
             topic: list[str] | None = typer.Option(None, "--topic", metavar="ROLE=TOPIC", help=TOPIC_HELP)) -> dict:
    """Topics, schemas, message counts, rates, time range and metadata of a drive (its CRCs checked), and the topic
    each role would take and why."""
    from vpr_mcap.io.info import describe_drive

    info = describe_drive(path, topics_given(topic))
    if not ui.json:
        ui.result(*info.lines(topic_table))
    return info.to_dict()


@command(app, "plugins", writes=False)
def plugins_cmd(ui: Ui) -> dict:
    """Installed plugins: converters, synthesizers, importers, processors, extractors, matchers, detectors, methods."""
    from vpr_mcap import registry
    from vpr_mcap.matching.methods import METHODS

    rows = registry.installed()  # a broken or clashing plugin is a row that says so
    for problem in registry.clashes():
        ui.say(f"warning: {problem}")
    methods = {name: f"{spec.extractor} + {spec.matcher}" for name, spec in METHODS.items()}
    if not ui.json:
        ui.result(table(("kind", "name", "distribution", "options"),
                        [(r["kind"], r["name"], r["distribution"], r["options"]) for r in rows]),
                  "methods (--matcher NAME): " + "; ".join(f"{n} = {m}" for n, m in methods.items()))
    return {"plugins": rows, "methods": methods}


@command(app, "submap", reads_mcap=True, reads_messages=True)
def submap_cmd(
    ui: Ui,
    drive: Path = typer.Argument(..., help="drive: an MCAP file or a rosbag2 folder"),
    output: Path = typer.Option(..., "-o", "--output", help="output MCAP: the input plus /vpr/submap"),
    every: int = typer.Option(1, "--every", min=1, help="publish the submap of every N-th camera frame"),
    options: SubmapOptions = SubmapOptions(),
) -> dict:
    """Add the rolling LiDAR submap of selected frames (a point cloud in the camera frame) on /vpr/submap."""
    from vpr_mcap.processors.submap import add_submap

    cfg = options.config()
    ui.output(output, inputs=[drive])
    with ui.bar("submap") as update:  # progress in seconds of log time
        report = add_submap(drive, output, cfg, every, update, ui.problems(), options.topics())
    ui.say(report.summary())
    ui.detail(f"  radius {cfg.submap_radius_m} m, smoothing {cfg.smoothing}, every {every} frame(s); "
              f"{report.seconds:.2f} s")
    return {"written": [str(output)], "submaps": report.submaps, "input_messages": report.input_messages,
            "seconds": report.seconds, "problems": report.problems.record()}


@command(app, "annotate", reads_mcap=True, reads_messages=True)
def annotate_cmd(
    ui: Ui,
    drive: Path = typer.Argument(..., help="query drive: an MCAP file (vpr-mcap convert, any ROS 2 / ROS 1 / Foxglove "
                                           "log) or a rosbag2 folder"),
    output: Path = typer.Option(..., "-o", "--output", help="annotated MCAP to write (e.g. drive.vpr.mcap)"),
    reference: Path | None = typer.Option(None, "--reference", help="reference drive (default: DRIVE, revisits)"),
    pairs: Path | None = typer.Option(None, "--pairs", help="pair list (CSV or EE5346 text; default: automatic)"),
    options: AnnotateOptions = AnnotateOptions(),
    execution: ExecutorOptions = ExecutorOptions(),
) -> dict:
    """Match, filter, ICP and score pairs; write matches, boxes, pair images and pair features (docs/annotate.md)."""
    ui.output(output, inputs=[drive, reference, pairs, options.model, options.config_file, options.config_from])
    from vpr_mcap.annotate import annotate, make_executor

    config, executor = options.config(), execution.config()
    with ui.progress("annotate") as progress, make_executor(executor) as passes:
        report = annotate(drive, output, reference, pairs, options.model, config, progress, executor=passes,
                          problems=ui.problems())
    ui.say(report.summary())
    ui.detail(report.details())
    return {"written": [str(output)], **report.as_dict()}


@command(app, "verify", writes=False, reads_mcap=True)
def verify_cmd(
    ui: Ui,
    query: str = typer.Argument(..., help="query frame: an image file (with --K) or DRIVE.mcap@LOG_TIME_NS"),
    reference: str = typer.Argument(..., help="reference frame, as the query"),
    model: Path = typer.Option(..., "--model", help="verifier JSON, or a folder of them ('vpr-mcap train')"),
    method: str | None = typer.Option(None, "--method", help="the model of this method variant in a --model folder "
                                                             "(e.g. sift+icp+yolo+ransac)"),
    intrinsics: str | None = typer.Option(None, "--K", help="fx,fy,cx,cy of both image files, or a file (.npy 3x3, "
                                                            "or text of 4 or 9 numbers)"),
    intrinsics_r: str | None = typer.Option(None, "--K-r", help="the reference image's, when it differs"),
    points_q: Path | None = typer.Option(None, "--points-q", help="query LiDAR points: .npy (N, 3) metres, optical "
                                                                  "frame (x right, y down, z forward)"),
    points_r: Path | None = typer.Option(None, "--points-r", help="reference LiDAR points, as --points-q"),
    depth_q: Path | None = typer.Option(None, "--depth-q", help="query depth image: 16-bit PNG of mm, or .npy metres"),
    depth_r: Path | None = typer.Option(None, "--depth-r", help="reference depth image, as --depth-q"),
    bonnet_rows: int = typer.Option(0, "--bonnet-rows", min=0, help="bottom rows of the image files to cut (a "
                                                                    "vehicle's bonnet)"),
    options: VerifyOptions = VerifyOptions(),
) -> dict:
    """Verify one pair of frames: decision, probability, match counts, ICP pose (docs/api.md; --json for all)."""
    from vpr_mcap.api.files import FrameFiles, verify_files

    verdict = verify_files(FrameFiles(query, intrinsics, points_q, depth_q, bonnet_rows),
                           FrameFiles(reference, intrinsics_r or intrinsics, points_r, depth_r, bonnet_rows),
                           model, method, options.config())
    if not ui.json:
        ui.result(verdict.line())
    return verdict.as_dict()


@command(app, "score", reads_mcap=True, reads_messages=True)
def score_cmd(
    ui: Ui,
    annotated: Path = typer.Argument(..., help="annotated file (*.vpr.mcap from 'vpr-mcap annotate')"),
    model: Path = typer.Option(..., "--model", help="verifier JSON ('vpr-mcap train') to score each pair with"),
    output: Path = typer.Option(..., "-o", "--output", help="the scored copy to write (e.g. drive.scored.vpr.mcap)"),
) -> dict:
    """Score the pairs of an annotated file with a model, without matching them again: a copy whose pair features
    and /vpr/matches legend carry the model's decision (docs/annotate.md)."""
    from vpr_mcap.score import score_file

    ui.output(output, inputs=[annotated, model])
    with ui.bar("score") as update:  # progress in seconds of log time
        report = score_file(annotated, model, output, update, ui.problems())
    ui.say(report.summary())
    ui.detail(report.details())
    return {"written": [str(output)], **report.as_dict()}


@command(app, "batch", reads_mcap=True, reads_messages=True)
def batch_cmd(
    ui: Ui,
    manifest: Path = typer.Argument(..., help="CSV with a header: query,reference,pairs,output (one annotate job per "
                                              "row; reference and pairs may be empty)"),
    output: Path | None = typer.Option(None, "-o", "--output", help="folder for the rows' relative outputs (default: "
                                                                    "the manifest's folder)"),
    options: AnnotateOptions = AnnotateOptions(),
    execution: ExecutorOptions = ExecutorOptions(),
) -> dict:
    """Annotate every row of a manifest (one MCAP each, atomically); finished rows are skipped (docs/annotate.md).

    Idempotent: an output made from the same inputs and settings is kept; one made otherwise is refused
    unless --overwrite. A row that fails leaves no output; the others go on, and the exit status is 2."""
    from vpr_mcap.annotate.batch import as_dict, outcome, read_manifest, run_batch
    from vpr_mcap.annotate.executor_choice import make_executor

    config, executor = options.config(), execution.config()
    ui.output(output or manifest.parent, container=True, inputs=())  # a folder; its finished outputs stay
    rows = read_manifest(manifest, output, [options.model, options.config_file, options.config_from])
    with ui.progress("batch") as progress, make_executor(executor) as passes:
        results = run_batch(rows, config, options.model, passes, ui.overwrite, progress, ui.strict)
    for r in results:  # a finished row is said with --verbose only
        (ui.detail if r.status == "skipped" else ui.say)(r.summary(manifest))
    line, failed = outcome(manifest, results)
    ui.say(line)
    if failed:
        raise failed
    return as_dict(results)


@command(app, "demo")
def demo_cmd(
    ui: Ui,
    out: Path = typer.Option(Path("vpr-mcap-demo"), "-o", "--output", help="folder for drives, annotated MCAP, models, "
                                                                          "report"),
    options: DemoOptions = DemoOptions(),
) -> dict:
    """Synthesise day + night drives, convert, annotate, export, train, evaluate; print the table."""
    from vpr_mcap.demo import run_demo
    from vpr_mcap.learn.report import evaluation_tables, feature_summary_table

    demo = options.config()
    ui.output(out, folder=True, inputs=())
    with ui.progress("demo") as progress, Timer() as timer:
        result = run_demo(out, demo, progress)
    ui.show(*evaluation_tables(result.evaluation), feature_summary_table(result.feature_summary))
    ui.say(result.summary(timer.seconds))
    return result.as_dict()


@command(app, "export", reads_mcap=True, reads_messages=True)
def export_cmd(
    ui: Ui,
    inputs: list[Path] = typer.Argument(..., help="annotated files (*.vpr.mcap)"),
    output: Path = typer.Option(..., "-o", "--output", help="Parquet file to write"),
    options: ExportOptions = ExportOptions(),
) -> dict:
    """Write one Parquet row per pair and method variant from /vpr/pair_features (docs/learn.md)."""
    from vpr_mcap.learn.export import export

    config = options.config()
    ui.output(output, inputs=inputs)
    problems = ui.problems()
    with ui.bar("export") as update:
        table = export(inputs, output, config, lambda path, n: (update(inputs.index(path) + 1, len(inputs)),
                                                                ui.detail(f"  {path}: {count(n, 'pair')}")), problems)
    ui.say(f"wrote {count(table.num_rows, 'row')} to {output}; {problems.summary()}")
    return {"written": [str(output)], "rows": table.num_rows, "inputs": [str(p) for p in inputs],
            "problems": problems.record()}


@command(app, "view", reads_mcap=True, reads_messages=True)
def view_cmd(
    ui: Ui,
    drive: Path = typer.Argument(..., help="MCAP file, annotated (*.vpr.mcap) or not"),
    output: Path = typer.Option(..., "-o", "--output", help="Rerun recording to write (.rrd)"),
    foxglove_layout: Path | None = typer.Option(None, "--foxglove-layout", help="also write the Foxglove layout of "
                                                "the same panels for this log's topics (.json)"),
    options: ViewOptions = ViewOptions(),
) -> dict:
    """Write a Rerun recording: images, match fates, boxes, submap, poses, pair features (docs/view.md)."""
    from vpr_mcap.view import rrd_writer
    from vpr_mcap.view.layout import write_foxglove_layout

    write_rrd = rrd_writer()  # a MissingExtra without the Rerun SDK

    config = options.config()
    ui.output(output, inputs=[drive])
    if foxglove_layout is not None:
        ui.output(foxglove_layout, inputs=[drive, output])
    with ui.bar("view (messages)") as update:
        report = write_rrd(drive, output, config, lambda n: update(n, None), ui.problems())
    ui.say(report.summary())
    if foxglove_layout is not None:
        write_foxglove_layout(foxglove_layout, report.arrangement)
        ui.say(f"wrote {foxglove_layout}: in Foxglove, Layouts > Import from file")
    written = [str(output), *([str(foxglove_layout)] if foxglove_layout else [])]
    return {"written": written, "messages": report.messages, "entities": report.entities,
            "skipped_topics": report.skipped, "seconds": report.seconds, "problems": report.problems.record()}


@command(app, "train")
def train_cmd(
    ui: Ui,
    features_file: Path = typer.Argument(..., help="pair-features Parquet file"),
    output: Path = typer.Option(..., "-o", "--output", help="model.json, or a folder for one model per method"),
    features: str | None = names_option(None, "comma-separated features: column, log1p(column), column/column, "
                                              "icp_failed (default: the paper's n_matches, sum_euler_deg, norm_t_m)"),
    method: str | None = typer.Option(None, help="method to train (default: the only one / all, for a folder)"),
    pair_lists: str | None = names_option(None, "comma-separated pair lists to train on (default: all)"),
    name: str | None = typer.Option(None, "--name", help="what tables call the model (default: its method)"),
    options: TrainOptions = TrainOptions(),
) -> dict:
    """Train a verifier (default: the paper's linear SVM), calibrate it, choose its accept threshold; save as JSON."""
    from vpr_mcap.learn.report import trained_line
    from vpr_mcap.learn.train import DEFAULT_FEATURES, to_folder, train_models

    config = options.config()
    ui.output(output, folder=to_folder(output), inputs=[features_file])
    chosen = split_names(features) or list(DEFAULT_FEATURES)
    trained = train_models(features_file, output, chosen, method, split_names(pair_lists), config, name or "",
                           options.rule())
    for line in trained.skip_lines:
        ui.say(line)
    ui.detail(f"  features {', '.join(chosen)}; {config.describe()}; pair lists {pair_lists or 'all'}; methods "
              + ", ".join(m.method for m, _ in trained.saved))
    for model, path in trained.saved:
        ui.say(trained_line(model, path))
    return trained.as_dict()


@command(app, "evaluate")
def evaluate_cmd(
    ui: Ui,
    features_file: Path = typer.Argument(..., help="pair-features Parquet file"),
    model: list[Path] = typer.Option([], "--model", help="model JSON file or folder of them (repeatable)"),
    output: Path = typer.Option(..., "-o", "--output", help="report folder (results.md/json, PR PNGs)"),
    pair_lists: str | None = names_option(None, "comma-separated pair lists (default: all labelled)"),
    in_sample: bool = typer.Option(False, "--in-sample", help="score a model on pairs it was trained on too, the "
                                                              "columns marked in-sample (refused without it)"),
) -> dict:
    """F1, AP and R@100P per method and pair list, scored by a model where one is given (never on the pairs it was
    trained on without --in-sample; a list split by train --holdout on its held-out part), else by n_matches."""
    ui.output(output, folder=True, inputs=[features_file, *model])
    from vpr_mcap.learn.evaluate import evaluate_files
    from vpr_mcap.learn.report import evaluation_tables, sample_size_notes

    report = evaluate_files(features_file, model, output, split_names(pair_lists),
                            "label" if in_sample else "refuse")
    for loaded, source in report.models.values():
        ui.detail(f"  {loaded.name}: {loaded.kind} from {source}")
    ui.show(*evaluation_tables(report.evaluation))
    for note in sample_size_notes(report.evaluation):
        ui.say(f"warning: {note}")
    ui.say(f"report: {', '.join(str(p) for p in report.written)}")
    return {"written": [str(p) for p in report.written], **report.evaluation.as_dict()}


@command(app, "import-ee5346")
def import_ee5346_cmd(
    ui: Ui,
    data_dir: Path = typer.Argument(..., help="the EE5346 folder (pairs/, published_features/, external_counts/)"),
    output: Path = typer.Option(..., "-o", "--output", help="Parquet file to write"),
    scores: list[str] = typer.Option([], "--scores", help="a further per-pair score source NAME=FOLDER (its "
                                                          "<method>/<prefix><pair list file> files; repeatable)"),
) -> dict:
    """Import the EE5346 pair lists, the paper's features and per-pair scores into the pair-features schema."""
    from vpr_mcap.importers import import_table, parse_score_sources
    from vpr_mcap.learn.schema import write_table

    sources = parse_score_sources(scores)
    ui.output(output, inputs=[data_dir, *map(Path, sources.values())])
    lists: dict[str, int] = {}
    rows = import_table("ee5346", data_dir, {"scores": sources},
                        lambda name, n: (lists.update({name: n}), ui.detail(f"{name}: {count(n, 'row')}")))
    write_table(rows, output)
    ui.say(f"wrote {count(rows.num_rows, 'row')} to {output}")
    return {"written": [str(output)], "rows": rows.num_rows, "pair_lists": lists}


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
    from vpr_mcap.importers.ee5346_sources import FILES, default_ee5346_dir, ensure_ee5346, local_mirror

    # a folder (not a file); its verified files stay
    ui.output(output or default_ee5346_dir(), container=True, inputs=[local_mirror(mirror)])
    folder, downloaded = ensure_ee5346(output, mirror)
    ui.say(f"{folder}: {count(len(FILES), 'file')} verified, {downloaded} downloaded")
    return {"written": [str(folder / relative) for relative in FILES], "downloaded": downloaded}


@command(app, "reproduce-ee5346")
def reproduce_ee5346_cmd(
    ui: Ui,
    data_dir: Path | None = typer.Argument(None, help="the EE5346 folder (pairs/ and published_features/); "
                                                      "default: downloaded into ~/.cache/vpr-mcap/ee5346"),
    output: Path = typer.Option(..., "-o", "--output", help="folder for tables, PR figures and models"),
    options: ReproduceOptions = ReproduceOptions(),
) -> dict:
    """The published features under the paper's protocol or the cross-traversal one (docs/results.md)."""
    from vpr_mcap.importers import import_table
    from vpr_mcap.importers.ee5346_sources import default_ee5346_dir, ensure_ee5346
    from vpr_mcap.learn.protocol import reproduce_ee5346
    from vpr_mcap.learn.report import evaluation_tables

    config = options.config()
    ui.output(output, folder=True, inputs=[data_dir or default_ee5346_dir()])
    folder = data_dir if data_dir is not None else ensure_ee5346()[0]
    ui.detail(f"  pair lists and published features from {folder}")
    with ui.progress(f"reproduce ({options.protocol})") as progress:
        result = reproduce_ee5346(import_table("ee5346", folder), output, Protocol(options.protocol), config, folder,
                                  progress)
    ui.show(*evaluation_tables(result.evaluation))
    ui.say(f"report: {', '.join(str(p) for p in result.written)}")
    return {"written": [str(p) for p in result.written], **result.evaluation.as_dict()}


def main(argv: list[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default: ``sys.argv[1:]``) and return the exit status (docs/cli.md)."""
    return run_app(app, argv)


def run() -> None:
    """Console-script entry point: the command in a process with a batch job's memory settings
    (:mod:`vpr_mcap.memory`)."""
    tune_for_batch_job()
    status = main()
    skip_exit_collections()
    sys.exit(status)
