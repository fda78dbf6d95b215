"""The synthetic street as a synthesizer plugin (entry point ``synthetic`` of ``vpr_mcap.synthesizers``)."""

from __future__ import annotations

from pathlib import Path

from .config import SynthConfig
from .writer import Progress, folder_name, start_time_us, write_traversal


class SyntheticStreet:
    """Writes one traversal of the synthetic street in the RobotCar layout (options: :class:`SynthConfig`)."""

    Config = SynthConfig

    def target(self, out_dir: Path, config: SynthConfig) -> Path:
        """The traversal folder, named by the start time the seed and condition give."""
        return Path(out_dir) / folder_name(start_time_us(config))

    def write(self, out_dir: Path, config: SynthConfig, progress: Progress | None = None,
              overwrite: bool = False) -> Path:
        return write_traversal(out_dir, config, progress, overwrite)
