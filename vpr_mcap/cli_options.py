"""The option groups of the ``vpr-mcap`` commands: each a dataclass of options that set fields of one configuration.

A command takes a group as one parameter (``options: TrainOptions = TrainOptions()``); :func:`~vpr_mcap.cli_support.command`
turns its fields into options and hands the command the filled-in dataclass, which
:func:`~vpr_mcap.cli_support.settings_of` turns into the dotted keys given (``{"pairs.max_pairs": 10}``) for
:func:`vpr_mcap.config.override`. ``CONFIG`` names the configuration whose defaults ``--help`` shows, so no default
is written twice; choices come from :mod:`vpr_mcap.choices`; limits are the configuration's own.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import typer

from vpr_mcap.choices import Condition, Device, Executor, Precision, RansacMethod, Smoothing, VerifierKind
from vpr_mcap.cli_support import OptionGroup, image_size, setting, shown_size
from vpr_mcap.cli_support import split_names as names


def _matchers() -> list[str]:
    """The ``--matcher`` choices (the installed methods: importing them loads torch, so only when asked)."""
    from vpr_mcap.matching import available_methods

    return ["auto", *available_methods()]


def _present(device: str) -> None:
    """Refuse a device this machine lacks before any work (``--device cuda`` without a GPU)."""
    from vpr_mcap.matching.runtime import resolve_device

    resolve_device(device)


SMOOTHING_HELP = "INS smoothing under the LiDAR submap: fixed_lag (streaming, 1-2 s behind), rts (one more pass) or none"


@dataclass
class SynthOptions(OptionGroup):
    CONFIG: ClassVar[str] = "converters.synthetic.config:SynthConfig"
    frames: int | None = setting("frames", "--frames", help="camera frames")
    condition: str | None = setting("condition", "--condition", choices=Condition, help="lighting")
    lateral_offset: float | None = setting("lateral_offset", "--lateral-offset",
                                           help="metres right of the usual driving line")
    seed: int | None = setting("seed", "--seed", help="traversal seed: INS noise, parked cars, start time, speed")
    world_seed: int | None = setting("world_seed", "--world-seed", help="street seed (same for traversals of one place)")
    image_size: str | None = setting("image_size", "--image-size", parser=image_size, shown=shown_size, metavar="<WxH>",
                                     help="WxH; the published 1280x960 intrinsics are scaled")
    camera_hz: float | None = setting("camera_hz", "--camera-hz", help="camera frame rate")
    speed: float | None = setting("speed", "--speed", help="mean speed, m/s")
    start_m: float | None = setting("start_m", "--start-m", help="along-street position of the first frame, metres")
    velodyne_hz: float | None = setting("velodyne_hz", "--velodyne-hz",
                                        help="also write both HDL-32E as raw PNG scans at this rate (0: none)")


@dataclass
class ConvertOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.io.plugins:ConvertConfig"
    sensors: str | None = setting("sensors", "--sensors", parser=lambda v: tuple(names(v) or ()),
                                  help="comma-separated sensors (default: all present), e.g. stereo_centre,lms_front,ins")
    start: float | None = setting("start_s", "--start", help="window start, seconds after the first record")
    end: float | None = setting("end_s", "--end", help="window end (exclusive), seconds after the first record")
    undistort: bool | None = setting("undistort", "--undistort", help="undistort images with the models' LUT")
    crop_bottom: int | None = setting("crop_bottom", "--crop-bottom",
                                      help="image rows to remove at the bottom (bonnet; GV-Bench: 160)")
    lossless: bool | None = setting("lossless", "--lossless", help="store png instead of jpeg images")
    skip_bad: bool | None = setting("skip_bad", "--skip-bad", help="skip bad records, list them at the end")
    workers: int | None = setting("workers", "--workers",
                                  help="threads decoding images ahead of the writer (0: one per CPU, 2 to 4; 1: none)")


@dataclass
class SubmapOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.io.sync:SyncConfig"
    radius: float | None = setting("submap_radius_m", "--radius", help="LMS-front scans within this distance along "
                                                                       "the path, m")
    smoothing: str | None = setting("smoothing", "--smoothing", choices=Smoothing, help=SMOOTHING_HELP)


@dataclass
class MatchingOptions(OptionGroup):
    """The method and where it runs: ``matching.*`` of AnnotateConfig and of DemoConfig."""

    matcher: str | None = setting("matching.matcher", "--matcher", choices=_matchers,
                                  help="the method (auto: the best one available offline; see `vpr-mcap plugins`)")
    ransac: str | None = setting("matching.ransac_method", "--ransac", choices=RansacMethod,
                                 help="essential-matrix estimator (paper: the paper's cv2.RANSAC)")
    device: str | None = setting("matching.device", "--device", choices=Device, check=_present,
                                 help="where the networks run (auto: CUDA if present)")
    precision: str | None = setting("matching.precision", "--precision", choices=Precision,
                                    help="matcher precision (fp32: the reference; auto: bf16 where measured safe)")


@dataclass
class AnnotateOptions(MatchingOptions):
    """The configuration of annotate and batch: a file (--config) or a recorded run (--config-from), and the
    options that override single fields of it; and the model that scores the pairs."""

    CONFIG: ClassVar[str] = "vpr_mcap.annotate.run:AnnotateConfig"
    model: Path | None = typer.Option(None, "--model", help="verifier JSON ('vpr-mcap train') to score each pair")
    positive_radius: float | None = setting("pairs.positive_radius_m", "--positive-radius",
                                            help="label 1 at most this INS distance, m")
    negative_radius: float | None = setting("pairs.negative_radius_m", "--negative-radius",
                                            help="label 0 at least this INS distance, m")
    cache_dir: Path | None = setting("cache_dir", "--cache-dir", help="per-frame cache (default ~/.cache/vpr-mcap/frames)")
    max_pairs: int | None = setting("pairs.max_pairs", "--max-pairs", help="keep a seeded random subset of this many pairs")
    max_side: int | None = setting("matching.max_side", "--max-side", help="resize frames so the longer side is at most this")
    seed: int | None = setting("pairs.seed", "--seed", help="seed of the automatic pair draw")
    smoothing: str | None = setting("sync.smoothing", "--smoothing", choices=Smoothing, help=SMOOTHING_HELP)
    config_file: Path | None = typer.Option(None, "--config", help="TOML or JSON file setting any field of "
                                            "AnnotateConfig (docs/annotate.md); the options above override it")
    config_from: Path | None = typer.Option(None, "--config-from", help="the configuration recorded in an annotated "
                                            "file (*.vpr.mcap), to repeat that run (its method and parameters, never "
                                            "its paths); options override it")

    def config(self) -> Any:
        """The AnnotateConfig: the file's (or the recorded one, or the defaults) with the options given over it."""
        from vpr_mcap.annotate.run import AnnotateConfig, recorded_config
        from vpr_mcap.config import load_config, override

        if self.config_file is not None and self.config_from is not None:
            raise typer.BadParameter("give one of --config and --config-from", param_hint="--config")
        base = (load_config(AnnotateConfig, self.config_file) if self.config_file is not None
                else recorded_config(self.config_from) if self.config_from is not None else AnnotateConfig())
        return override(base, self.given())


@dataclass
class ExecutorOptions(OptionGroup):
    """Where annotate's passes run; never changes what is written."""

    CONFIG: ClassVar[str] = "vpr_mcap.annotate.executors:ExecutorConfig"
    workers: int | None = setting("workers", "--workers", help="processes (--executor ray: actors) running the frame "
                                  "and pair passes, each with its own model and cores/N torch threads (default: 1, "
                                  "this process; ray: as the cluster's CPUs allow)")
    executor: str | None = setting("executor", "--executor", choices=Executor, help="local (this process, or "
                                   "--workers processes) or ray (Ray actors; pip install 'vpr-mcap[ray]')")
    ray_address: str | None = setting("ray_address", "--ray-address", help="Ray cluster to join, e.g. "
                                      "ray://head:10001 or auto (default: start a local Ray instance)")
    cpus_per_worker: float | None = setting("cpus_per_worker", "--cpus-per-worker",
                                            help="CPUs each Ray worker requests, and its torch threads")
    gpus_per_worker: float | None = setting("gpus_per_worker", "--gpus-per-worker", help="GPUs each Ray worker requests")

    def config(self) -> Any:
        """The ExecutorConfig of the options given; the Ray ones need ``--executor ray``."""
        if self.executor != Executor.RAY and any(v is not None for v in (self.ray_address, self.cpus_per_worker,
                                                                          self.gpus_per_worker)):
            raise typer.BadParameter("--ray-address, --cpus-per-worker and --gpus-per-worker need --executor ray",
                                     param_hint="--executor")
        return super().config()


@dataclass
class DemoOptions(MatchingOptions):
    CONFIG: ClassVar[str] = "vpr_mcap.demo:DemoConfig"
    frames: int | None = setting("frames", "--frames", help="camera frames per synthetic traversal (2 m apart)")
    image_size: str | None = setting("image_size", "--image-size", parser=image_size, shown=shown_size, metavar="<WxH>",
                                     help="WxH of the synthetic camera")
    workers: int | None = setting("workers", "--workers", help="processes running annotate's frame and pair passes, "
                                  "each with its own model and cores/N torch threads (same output)")


@dataclass
class TrainOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.learn.train:TrainConfig"
    kind: str | None = setting("kind", "--kind", choices=VerifierKind,
                               help="svm (the paper's linear SVM), logistic, or gbm (monotone boosted trees)")
    C: float | None = setting("C", "--C", help="regularisation C (svm, logistic)")
    max_depth: int | None = setting("max_depth", "--max-depth", help="tree depth (gbm)")
    max_iter: int | None = setting("max_iter", "--max-iter", help="boosting rounds (gbm)")
    learning_rate: float | None = setting("learning_rate", "--learning-rate", help="learning rate (gbm)")
    target_precision: float | None = setting("target_precision", "--target-precision", help="precision the "
                                             "accept threshold aims at, out of fold on the training rows")


@dataclass
class ReproduceOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.learn.train:TrainConfig"
    C: float | None = setting("C", "--C", help="the paper SVMs' regularisation C")


@dataclass
class ExportOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.learn.export:ExportConfig"
    list_name: str | None = setting("pair_list", "--list-name", help="pair-list name written on every row (default: "
                                                                     "each file's name)")


@dataclass
class ViewOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.view.rrd:ViewConfig"  # needs the Rerun SDK
    image_topic: str | None = setting("image_topic", "--image-topic", help="camera under the /vpr overlays (default: "
                                                                           "the annotate run's)")
