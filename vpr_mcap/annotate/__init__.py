"""``vpr-mcap annotate``: drives + pairs -> annotated MCAP with matches, boxes, submaps and pair features.

>>> from vpr_mcap.annotate import annotate, AnnotateConfig
>>> report = annotate("day.mcap", "day.vpr.mcap", reference_path="night.mcap")

See ``docs/annotate.md``; the topic and metadata names are in :mod:`vpr_mcap.contract`.
"""

from vpr_mcap.annotate.candidates import LabelledPair, PairSelectionConfig, automatic_pairs, read_track
from vpr_mcap.annotate.config import AnnotateConfig, ExecutorConfig, default_cache_dir
from vpr_mcap.annotate.executor_choice import make_executor
from vpr_mcap.annotate.run import AnnotateReport, annotate

__all__ = [
    "AnnotateConfig",
    "AnnotateReport",
    "ExecutorConfig",
    "LabelledPair",
    "PairSelectionConfig",
    "annotate",
    "automatic_pairs",
    "default_cache_dir",
    "make_executor",
    "read_track",
]
