"""Every closed set of choices a configuration holds, as ``StrEnum``: one source of truth for the
configuration dataclasses (their field types), the command line (its choices, checks and ``--help``) and
the files a run records (members serialise as their plain string values).

No imports beyond the standard library, so the command line lists these choices without loading a model.
"""

from __future__ import annotations

import re
from enum import Enum, StrEnum


class Smoothing(StrEnum):
    """INS smoothing under the LiDAR submap (``docs/geometry.md``); recorded in the metadata as ``smoothing``."""

    FIXED_LAG = "fixed_lag"  # streaming, 1-2 s behind: halves the submap error in the camera frame
    RTS = "rts"  # offline: one more pass over the poses first
    NONE = "none"  # raw INS


class Executor(StrEnum):
    """Where annotate's frame and pair passes run (``vpr_mcap/annotate/executors.py``)."""

    LOCAL = "local"  # this machine: threads of this process (workers unset), inline (1) or a process pool (N > 1)
    THREADS = "threads"  # threads of this process sharing one model (workers: how many; unset: one per core)
    RAY = "ray"  # Ray actors on this machine or a cluster


class RansacMethod(StrEnum):
    """The essential-matrix estimator of the RANSAC filter (``vpr_mcap/matching/ransac.py``)."""

    MAGSAC = "magsac"  # OpenCV's USAC MAGSAC++ (the default)
    PAPER = "paper"  # cv2.RANSAC with findEssentialMat's defaults, as the paper ran it


class Device(StrEnum):
    """Where the torch networks run (``vpr_mcap/matching/runtime.py``); a configuration may also say ``cuda:N``."""

    AUTO = "auto"  # CUDA when present, else the CPU
    CPU = "cpu"
    CUDA = "cuda"


class Precision(StrEnum):
    """What the matchers compute in (``vpr_mcap/matching/runtime.py``)."""

    FP32 = "fp32"  # the reference
    BF16 = "bf16"
    AUTO = "auto"  # bf16 where the plugin measured it safe and the device computes it natively


class VerifierKind(StrEnum):
    """The estimator a verifier is trained with (``vpr_mcap/learn/train.py``)."""

    SVM = "svm"  # the paper's linear SVM
    LOGISTIC = "logistic"
    GBM = "gbm"  # monotone gradient-boosted trees


class ClassWeight(StrEnum):
    """scikit-learn's class weighting for unbalanced pair lists (None: every pair counts once)."""

    BALANCED = "balanced"


class Protocol(StrEnum):
    """How ``reproduce-ee5346`` splits the pair lists (``vpr_mcap/learn/protocol.py``)."""

    PAPER = "paper"  # SVMs trained on easy, tested on easy + diff
    CROSS = "cross"  # train on one traversal's lists, test on the other's, plus a verifier chosen by CV


class AnnotationEncoding(StrEnum):
    """How annotate writes its ``/vpr/*`` messages (``vpr_mcap/io/writer.py``)."""

    AUTO = "auto"  # the input's: ROS 2 messages beside a ROS 2 camera, else Foxglove protobuf
    PROTOBUF = "protobuf"  # Foxglove schemas in protobuf, descriptors embedded (vpr-mcap's own files)
    ROS2 = "ros2"  # ROS 2 CDR with ros2msg schemas (foxglove_msgs, sensor_msgs, vpr_mcap_msgs): ros2 bag play


class Condition(StrEnum):
    """Lighting of a synthetic traversal (``converters/synthetic``)."""

    DAY = "day"
    NIGHT = "night"


def what(enum: type[Enum]) -> str:
    """What the choice is called in a message: ``RansacMethod`` -> ``ransac method``."""
    return re.sub(r"(?<!^)(?=[A-Z])", " ", enum.__name__).lower()
