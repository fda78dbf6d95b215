"""Importers: published per-pair features and scores into the pair-features table (``vpr_mcap.learn.schema``).

Not MCAP converters (those are ``converters/``, kind ``converter``): an importer reads what others published
about pairs (features, match counts, scores) and writes the rows ``train`` and ``evaluate`` read. Each is a
plugin of the ``vpr_mcap.importers`` entry-point group (:mod:`vpr_mcap.registry`) with a ``read(source,
progress=None) -> pyarrow.Table``; a third party adds one with a class and an entry point::

    [project.entry-points."vpr_mcap.importers"]
    my-benchmark = "my_package.importer:MyImporter"
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import pyarrow as pa

from vpr_mcap import registry
from vpr_mcap.errors import InputError

__all__ = ["Importer", "import_table", "parse_score_sources"]


@runtime_checkable
class Importer(Protocol):
    """Reads one published source into the pair-features table."""

    name: str

    def read(self, source: str | Path, progress: Callable[[str, int], object] | None = None) -> pa.Table: ...


def import_table(name: str, source: str | Path, options: dict[str, Any] | None = None,
                 progress: Callable[[str, int], object] | None = None) -> pa.Table:
    """The table the importer plugin ``name`` (built with ``options``) reads from ``source``."""
    try:
        importer = registry.build("importer", name, options)
    except ValueError as exc:  # unknown importer or option
        raise InputError(source, str(exc)) from None
    return importer.read(source, progress)


def parse_score_sources(specs: list[str]) -> dict[str, str]:
    """``["crayon=external_counts", ...]`` -> ``{"crayon": "external_counts"}``; a bad or repeated name refused."""
    out: dict[str, str] = {}
    for spec in specs:
        name, sep, folder = spec.partition("=")
        if not sep or not name.strip() or not folder.strip():
            raise InputError("--scores", f"expected NAME=FOLDER, not {spec!r}")
        if name.strip() in out:
            raise InputError("--scores", f"source {name.strip()!r} given twice")
        out[name.strip()] = folder.strip()
    return out
