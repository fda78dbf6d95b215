"""The ``vpr-mcap`` command. Thin: parse arguments, call the library, show progress.

Each command lives in the section of its layer below; library code never prints. Errors the user can
fix (:class:`~vpr_mcap.errors.InputError`, :class:`~vpr_mcap.errors.OfflineError`) become one line on
stderr and exit status 2.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import typer
from rich.console import Console

from vpr_mcap.errors import InputError, OfflineError

app = typer.Typer(
    name="vpr-mcap",
    help="Visual place recognition verification on robot drive logs stored as MCAP.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
console = Console(stderr=True)

EXIT_BAD_INPUT = 2
SMOOTHING_HELP = ("INS smoothing under the LiDAR submap: fixed_lag (streaming, 1-2 s behind), rts (offline, "
                  "one more pass over the poses) or none (raw INS)")


@app.callback()
def _root() -> None:
    """Visual place recognition verification on robot drive logs stored as MCAP."""


@contextlib.contextmanager
def _progress_bar(label: str, total: int | None = None) -> Iterator[Callable[[int, int | None], None]]:
    """A transient rich bar on stderr; yields ``update(done, total)`` for the library's progress callback."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task(label, total=total)
        yield lambda done, total=None: bar.update(task, completed=done, total=total)


# ---------------------------------------------------------------- synth / convert / info (issue 2)


def _image_size(value: str) -> tuple[int, int]:
    """Parse ``WxH`` (e.g. 320x240)."""
    try:
        w, h = (int(p) for p in value.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"expected WxH, e.g. 320x240, not {value!r}") from None
    return w, h


@app.command("synth")
def synth_cmd(
    out_dir: Path = typer.Argument(..., help="folder to write the traversal folder into"),
    frames: int = typer.Option(20, help="camera frames"),
    condition: str = typer.Option("day", help="day or night"),
    lateral_offset: float = typer.Option(0.0, "--lateral-offset", help="metres right of the usual driving line"),
    seed: int = typer.Option(0, help="traversal seed: INS noise, parked cars, start time, speed"),
    world_seed: int = typer.Option(0, "--world-seed", help="street seed (same for traversals of one place)"),
    image_size: str = typer.Option("320x240", "--image-size", help="WxH; the published 1280x960 intrinsics are scaled"),
    camera_hz: float = typer.Option(4.0, "--camera-hz", help="camera frame rate"),
    speed: float = typer.Option(8.0, help="mean speed, m/s"),
    start_m: float = typer.Option(0.0, "--start-m", help="along-street position of the first frame, metres"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing traversal folder"),
) -> None:
    """Write a synthetic RobotCar traversal (images, LMS, LD-MRS, INS, models, extrinsics, ground truth)."""
    from converters.synthetic import SynthConfig, write_traversal

    try:
        cfg = SynthConfig(
            frames=frames, condition=condition, lateral_offset=lateral_offset, seed=seed, world_seed=world_seed,
            image_size=_image_size(image_size), camera_hz=camera_hz, speed=speed, start_m=start_m,
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    with _progress_bar("synth", frames) as update:
        folder = write_traversal(out_dir, cfg, update, overwrite)
    console.print(f"wrote {folder} ({frames} frames, {condition})", highlight=False)


@app.command("convert")
def convert_cmd(
    source: Path = typer.Argument(..., help="dataset folder, e.g. a RobotCar traversal"),
    output: Path = typer.Option(..., "-o", "--output", help="MCAP file to write"),
    sensors: str | None = typer.Option(None, help="comma-separated sensors (default: all present), e.g. stereo_centre,lms_front,ins"),
    start: float | None = typer.Option(None, help="window start, seconds after the first record"),
    end: float | None = typer.Option(None, help="window end (exclusive), seconds after the first record"),
    undistort: bool = typer.Option(False, "--undistort", help="undistort images with the models' LUT"),
    crop_bottom: int = typer.Option(0, "--crop-bottom", help="image rows to remove at the bottom (bonnet; GV-Bench: 160)"),
    lossless: bool = typer.Option(False, "--lossless", help="store png instead of jpeg images"),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="skip bad records, list them at the end"),
    converter: str | None = typer.Option(None, help="converter plugin name (default: the first that recognises SOURCE)"),
    workers: int = typer.Option(0, help="threads decoding images ahead of the writer (0: one per CPU, 2 to 4; 1: none)"),
) -> None:
    """Pack a dataset folder into one MCAP file (written atomically)."""
    from vpr_mcap.io.plugins import ConvertConfig, convert

    config = ConvertConfig(
        sensors=tuple(s.strip() for s in sensors.split(",") if s.strip()) if sensors else None,
        start_s=start, end_s=end, undistort=undistort, crop_bottom=crop_bottom,
        lossless=lossless, skip_bad=skip_bad, workers=workers,
    )
    with _progress_bar("convert") as update:
        report = convert(source, output, config, converter, update)
    written = sum(report.messages.values())
    span = (report.end_ns - report.start_ns) / 1e9 if report.start_ns is not None else 0.0
    console.print(f"wrote {output}: {written} messages on {len(report.messages)} topics, {span:.1f} s", highlight=False)
    if report.skipped:
        console.print(f"skipped {len(report.skipped)} bad record(s):", highlight=False)
        for line in report.skipped:
            console.print(f"  {line}", highlight=False, soft_wrap=True)


@app.command("info")
def info_cmd(
    path: Path = typer.Argument(..., help="MCAP file"),
    as_json: bool = typer.Option(False, "--json", help="print machine-readable JSON"),
) -> None:
    """Topics, schemas, message counts, rates, time range and metadata of an MCAP file."""
    import json

    from rich.table import Table

    from vpr_mcap.io.info import describe

    info = describe(path)
    if as_json:
        typer.echo(json.dumps(info.to_dict(), indent=2))
        return
    out = Console(width=max(Console().width, 120))
    out.print(f"{info.path}: {info.size_bytes / 1e6:.1f} MB, {info.messages} messages in {info.chunks} chunks, "
              f"{info.duration_s:.2f} s [{info.start_ns} .. {info.end_ns}] ns, library {info.library!r}", highlight=False)
    table = Table("topic", "schema", "messages", "rate (Hz)")
    for ch in info.channels:
        table.add_row(ch.topic, ch.schema, str(ch.messages), f"{ch.rate_hz:.2f}")
    out.print(table)
    for name, data in info.metadata.items():
        out.print(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in data.items()), highlight=False, soft_wrap=True)


@app.command("plugins")
def plugins_cmd(
    as_json: bool = typer.Option(False, "--json", help="print machine-readable JSON"),
) -> None:
    """Installed plugins: converters, processors, extractors, matchers, detectors (and named methods)."""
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
    out = Console(width=max(Console().width, 120))
    table = Table("kind", "name", "distribution", "options")
    for r in rows:
        table.add_row(r["kind"], r["name"], r["distribution"], r["options"])
    out.print(table)
    out.print("methods (--matcher NAME): " + "; ".join(f"{n} = {m}" for n, m in methods.items()), highlight=False)


# ---------------------------------------------------------------- geometry (issue 3)


@app.command("submap")
def submap_cmd(
    drive: Path = typer.Argument(..., help="drive MCAP written by `vpr-mcap convert`"),
    output: Path = typer.Option(..., "-o", "--output", help="output MCAP: the input plus /vpr/submap"),
    every: int = typer.Option(1, "--every", help="publish the submap of every N-th camera frame"),
    radius: float = typer.Option(20.0, "--radius", help="LMS-front scans within this distance along the path, m"),
    smoothing: str = typer.Option("fixed_lag", "--smoothing", help=SMOOTHING_HELP),
) -> None:
    """Add the rolling LMS-front submap of selected frames (foxglove.PointCloud, camera frame) on /vpr/submap."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from vpr_mcap.io.reader import open_reader, require_topics
    from vpr_mcap.io.sync import SyncConfig, rts_track
    from vpr_mcap.processors.runner import run_processors
    from vpr_mcap.processors.submap import SubmapProcessor

    try:
        cfg = SyncConfig(submap_radius_m=radius, smoothing=smoothing)
        track = rts_track(drive, cfg) if smoothing == "rts" else None
        processor = SubmapProcessor(cfg, every=every, rts_track=track)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    require_topics(drive, processor.topics, "the submap")
    with open_reader(drive) as reader:
        summary = reader.get_summary()
        stats = summary.statistics if summary else None
    start, end = (stats.message_start_time, stats.message_end_time) if stats else (0, 0)
    columns = (TextColumn("submap"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task("submap", total=max(end - start, 1))
        report = run_processors(drive, output, [processor], progress=lambda t: bar.update(task, completed=t - start))
    n = report.emitted.get(processor.topic, 0)
    console.print(f"wrote {output}: {n} submaps on {processor.topic}, {report.read} input messages copied", highlight=False)


# ---------------------------------------------------------------- matching (issue 4)


# ---------------------------------------------------------------- annotate / export / train / evaluate / demo (issue 5)


def _split_names(value: str | None) -> list[str] | None:
    return [v.strip() for v in value.split(",") if v.strip()] if value else None


class _StepBars:
    """A rich Progress with one bar per named step; called as ``progress(step, done, total)``."""

    def __init__(self, bar) -> None:
        self.bar, self.tasks = bar, {}

    def __call__(self, step: str, done: int, total: int | None) -> None:
        if step not in self.tasks:
            self.tasks[step] = self.bar.add_task(step, total=total)
        self.bar.update(self.tasks[step], completed=done, total=total)


def _step_progress():
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    columns = (TextColumn("{task.description:<24}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TimeRemainingColumn())
    return Progress(*columns, console=console, transient=True)


@app.command("annotate")
def annotate_cmd(
    drive: Path = typer.Argument(..., help="query drive (MCAP from 'vpr-mcap convert')"),
    output: Path = typer.Option(..., "-o", "--output", help="annotated MCAP to write (e.g. drive.vpr.mcap)"),
    reference: Path | None = typer.Option(None, "--reference", help="reference drive (default: DRIVE itself, revisits)"),
    pairs: Path | None = typer.Option(None, "--pairs", help="pair list (CSV or EE5346 text); default: automatic from INS"),
    model: Path | None = typer.Option(None, "--model", help="SVM model JSON ('vpr-mcap train') to score each pair"),
    matcher: str = typer.Option("auto", "--matcher", help="matcher name (auto: the best one available offline)"),
    positive_radius: float = typer.Option(5.0, "--positive-radius", help="label 1 at most this INS distance (m)"),
    negative_radius: float = typer.Option(20.0, "--negative-radius", help="label 0 at least this INS distance (m)"),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help="per-frame cache (default ~/.cache/vpr-mcap/frames)"),
    max_pairs: int | None = typer.Option(None, "--max-pairs", help="keep a seeded random subset of this many pairs"),
    max_side: int | None = typer.Option(None, "--max-side", help="resize frames so the longer side is at most this"),
    seed: int = typer.Option(0, help="seed of the automatic pair draw"),
    smoothing: str = typer.Option("fixed_lag", "--smoothing", help=SMOOTHING_HELP),
) -> None:
    """Match, filter, ICP and score pairs; write matches, boxes, pair images and pair features (docs/annotate.md)."""
    from vpr_mcap.annotate import AnnotateConfig, PairSelectionConfig, annotate
    from vpr_mcap.io.sync import SyncConfig
    from vpr_mcap.matching import MatchingConfig

    try:
        selection = PairSelectionConfig(positive_radius_m=positive_radius, negative_radius_m=negative_radius,
                                        max_pairs=max_pairs, seed=seed)
    except ValueError as exc:
        raise InputError("--positive-radius/--negative-radius", str(exc)) from None
    try:
        sync = SyncConfig(smoothing=smoothing)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    config = AnnotateConfig(matching=MatchingConfig(matcher=matcher, max_side=max_side), pairs=selection,
                            cache_dir=cache_dir, sync=sync)
    with _step_progress() as bar:
        report = annotate(drive, output, reference, pairs, model, config, _StepBars(bar))
    s = report.seconds
    console.print(f"wrote {output}: {report.n_pairs} pairs ({report.n_positive}+ / {report.n_negative}-) with "
                  f"{report.method}, {report.n_frames} frames ({report.extractions} extracted, "
                  f"{report.cache_hits} cache hits); frames {s['frames']:.1f} s, pairs {s['pairs']:.1f} s "
                  f"({report.pairs_per_s:.1f} pairs/s)", highlight=False)


def _column_names(methods: list[str]) -> tuple[str, list[str]]:
    """Short column names for a terminal: ``(matcher, ["count", "+icp", ...])`` when every method is one
    matcher's variant (``M``, ``M+icp``, ...), else ``("", methods)``."""
    base = min(methods, key=len)
    if len(methods) > 1 and all(m == base or m.startswith(base + "+") for m in methods):
        return base, ["count" if m == base else m[len(base):] for m in methods]
    return "", methods


def _print_tables(evaluation, out: Console) -> None:
    """One rich table per pair list: rows F1/AP/R@100P in percent, one column per method."""
    from rich.table import Table

    from vpr_mcap.learn.evaluate import as_percent_rows

    for pair_list, rows in evaluation.results.items():
        matcher, names = _column_names([r.method for r in rows])
        svm = [name for name, r in zip(names, rows) if r.scored_by == "svm"]
        counts = [name for name, r in zip(names, rows) if r.scored_by != "svm"]
        title = f"{pair_list} ({rows[0].scores.n_positive}+ / {rows[0].scores.n_negative}-), percent"
        caption = "; ".join(part for part in (f"{', '.join(svm)}: SVM decision value" if svm else "",
                                               f"{', '.join(counts)}: match count" if counts else "") if part)
        table = Table(title=title + (f", {matcher}" if matcher else ""), caption=caption)
        table.add_column("")
        for name in names:
            table.add_column(name, justify="right", overflow="fold")
        for name, values in as_percent_rows(rows):
            table.add_row(name, *values)
        out.print(table)


@app.command("demo")
def demo_cmd(
    out: Path = typer.Option(Path("vpr-mcap-demo"), "--out", help="folder for drives, annotated MCAP, models, report"),
    frames: int = typer.Option(50, "--frames", help="camera frames per synthetic traversal (2 m apart)"),
    image_size: str = typer.Option("320x240", "--image-size", help="WxH of the synthetic camera"),
    matcher: str = typer.Option("auto", "--matcher", help="matcher name (auto: the best one available offline)"),
) -> None:
    """Synthesise day + night drives, convert, annotate, export, train, evaluate; print the table."""
    import time

    from vpr_mcap.demo import DemoConfig, run_demo

    w, h = _image_size(image_size)
    start = time.perf_counter()
    with _step_progress() as bar:
        result = run_demo(out, DemoConfig(frames=frames, image_size=(w, h), matcher=matcher), _StepBars(bar))
    _print_tables(result.evaluation, Console())
    if result.raw_ins_annotated is not None:
        console.print("3-D points from the fixed-lag-smoothed INS (annotate's default); @raw-ins: the same pairs and "
                      "matches with raw INS (--smoothing none)", highlight=False)
    a = result.annotate_report
    console.print(f"{a.n_pairs} pairs ({a.n_positive}+ / {a.n_negative}-) with {a.method}; SVMs trained on the "
                  f"first half of the street, evaluated on the rest; {time.perf_counter() - start:.0f} s in all ("
                  + ", ".join(f"{k} {v:.0f} s" for k, v in result.seconds.items())
                  + f"; annotate {a.pairs_per_s:.2f} pairs/s)", highlight=False)
    console.print(f"annotated MCAP: {result.annotated}  (open in Foxglove with docs/foxglove-layout.json)", highlight=False)
    console.print(f"PR figure:      {result.pr_figure}", highlight=False)
    console.print(f"report:         {result.out_dir / 'report' / 'results.md'}", highlight=False)


@app.command("export")
def export_cmd(
    inputs: list[Path] = typer.Argument(..., help="annotated files (*.vpr.mcap)"),
    output: Path = typer.Option(..., "-o", "--output", help="Parquet file to write"),
    pair_list: str | None = typer.Option(None, help="pair-list name for every row (default: file name)"),
) -> None:
    """Write one Parquet row per pair and method variant from /vpr/pair_features (docs/learn.md)."""
    from rich.progress import Progress

    from vpr_mcap.learn.export import ExportConfig, export

    with Progress(console=console, transient=True) as bar:
        task = bar.add_task("exporting", total=len(inputs))
        table = export(inputs, output, ExportConfig(pair_list=pair_list), lambda _p, _n: bar.advance(task))
    console.print(f"wrote {table.num_rows} rows to {output}")


@app.command("train")
def train_cmd(
    features_file: Path = typer.Argument(..., help="pair-features Parquet file"),
    output: Path = typer.Option(..., "-o", "--output", help="model.json, or a folder for one model per method"),
    features: str = typer.Option("n_matches,sum_euler_deg,norm_t_m", help="comma-separated feature columns"),
    method: str | None = typer.Option(None, help="method to train (default: the only one / all, for a folder)"),
    pair_list: str | None = typer.Option(None, help="comma-separated pair lists to train on (default: all)"),
    c: float = typer.Option(1.0, "--C", help="SVM regularisation C"),
) -> None:
    """Train the linear SVM (StandardScaler + SVC(kernel='linear')) and save it as JSON."""
    from vpr_mcap.learn.schema import read_table
    from vpr_mcap.learn.train import SVMConfig, train, trainable_methods

    table = read_table(features_file)
    names, lists = _split_names(features), _split_names(pair_list)
    to_dir = output.is_dir() or output.suffix.lower() != ".json"
    methods = [method] if method or not to_dir else trainable_methods(table, names)
    if not methods:
        raise InputError(features_file, f"no method has every feature {names} without NaN")
    for m in methods:
        model = train(table, names, m, lists, SVMConfig(C=c), features_file)
        target = output / f"{model.method}.json" if to_dir else output
        model.save(target)
        s = model.summary
        console.print(f"{model.method}: {s['n_positive']}+ / {s['n_negative']}- pairs, train AP "
                      f"{100 * s['train_ap']:.1f}, R@100P {100 * s['train_r_at_100p']:.1f} -> {target}")


@app.command("evaluate")
def evaluate_cmd(
    features_file: Path = typer.Argument(..., help="pair-features Parquet file"),
    model: list[Path] = typer.Option([], "--model", help="model JSON file or folder of them (repeatable)"),
    output: Path = typer.Option(..., "-o", "--output", help="report folder (results.md/json, PR PNGs)"),
    pair_list: str | None = typer.Option(None, help="comma-separated pair lists (default: all labelled)"),
    as_json: bool = typer.Option(False, "--json", help="print machine-readable results on stdout"),
) -> None:
    """F1, AP and R@100P per method and pair list; SVM-scored where a model is given, else by n_matches."""
    import json

    from vpr_mcap.learn.evaluate import evaluate, write_report
    from vpr_mcap.learn.schema import read_table
    from vpr_mcap.learn.train import load_model

    table = read_table(features_file)
    files = [f for p in model for f in (sorted(p.glob("*.json")) if p.is_dir() else [p])]
    models = {}
    for f in files:
        loaded = load_model(f)
        if loaded.method in models:
            raise InputError(f, f"a second model for method {loaded.method!r}")
        models[loaded.method] = loaded
    evaluation = evaluate(table, models, pair_lists=_split_names(pair_list), source=features_file)
    if not evaluation.results:
        raise InputError(features_file, "no labelled pairs to evaluate")
    written = write_report(evaluation, output)
    if as_json:
        typer.echo(json.dumps(evaluation.as_dict(), indent=2))
    else:
        _print_tables(evaluation, Console())
    console.print(f"report: {', '.join(str(p) for p in written)}")


@app.command("import-ee5346")
def import_ee5346_cmd(
    data_dir: Path = typer.Argument(..., help="the EE5346 folder (pairs/ and published_features/)"),
    output: Path = typer.Option(..., "-o", "--output", help="Parquet file to write"),
) -> None:
    """Import the EE5346 pair lists and the paper's published features into the pair-features schema."""
    from converters.ee5346 import import_ee5346
    from vpr_mcap.learn.schema import write_table

    table = import_ee5346(data_dir, lambda name, n: console.print(f"{name}: {n} rows"))
    write_table(table, output)
    console.print(f"wrote {table.num_rows} rows to {output}")


@app.command("download-ee5346")
def download_ee5346_cmd(
    output: Path | None = typer.Option(None, "-o", "--output", help="folder (default: ~/.cache/vpr-mcap/ee5346)"),
    mirror: str | None = typer.Option(None, "--mirror", help="base URL laid out as pairs/, published_features/ "
                                                            "(default: the two public GitHub repositories)"),
) -> None:
    """Download the EE5346 pair lists and the paper's published features, each checked by its SHA-256."""
    from converters.ee5346_sources import FILES, ensure_ee5346

    folder, downloaded = ensure_ee5346(output, mirror)
    console.print(f"{folder}: {len(FILES)} files verified, {downloaded} downloaded", highlight=False)


@app.command("reproduce-ee5346")
def reproduce_ee5346_cmd(
    data_dir: Path | None = typer.Argument(None, help="the EE5346 folder (pairs/ and published_features/); "
                                                      "default: downloaded into ~/.cache/vpr-mcap/ee5346"),
    output: Path = typer.Option(..., "-o", "--output", help="folder for tables, PR figures and models"),
    c: float = typer.Option(1.0, "--C", help="SVM regularisation C"),
) -> None:
    """The paper's protocol on its published features: counts for SIFT/ORB/PP, SVMs trained on easy."""
    from converters.ee5346 import import_ee5346
    from converters.ee5346_sources import ensure_ee5346
    from vpr_mcap.learn.evaluate import write_report
    from vpr_mcap.learn.protocol import run_protocol
    from vpr_mcap.learn.train import SVMConfig

    if data_dir is None:
        data_dir, _ = ensure_ee5346()
    table = import_ee5346(data_dir)
    result = run_protocol(table, config=SVMConfig(C=c), source=data_dir)
    for (split, method), model in result.models.items():
        model.save(output / "models" / f"{split}_{method}.json")
    written = write_report(result.evaluation, output, title="EE5346: the paper's protocol on its published features")
    _print_tables(result.evaluation, Console())
    console.print(f"report: {', '.join(str(p) for p in written)}")


# ---------------------------------------------------------------- entry point


def main(argv: list[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default: ``sys.argv[1:]``) and return the exit status."""
    try:
        app(args=argv, prog_name="vpr-mcap", standalone_mode=False)
    except typer.Exit as exc:
        return exc.exit_code
    except typer.TyperException as exc:  # usage errors: bad option, missing argument
        show = getattr(exc, "show", None)
        show() if show else console.print(exc.format_message())
        return exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        console.print("aborted")
        return 130
    except (InputError, OfflineError) as exc:
        console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        return EXIT_BAD_INPUT
    return 0


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())
