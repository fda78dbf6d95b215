"""What shapes an ``annotate`` run: :class:`AnnotateConfig` (recorded in the output) and :class:`ExecutorConfig`
(where the passes run: never recorded, it changes no byte written). Plain configuration, below everything of
annotate that reads it, so that the context, the executors and the run all import it from here."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vpr_mcap.annotate.candidates import PairSelectionConfig
from vpr_mcap.choices import AnnotationEncoding, Executor
from vpr_mcap.config import check, setting
from vpr_mcap.geometry.depth import DepthConfig
from vpr_mcap.io.download import user_cache_dir
from vpr_mcap.io.sources.roles import NATIVE_TOPICS, OLD_SYNC_TOPICS, Role, check_roles
from vpr_mcap.io.sync import SyncConfig
from vpr_mcap.matching import MatchingConfig
from vpr_mcap.matching.weights import received_options

# the processors annotate runs over the query drive, in order (names in the vpr_mcap.processors entry points)
DEFAULT_PROCESSORS = ("submap", "frames", "detections", "matches", "pair-features", "pair-image")


def names(values: list[str]) -> None:
    """A chain of processor names: each named once, none empty."""
    if any(not v for v in values):
        raise ValueError("a processor name must not be empty")
    twice = sorted({v for v in values if values.count(v) > 1})
    if twice:
        raise ValueError(f"{', '.join(twice)} given more than once")


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/vpr-mcap/frames`` (default ``~/.cache/vpr-mcap/frames``)."""
    return user_cache_dir("frames")


@dataclass
class AnnotateConfig:
    """Everything that shapes an annotate run (recorded in the output's metadata)."""

    matching: MatchingConfig = field(default_factory=MatchingConfig)
    pairs: PairSelectionConfig = field(default_factory=PairSelectionConfig)
    sync: SyncConfig = field(default_factory=SyncConfig)
    # how the /vpr/* messages are written: the input's dialect (auto), Foxglove protobuf or ROS 2 CDR
    annotation_encoding: AnnotationEncoding = setting(
        AnnotationEncoding.AUTO, help="the /vpr/* messages as ROS 2 messages (ros2: ros2 bag play, Foxglove) or "
        "Foxglove protobuf (auto: ROS 2 beside a ROS 2 camera)")
    # role -> topic of the drives (``[topics]``, --topic ROLE=TOPIC); a role not named is found by type
    topics: dict[str, str] = setting(default_factory=dict, check=check_roles,
                                     help="the topic of a role (image, camera_info, lidar, pose, fix, imu), where "
                                          "several fit")
    depth: DepthConfig = field(default_factory=DepthConfig)
    # None: default_cache_dir(); the in-memory cache is FrameCache(None). This machine's: never from a received file
    cache_dir: Path | None = setting(None, local=True, help="per-frame cache (default ~/.cache/vpr-mcap/frames)")
    # /vpr/submap thinned to this many points per query frame (0: none)
    submap_max_points: int = setting(20000, ge=0, le=10_000_000)
    # reference frames held at once in the pair pass (disk cache); each holds its features and 3-D points
    frame_lru_size: int = setting(64, ge=1, le=4096)
    processors: list[str] = setting(default_factory=lambda: list(DEFAULT_PROCESSORS), non_empty=True,
                                    check=names)  # the query pass's chain
    # name -> options of that one (a received file's: without this machine's paths)
    processor_options: dict[str, dict[str, Any]] = setting(
        default_factory=dict, local=lambda table: {name: received_options(o) for name, o in table.items()})

    def __post_init__(self) -> None:
        check(self)

    @staticmethod
    def upgraded(data: dict[str, Any]) -> dict[str, Any]:
        """A configuration recorded before the roles (files annotated by 0.1 before ROS logs were read): its
        ``sync.<role>_topic`` keys become ``topics`` where they named another topic than vpr-mcap's (the role
        finder prefers those), ``sync.tf_static_topic`` goes (every transforms topic is read), and ``sync.
        vehicle_frame`` "vehicle" (the old default) becomes the new default, found from the transforms."""
        sync = data.get("sync")
        if not isinstance(sync, dict) or not any(k in sync for k in OLD_SYNC_TOPICS):
            return data
        sync, topics = dict(sync), dict(data.get("topics") or {})
        for key, role in OLD_SYNC_TOPICS.items():
            topic = sync.pop(key, None)
            if role and isinstance(topic, str) and topic != NATIVE_TOPICS.get(Role(role)):
                topics.setdefault(role, topic)
        sync.pop("tf_static_topic", None)
        if sync.get("vehicle_frame") == "vehicle":
            sync["vehicle_frame"] = ""
        return {**data, "sync": sync, **({"topics": topics} if topics else {})}



@dataclass
class ExecutorConfig:
    """How to run the frame and pair passes; never changes what is written (so it is not recorded)."""

    executor: Executor = setting(Executor.LOCAL, help="local (this process's threads, inline with --workers 1, or "
                                 "--workers processes), threads (--workers threads of this process) or ray (Ray "
                                 "actors; pip install 'vpr-mcap[ray]')")
    workers: int | None = setting(None, ge=1, le=1024, help="1: this process, inline; N > 1: processes (--executor "
                                  "threads: threads; ray: actors) running the frame and pair passes, each process with "
                                  "its own model and cores/N torch threads (default: a thread per core in this "
                                  "process, sharing one model; ray: as the cluster's CPUs allow)")
    # torch/OpenCV threads per worker (None: cores / workers)
    threads_per_worker: int | None = setting(None, ge=1, le=1024)
    ray_address: str | None = setting(None, non_empty=True, help="Ray cluster to join, e.g. ray://head:10001 or auto "
                                      "(default: start a local Ray instance)")  # (or RAY_ADDRESS)
    cpus_per_worker: float = setting(1.0, gt=0, help="CPUs each Ray worker requests, and its torch threads")
    gpus_per_worker: float = setting(0.0, ge=0, help="GPUs each Ray worker requests")
    retries: int = setting(3, ge=0, le=100)  # ray: restarts of a dead actor, and retries of each call it had

    def __post_init__(self) -> None:
        check(self)
