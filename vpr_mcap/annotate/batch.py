"""``vpr-mcap batch``: many annotate jobs from one manifest, one annotated MCAP per row (docs/annotate.md).

The manifest is a CSV file with a header; ``#`` lines and blank lines are ignored::

    query,reference,pairs,output
    drives/2014-12-09.mcap,drives/2014-12-16.mcap,lists/day_night.txt,out/day_night.vpr.mcap
    drives/2014-12-09.mcap,drives/2015-05-19.mcap,,out/day_summer.vpr.mcap

``query`` and ``output`` are required; ``reference`` (default: the query drive, revisits) and ``pairs``
(default: automatic pairs) may be empty or left out. Relative paths are relative to the manifest's folder
(outputs to the output folder when one is given). Every row runs with the same configuration and executor
(workers start once for the whole batch) and the same frame cache, so a drive that appears in several rows
is prepared once. Each output is written atomically. A row whose output exists and was made from the same
inputs with the same configuration is finished and skipped; an output made otherwise is stale and refused
before any work unless ``overwrite``. A row that fails on bad input leaves no output and the batch goes on.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vpr_mcap.annotate.config import AnnotateConfig, default_cache_dir
from vpr_mcap.annotate.executors import PassExecutor
from vpr_mcap.annotate.methods import method_stages
from vpr_mcap.annotate.run import AnnotateReport, annotate, run_record
from vpr_mcap.contract import METADATA_ANNOTATE, METADATA_PROVENANCE
from vpr_mcap.errors import InputError
from vpr_mcap.io.inputs import MiB, not_inputs, read_input_text, reading_once, require_regular_file
from vpr_mcap.io.integrity import verification
from vpr_mcap.io.outputs import overlap
from vpr_mcap.io.problems import MessageProblems
from vpr_mcap.io.provenance import provenance_record
from vpr_mcap.io.reader import list_metadata
from vpr_mcap.matching import FrameCache, FrameMatchingStage
from vpr_mcap.matching.cache import CacheStats
from vpr_mcap.matching.pipeline import announce
from vpr_mcap.pairs import csv_table
from vpr_mcap.version import __version__

COLUMNS = ("query", "reference", "pairs", "output")
MANIFEST_LIMIT = 16 * MiB  # a row per job: a hundred thousand jobs
REQUIRED = ("query", "output")
Progress = Callable[[str, int, int | None], None]


@dataclass(frozen=True)
class Row:
    """One job of the manifest: its line, inputs and output (absolute paths)."""

    line: int
    query: Path
    reference: Path | None
    pairs: Path | None
    output: Path

    @property
    def inputs(self) -> list[Path]:
        return [p for p in (self.query, self.reference, self.pairs) if p is not None]


@dataclass
class RowResult:
    """What happened to a row: ``written``, ``skipped`` (finished before) or ``failed`` (``error`` says why)."""

    row: Row
    status: str
    report: AnnotateReport | None = None
    error: str = ""

    def summary(self, manifest: Path) -> str:
        """The row's outcome in a line: its report's summary, why it failed, or that it was finished before."""
        if self.status == "skipped":
            return f"skipped {self.row.output}: finished (same inputs and settings)"
        return self.report.summary() if self.report else f"failed: {manifest}:{self.row.line}: {self.error}"

    def as_dict(self) -> dict[str, Any]:
        """The row's outcome as JSON values (with its report's, when written)."""
        return {"line": self.row.line, "output": str(self.row.output), "status": self.status,
                **(self.report.as_dict() if self.report else {})}


def as_dict(results: list[RowResult]) -> dict[str, Any]:
    """The outputs written and skipped, and each row's outcome, as JSON values."""
    return {"written": [str(r.row.output) for r in results if r.status == "written"],
            "skipped": [str(r.row.output) for r in results if r.status == "skipped"],
            "rows": [r.as_dict() for r in results]}


def outcome(manifest: Path, results: list[RowResult]) -> tuple[str, InputError | None]:
    """The batch in a line (written, skipped, failed), and the error to end with when a row failed."""
    counts = {status: sum(r.status == status for r in results) for status in ("written", "skipped", "failed")}
    line = f"{manifest}: {counts['written']} written, {counts['skipped']} skipped (finished), {counts['failed']} failed"
    failed = [str(r.row.line) for r in results if r.status == "failed"]
    error = InputError(manifest, f"{len(failed)} of {len(results)} rows failed (line {', '.join(failed)}); the others "
                                 "are written") if failed else None
    return line, error


def read_manifest(path: str | Path, output_dir: str | Path | None = None,
                  inputs: Iterable[Path | None] = ()) -> list[Row]:
    """The rows of a manifest, checked: columns, files present, outputs distinct and none an input (of any row,
    the manifest itself, or the other ``inputs`` of the batch: model, configuration)."""
    path = Path(path)
    header_line, columns, table = csv_table(path, read_input_text(path, "manifest", MANIFEST_LIMIT), "manifest")
    unknown = [c for c in columns if c not in COLUMNS]
    if unknown or any(c not in columns for c in REQUIRED):
        raise InputError(path, f"header {columns}: expected the columns {list(COLUMNS)} (query and output "
                               "required)", line=header_line)
    base, out_base = path.resolve().parent, Path(output_dir).resolve() if output_dir else path.resolve().parent
    rows, outputs = [], {}
    for n, cells in table:
        cell = dict(zip(columns, cells, strict=True))
        if not cell["query"] or not cell["output"]:
            raise InputError(path, "query and output must not be empty", line=n)

        def resolve(name: str, cell: dict[str, str] = cell) -> Path | None:
            value = cell.get(name, "")
            return (base / value).resolve() if value else None

        row = Row(n, (base / cell["query"]).resolve(), resolve("reference"), resolve("pairs"),
                  (out_base / cell["output"]).resolve())  # both checked non-empty above
        for p in (row.query, row.reference):
            if p is not None:
                try:
                    require_regular_file(p, "MCAP file")
                except InputError as exc:
                    raise InputError(path, str(exc), line=n) from None
        if row.pairs is not None and not row.pairs.exists():  # a pipe is fine: it is read once
            raise InputError(path, f"{row.pairs}: no such file", line=n)
        if row.output in outputs:
            raise InputError(path, f"output {row.output} is also the output of line {outputs[row.output]}", line=n)
        outputs[row.output] = n
        rows.append(row)
    if not rows:
        raise InputError(path, "manifest has a header but no rows")
    every_input = [path, *inputs, *dict.fromkeys(p for r in rows for p in r.inputs)]
    for r in rows:
        reason = overlap(r.output, every_input)
        if reason is not None:
            raise InputError(path, f"output {r.output} {reason}", line=r.line)
    for n, cells in table:
        named = dict(zip(columns, cells, strict=True))["output"]
        if not Path(os.path.normpath(out_base / named)).is_relative_to(out_base):  # ``..``, or a path elsewhere
            raise InputError(path, f"output {named!r} lies outside the output folder {out_base}: a row's output goes "
                                   "into it (give -o a folder that holds them all)", line=n)
    return rows


def expected_records(row: Row, config: AnnotateConfig, stage: FrameMatchingStage | list[FrameMatchingStage],
                     model_path: Path | None) -> dict[str, dict[str, str]]:
    """The metadata a finished output of ``row`` carries, less what only the run knows (pair count, time)."""
    reference = row.reference or row.query
    record = run_record(config, stage, row.query, reference, row.pairs, model_path, 0)
    with verification(False):  # the content ids as stored: no full read of every drive to skip a row
        provenance = provenance_record({"query": (row.query, True), "reference": (reference, True),
                                        "pairs_file": (row.pairs, False), "model": (model_path, False)}, __version__)
    return {METADATA_ANNOTATE: _comparable(record), METADATA_PROVENANCE: _comparable(provenance)}


def _comparable(record: dict[str, str]) -> dict[str, str]:
    """What a finished output must match: not what the run found (its pair count, time, the roles' topics and the
    encoding ``auto`` chose, which follow from the inputs its provenance names)."""
    return {k: v for k, v in record.items() if k not in ("n_pairs", "created_utc", "roles", "encoding")}


def output_state(row: Row, expected: dict[str, dict[str, str]]) -> str:
    """``absent``, ``finished`` (made from these inputs with this configuration) or ``stale``."""
    if not row.output.exists():
        return "absent"
    try:
        with not_inputs():  # the batch's own output, looked at: --overwrite may still replace it
            found = list_metadata(row.output)
    except InputError:  # not an MCAP file, or a damaged one
        return "stale"
    return "finished" if all(_comparable(found.get(name, {})) == want for name, want in expected.items()) else "stale"


@reading_once()  # a model or pair list named by several rows is read once
def run_batch(rows: list[Row], config: AnnotateConfig | None = None, model_path: str | Path | None = None,
              executor: PassExecutor | None = None, overwrite: bool = False,
              progress: Progress | None = None, strict: bool = False) -> list[RowResult]:
    """Annotate every row not finished yet; stale outputs are an error first unless ``overwrite``. Each row
    skips the messages it cannot use (``strict``: such a row fails) and counts them in its own report."""
    cfg = config or AnnotateConfig()
    tick = progress or (lambda *_: None)
    model_path = Path(model_path) if model_path is not None else None
    cache_dir = cfg.cache_dir if cfg.cache_dir is not None else default_cache_dir()
    try:
        stages = method_stages(cfg.matching, FrameCache(cache_dir))  # one model load (per method) for the whole batch
    except ValueError as exc:
        raise InputError("matching", str(exc)) from None
    states = {row: output_state(row, expected_records(row, cfg, stages, model_path)) for row in rows}
    stale = [row for row in rows if states[row] == "stale"]
    if stale and not overwrite:
        raise InputError(stale[0].output, f"exists, made from other inputs or settings ({len(stale)} such output(s)); "
                                          "--overwrite replaces them")
    for stage in stages:
        announce(stage)  # what it chose, once for every row: after the checks, before the work
    results = []
    for i, row in enumerate(rows):
        tick("rows", i, len(rows))
        if states[row] == "finished":
            results.append(RowResult(row, "skipped"))
            continue
        for stage in stages:  # counters per row (one cache)
            stage.extractions, stage.cache.stats = 0, CacheStats()

        def row_progress(step: str, done: int, total: int | None, name: str = row.output.name) -> None:
            tick(f"{name}: {step}", done, total)

        try:
            report = annotate(row.query, row.output, row.reference, row.pairs, model_path, cfg, row_progress,
                              stage=stages, executor=executor, problems=MessageProblems(strict=strict))
        except InputError as exc:
            results.append(RowResult(row, "failed", error=str(exc)))
            continue
        results.append(RowResult(row, "written", report))
    tick("rows", len(rows), len(rows))
    return results
