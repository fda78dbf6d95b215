"""The streaming stage interface: consume decoded messages in log-time order, emit messages, flush at the end.

A processor names the topics it reads; the runner (:mod:`vpr_mcap.processors.runner`) decodes only those,
copies the input through, and writes whatever processors emit. Third-party processors register a class
in the ``vpr_mcap.processors`` entry-point group (:mod:`vpr_mcap.registry`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

@dataclass
class Emitted:
    """A message a processor produced: written on ``topic`` at ``log_time_ns`` (may be earlier than the
    message that triggered it, e.g. a frame held back until its LiDAR window was complete)."""

    topic: str
    log_time_ns: int
    message: Any  # a protobuf message (foxglove.* or vpr.*)


class Processor(ABC):
    """One streaming stage. Subclasses set ``name`` and ``topics`` and implement :meth:`process`."""

    name: str = "processor"
    topics: tuple[str, ...] = ()  # topics this processor wants to see (decoded)

    @abstractmethod
    def process(self, topic: str, log_time_ns: int, message: Any) -> Iterable[Emitted]:
        """Consume one message of :attr:`topics`; return the messages it completes (often none)."""

    def flush(self) -> Iterable[Emitted]:
        """End of input: return everything still held back."""
        return ()

    def metadata(self) -> dict[str, str]:
        """Configuration to record in the output's ``vpr_mcap.<name>`` metadata (empty: none)."""
        return {}
