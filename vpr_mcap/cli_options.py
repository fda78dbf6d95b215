"""The option groups of the ``vpr-mcap`` commands: each a dataclass of options that set fields of one configuration.

A command takes a group as one parameter (``options: TrainOptions = TrainOptions()``);
:func:`~vpr_mcap.cli_support.command` turns its fields into options and hands the command the filled-in
dataclass, whose ``config()`` is the configuration ``CONFIG`` names with the options given over its defaults.
A field ``max_pairs = setting(key="pairs.max_pairs")`` is the option ``--max-pairs`` setting that key (by
default the key is the field's name). ``--help`` shows the configuration field's help text, default and limits
(``vpr_mcap.config.setting(..., help=...)``), so none is written twice; a group says only which fields are
options and how the command line parses them (types, choices from :mod:`vpr_mcap.choices`, parsers), since the
command line is built before any configuration is imported. A ``setting("words")`` of a group is that command's
own help for the field.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import typer

from vpr_mcap.choices import (
    AnnotationEncoding,
    Condition,
    Device,
    Executor,
    Precision,
    Protocol,
    RansacMethod,
    Smoothing,
    VerifierKind,
)
from vpr_mcap.cli_support import OptionGroup, choice, image_size, setting, shown_size
from vpr_mcap.cli_support import split_names as names


def _matchers() -> list[str]:
    """The ``--matcher`` choices (the installed methods: importing them loads torch, so only when asked)."""
    from vpr_mcap.matching import available_methods

    return ["auto", *available_methods()]


TOPIC_HELP = ("ROLE=TOPIC: the topic of a role where several fit (image, camera_info, lidar, pose, fix, imu; "
              "repeatable; `vpr-mcap info` shows what each would be)")


def topics_given(values: list[str] | None) -> dict[str, str]:
    """``--topic ROLE=TOPIC`` values as a role -> topic table (a bad one names the option)."""
    from vpr_mcap.io.sources.roles import parse_topic_option

    try:
        return parse_topic_option(values or [])
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--topic") from None


def with_named_topics(config: Any, values: list[str] | None) -> Any:
    """``config`` (one with a ``topics`` field) with the roles' topics named by ``--topic`` over its own."""
    named = topics_given(values)
    return dataclasses.replace(config, topics={**config.topics, **named}) if named else config


def _present(device: str) -> None:
    """Refuse a device this machine lacks before any work (``--device cuda`` without a GPU)."""
    from vpr_mcap.matching.runtime import resolve_device

    resolve_device(device)


@dataclass
class SynthOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.io.synthesizers:synthetic_config"
    frames: int | None = setting()
    condition: str | None = setting(choices=Condition)
    lateral_offset: float | None = setting()
    seed: int | None = setting()
    world_seed: int | None = setting()
    image_size: str | None = setting(parser=image_size, shown=shown_size, metavar="<WxH>")
    camera_hz: float | None = setting()
    speed: float | None = setting()
    start_m: float | None = setting()
    loop_m: float | None = setting()
    velodyne_hz: float | None = setting()


@dataclass
class ConvertOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.io.plugins:ConvertConfig"
    sensors: str | None = setting(parser=lambda text: tuple(names(text) or ()))
    start: float | None = setting(key="start_s")
    end: float | None = setting(key="end_s")
    undistort: bool | None = setting()
    crop_bottom: int | None = setting()
    lossless: bool | None = setting()
    skip_bad: bool | None = setting()
    workers: int | None = setting()


@dataclass
class SubmapOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.io.sync:SyncConfig"
    radius: float | None = setting(key="submap_radius_m")
    smoothing: str | None = setting(choices=Smoothing)
    vehicle_frame: str | None = setting()
    topic: list[str] | None = typer.Option(None, "--topic", metavar="ROLE=TOPIC", help=TOPIC_HELP)

    def topics(self) -> dict[str, str]:
        return topics_given(self.topic)


@dataclass
class MatchingOptions(OptionGroup):
    """The method and where it runs: ``matching.*`` of AnnotateConfig and of DemoConfig."""

    matcher: str | None = setting(key="matching.matcher", choices=_matchers)
    ransac: str | None = setting(key="matching.ransac_method", choices=RansacMethod)
    device: str | None = setting(key="matching.device", choices=Device, check=_present)
    precision: str | None = setting(key="matching.precision", choices=Precision)


@dataclass
class AnnotateOptions(MatchingOptions):
    """The configuration of annotate and batch: a file (--config) or a recorded run (--config-from), and the
    options that override single fields of it; and the model that scores the pairs."""

    CONFIG: ClassVar[str] = "vpr_mcap.annotate.config:AnnotateConfig"
    # annotate's own words: it takes several methods (annotate/methods.py), where the field names one
    matcher: str | None = setting("the method, or several comma-separated run in one pass (sift,orb: each pair's "
                                  "features per method; auto: the best one available offline; see `vpr-mcap plugins`)",
                                  key="matching.matcher", choices=_matchers, many=True)
    model: Path | None = typer.Option(None, "--model", help="verifier JSON ('vpr-mcap train') to score each pair")
    positive_radius: float | None = setting(key="pairs.positive_radius_m")
    negative_radius: float | None = setting(key="pairs.negative_radius_m")
    min_gap: float | None = setting(key="pairs.min_gap_s")
    cache_dir: Path | None = setting()
    max_pairs: int | None = setting(key="pairs.max_pairs")
    max_side: int | None = setting(key="matching.max_side")
    seed: int | None = setting(key="pairs.seed")
    smoothing: str | None = setting(key="sync.smoothing", choices=Smoothing)
    vehicle_frame: str | None = setting(key="sync.vehicle_frame")
    annotation_encoding: str | None = setting(choices=AnnotationEncoding)
    topic: list[str] | None = typer.Option(None, "--topic", metavar="ROLE=TOPIC", help=TOPIC_HELP)
    config_file: Path | None = typer.Option(None, "--config", help="TOML or JSON file setting any field of "
                                            "AnnotateConfig (docs/annotate.md); the options above override it")
    config_from: Path | None = typer.Option(None, "--config-from", help="the configuration recorded in an annotated "
                                            "file (*.vpr.mcap), to repeat that run (its method and parameters, never "
                                            "its paths); options override it")

    def config(self) -> Any:
        """The AnnotateConfig: the file's (or the recorded one, or the defaults) with the options given over it."""
        from vpr_mcap.annotate.config import AnnotateConfig
        from vpr_mcap.annotate.run import recorded_config
        from vpr_mcap.config import override
        from vpr_mcap.io.config_file import load_config

        if self.config_file is not None and self.config_from is not None:
            raise typer.BadParameter("give one of --config and --config-from", param_hint="--config")
        base = (load_config(AnnotateConfig, self.config_file) if self.config_file is not None
                else recorded_config(self.config_from) if self.config_from is not None else AnnotateConfig())
        return with_named_topics(override(base, self.given()), self.topic)


@dataclass
class VerifyOptions(OptionGroup):
    """What ``verify`` matches with (the method is the model's), and a recorded run to verify as it did."""

    CONFIG: ClassVar[str] = "vpr_mcap.api.verifier:VerifyConfig"
    device: str | None = setting(key="matching.device", choices=Device, check=_present)
    precision: str | None = setting(key="matching.precision", choices=Precision)
    ransac: str | None = setting(key="matching.ransac_method", choices=RansacMethod)
    max_side: int | None = setting(key="matching.max_side")
    smoothing: str | None = setting(key="sync.smoothing", choices=Smoothing)
    vehicle_frame: str | None = setting(key="sync.vehicle_frame")
    cache_dir: Path | None = setting()
    topic: list[str] | None = typer.Option(None, "--topic", metavar="ROLE=TOPIC", help=TOPIC_HELP)
    config_from: Path | None = typer.Option(None, "--config-from", help="the configuration recorded in an annotated "
                                            "file (*.vpr.mcap): verify as that run did (its matching, depth and "
                                            "submap settings); options override it")

    def config(self) -> Any:
        """The VerifyConfig: the recorded run's parts (or the defaults) with the options given over it."""
        from vpr_mcap.annotate.run import recorded_config
        from vpr_mcap.api.verifier import VerifyConfig
        from vpr_mcap.config import override

        base = VerifyConfig.of_annotate(recorded_config(self.config_from)) if self.config_from else VerifyConfig()
        return with_named_topics(override(base, self.given()), self.topic)


@dataclass
class ExecutorOptions(OptionGroup):
    """Where annotate's passes run; never changes what is written."""

    CONFIG: ClassVar[str] = "vpr_mcap.annotate.config:ExecutorConfig"
    workers: int | None = setting()
    executor: str | None = setting(choices=Executor)
    ray_address: str | None = setting()
    cpus_per_worker: float | None = setting()
    gpus_per_worker: float | None = setting()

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
    frames: int | None = setting()
    image_size: str | None = setting(parser=image_size, shown=shown_size, metavar="<WxH>")
    workers: int | None = setting()


@dataclass
class TrainOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.learn.train:TrainConfig"
    kind: str | None = setting(choices=VerifierKind)
    C: float | None = setting()
    max_depth: int | None = setting()
    max_iter: int | None = setting()
    learning_rate: float | None = setting()
    target_precision: float | None = setting()
    holdout: float | None = setting()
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
    C: float | None = setting("the paper SVMs' regularisation C")  # its own words for TrainConfig.C


@dataclass
class ExportOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.learn.export:ExportConfig"
    list_name: str | None = setting(key="pair_list")


@dataclass
class ViewOptions(OptionGroup):
    CONFIG: ClassVar[str] = "vpr_mcap.view.rrd:ViewConfig"  # needs the Rerun SDK
    image_topic: str | None = setting("camera under the /vpr overlays (default: the annotate run's)")
