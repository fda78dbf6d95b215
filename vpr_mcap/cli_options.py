"""The option groups of the ``vpr-mcap`` commands: each a dataclass of options that set fields of one configuration.

A command takes a group as one parameter (``options: TrainOptions = TrainOptions()``);
:func:`~vpr_mcap.cli_support.command` turns its fields into options and hands the command the filled-in
dataclass, whose ``config()`` is the configuration ``CONFIG`` names with the options given over its defaults.
A field ``max_pairs = setting("...", key="pairs.max_pairs")`` is the option ``--max-pairs`` setting that key (by
default the key is the field's name). ``--help`` shows the configuration's defaults and limits, so none is
written twice; choices come from :mod:`vpr_mcap.choices`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import typer

from vpr_mcap.choices import Condition, Device, Executor, Precision, Protocol, RansacMethod, Smoothing, VerifierKind
from vpr_mcap.cli_support import OptionGroup, choice, image_size, setting, shown_size
from vpr_mcap.cli_support import split_names as names


def _matchers() -> list[str]:
    """The ``--matcher`` choices (the installed methods: importing them loads torch, so only when asked)."""
    from vpr_mcap.matching import available_methods

    return ["auto", *available_methods()]


def _present(device: str) -> None:
    """Refuse a device this machine lacks before any work (``--device cuda`` without a GPU)."""
    from vpr_mcap.matching.runtime import resolve_device

    resolve_device(device)


SMOOTHING_HELP = "INS smoothing under the LiDAR submap: fixed_lag (streaming, 1-2 s behind), rts (one more pass), none"


@dataclass
class SynthOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.io.synthesizers:synthetic_config"
    frames: int | None = setting("camera frames")
    condition: str | None = setting("lighting", choices=Condition)
    lateral_offset: float | None = setting("metres right of the usual driving line")
    seed: int | None = setting("traversal seed: INS noise, parked cars, start time, speed")
    world_seed: int | None = setting("street seed (same for traversals of one place)")
    image_size: str | None = setting("WxH; the published 1280x960 intrinsics are scaled", parser=image_size,
                                     shown=shown_size, metavar="<WxH>")
    camera_hz: float | None = setting("camera frame rate")
    speed: float | None = setting("mean speed, m/s")
    start_m: float | None = setting("along-street position of the first frame, metres")
    velodyne_hz: float | None = setting("also write both HDL-32E as raw PNG scans at this rate (0: none)")


@dataclass
class ConvertOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.io.plugins:ConvertConfig"
    sensors: str | None = setting("comma-separated sensors (default: all present), e.g. stereo_centre,lms_front,ins",
                                  parser=lambda text: tuple(names(text) or ()))
    start: float | None = setting("window start, seconds after the first record", key="start_s")
    end: float | None = setting("window end (exclusive), seconds after the first record", key="end_s")
    undistort: bool | None = setting("undistort images with the models' LUT")
    crop_bottom: int | None = setting("image rows to remove at the bottom (bonnet; GV-Bench: 160)")
    lossless: bool | None = setting("store png instead of jpeg images")
    skip_bad: bool | None = setting("skip bad records, list them at the end")
    workers: int | None = setting("threads decoding images ahead of the writer (0: one per CPU, 2 to 4; 1: none)")


@dataclass
class SubmapOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.io.sync:SyncConfig"
    radius: float | None = setting("LMS-front scans within this distance along the path, m", key="submap_radius_m")
    smoothing: str | None = setting(SMOOTHING_HELP, choices=Smoothing)


@dataclass
class MatchingOptions(OptionGroup):
    """The method and where it runs: ``matching.*`` of AnnotateConfig and of DemoConfig."""

    matcher: str | None = setting("the method (auto: the best one available offline; see `vpr-mcap plugins`)",
                                  key="matching.matcher", choices=_matchers)
    ransac: str | None = setting("essential-matrix estimator (paper: the paper's cv2.RANSAC)",
                                 key="matching.ransac_method", choices=RansacMethod)
    device: str | None = setting("where the networks run (auto: CUDA if present)", key="matching.device",
                                 choices=Device, check=_present)
    precision: str | None = setting("matcher (and SuperPoint) precision (fp32: the reference; auto: bf16 where "
                                    "measured safe)", key="matching.precision", choices=Precision)


@dataclass
class AnnotateOptions(MatchingOptions):
    """The configuration of annotate and batch: a file (--config) or a recorded run (--config-from), and the
    options that override single fields of it; and the model that scores the pairs."""

    CONFIG: ClassVar[str] = "vpr_mcap.annotate.run:AnnotateConfig"
    matcher: str | None = setting("the method, or several comma-separated run in one pass (sift,orb: each pair's "
                                  "features per method; auto: the best one available offline; see `vpr-mcap plugins`)",
                                  key="matching.matcher", choices=_matchers, many=True)
    model: Path | None = typer.Option(None, "--model", help="verifier JSON ('vpr-mcap train') to score each pair")
    positive_radius: float | None = setting("label 1 at most this INS distance, m", key="pairs.positive_radius_m")
    negative_radius: float | None = setting("label 0 at least this INS distance, m", key="pairs.negative_radius_m")
    cache_dir: Path | None = setting("per-frame cache (default ~/.cache/vpr-mcap/frames)")
    max_pairs: int | None = setting("keep a seeded random subset of this many pairs", key="pairs.max_pairs")
    max_side: int | None = setting("resize frames so the longer side is at most this", key="matching.max_side")
    seed: int | None = setting("seed of the automatic pair draw", key="pairs.seed")
    smoothing: str | None = setting(SMOOTHING_HELP, key="sync.smoothing", choices=Smoothing)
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
    workers: int | None = setting("1: this process, inline; N > 1: processes (--executor threads: threads; ray: "
                                  "actors) running the frame and pair passes, each process with its own model and "
                                  "cores/N torch threads (default: a thread per core in this process, sharing one "
                                  "model; ray: as the cluster's CPUs allow)")
    executor: str | None = setting("local (this process's threads, inline with --workers 1, or --workers "
                                   "processes), threads (--workers threads of this process) or ray (Ray actors; pip "
                                   "install 'vpr-mcap[ray]')", choices=Executor)
    ray_address: str | None = setting("Ray cluster to join, e.g. ray://head:10001 or auto (default: start a local "
                                      "Ray instance)")
    cpus_per_worker: float | None = setting("CPUs each Ray worker requests, and its torch threads")
    gpus_per_worker: float | None = setting("GPUs each Ray worker requests")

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
    frames: int | None = setting("camera frames per synthetic traversal (2 m apart)")
    image_size: str | None = setting("WxH of the synthetic camera", parser=image_size, shown=shown_size,
                                     metavar="<WxH>")
    workers: int | None = setting("processes running annotate's frame and pair passes, each with its own model and "
                                  "cores/N torch threads (same output)")


@dataclass
class TrainOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.learn.train:TrainConfig"
    kind: str | None = setting("svm (the paper's linear SVM), logistic, or gbm (monotone boosted trees)",
                               choices=VerifierKind)
    C: float | None = setting("regularisation C (svm, logistic)")
    max_depth: int | None = setting("tree depth (gbm)")
    max_iter: int | None = setting("boosting rounds (gbm)")
    learning_rate: float | None = setting("learning rate (gbm)")
    target_precision: float | None = setting("precision the accept threshold aims at, out of fold on the training rows")
    holdout: float | None = setting("hold out this fraction of each pair list by place, the end of its query route, "
                                    "for evaluate to score")
    decision_rule: str | None = typer.Option(None, "--decision-rule", help="accept/reject/undecided by a rule of "
                                             "docs/learn.md, e.g. 'margin 2' (default: the --target-precision "
                                             "threshold, accept or reject)")

    def rule(self) -> Any:
        """The decision rule given (a ``learn.decision.DecisionRule``), or None."""
        from vpr_mcap.learn.decision import parse_rule

        return parse_rule(self.decision_rule) if self.decision_rule else None


@dataclass
class ReproduceOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.learn.train:TrainConfig"
    protocol: str = choice(Protocol, Protocol.PAPER, "--protocol", help="paper: SVMs trained on easy, tested on easy"
                           "+diff; cross: trained on one traversal's lists, tested on the other's, plus CV verifiers")
    C: float | None = setting("the paper SVMs' regularisation C")


@dataclass
class ExportOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.learn.export:ExportConfig"
    list_name: str | None = setting("pair-list name written on every row (default: each file's name)", key="pair_list")


@dataclass
class ViewOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.view.rrd:ViewConfig"  # needs the Rerun SDK
    image_topic: str | None = setting("camera under the /vpr overlays (default: the annotate run's)")
