"""Run streaming processors over a drive: copy it through and interleave what the processors emit."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap_protobuf.decoder import DecoderFactory

from vpr_mcap.errors import InputError
from vpr_mcap.io.reader import copy_metadata, iter_raw_messages
from vpr_mcap.io.writer import McapWriter
from vpr_mcap.processors.base import Emitted, Processor

# progress(log_time_ns of the message just handled); the CLI turns it into a progress bar
Progress = Callable[[int], None]


@dataclass
class RunReport:
    """Messages read and written, per topic."""

    read: int = 0
    emitted: dict[str, int] = field(default_factory=dict)


def run_processors(
    input_path: str | Path,
    output_path: str | Path,
    processors: Sequence[Processor],
    copy_input: bool = True,
    progress: Progress | None = None,
) -> RunReport:
    """Stream ``input_path`` once through ``processors`` into ``output_path`` (written atomically).

    With ``copy_input`` every input message and metadata record is copied unchanged, so the output
    opens in a viewer with the processors' channels over the sensor data.
    """
    input_path, output_path = Path(input_path), Path(output_path)
    if input_path.resolve() == output_path.resolve():
        raise InputError(output_path, "output must differ from the input file")
    wanted = {topic for p in processors for topic in p.topics}
    decoders: dict[int, Callable[[bytes], Any]] = {}
    factory = DecoderFactory()
    report = RunReport()
    with McapWriter(output_path) as writer:
        if copy_input:
            copy_metadata(input_path, writer)
        for p in processors:
            if meta := p.metadata():
                writer.add_metadata(f"vpr_mcap.{p.name}", meta)
        topics = None if copy_input else sorted(wanted)
        for raw in iter_raw_messages(input_path, topics):
            report.read += 1
            if copy_input:
                writer.write_raw(raw)
            if raw.topic in wanted:
                message = _decode(raw, decoders, factory, input_path)
                for p in processors:
                    if raw.topic in p.topics:
                        _write(writer, p.process(raw.topic, raw.log_time_ns, message), report)
            if progress is not None:
                progress(raw.log_time_ns)
        for p in processors:
            _write(writer, p.flush(), report)
    return report


def _decode(raw: Any, decoders: dict[int, Callable[[bytes], Any]], factory: DecoderFactory, path: Path) -> Any:
    """Decode a raw protobuf message, one decoder per schema."""
    if raw.schema is None:
        raise InputError(path, f"{raw.topic}: message has no schema to decode it with")
    decoder = decoders.get(raw.schema.id)
    if decoder is None:
        decoder = factory.decoder_for(raw.message_encoding, raw.schema)
        if decoder is None:
            raise InputError(path, f"{raw.topic}: cannot decode {raw.message_encoding!r} messages")
        decoders[raw.schema.id] = decoder
    return decoder(raw.data)


def _write(writer: McapWriter, emitted: Any, report: RunReport) -> None:
    for e in emitted:
        e: Emitted
        writer.write(e.topic, e.message, e.log_time_ns)
        report.emitted[e.topic] = report.emitted.get(e.topic, 0) + 1
