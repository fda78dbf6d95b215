"""Log times of a topic from an MCAP file's indexes, without decompressing a chunk.

The summary's chunk indexes point at the message-index records written after each chunk: one per channel,
(log time, offset) for every message of the chunk. Reading those gives every image time of a drive from a
few kilobytes instead of the images themselves (what pair selection needs). A file whose summary cannot
index it (:func:`~vpr_mcap.io.linear.messages_indexed`) is read the slow way, message by message.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import MessageIndex

from vpr_mcap.errors import InputError
from vpr_mcap.io.integrity import check_file
from vpr_mcap.io.linear import messages_indexed
from vpr_mcap.io.raw import INT64_MAX
from vpr_mcap.io.reader import iter_raw_messages

OP_MESSAGE_INDEX = 0x07


def topic_log_times(path: str | Path, topic: str) -> np.ndarray:
    """Sorted (N,) int64 log times of every message on ``topic`` (empty when the topic is absent)."""
    path = Path(path)
    check_file(path)
    with open(path, "rb") as stream:
        try:
            summary = make_reader(stream).get_summary()
        except (McapError, EOFError, ValueError) as exc:
            raise InputError(path, f"cannot read the summary ({type(exc).__name__}: {exc})") from None
        # no summary, chunk or message indexes, or channels not repeated
        if summary is None or not messages_indexed(summary):
            return _times_by_reading(path, topic)
        channels = [cid for cid, ch in summary.channels.items() if ch.topic == topic]
        offsets = [ci.message_index_offsets[cid] for ci in summary.chunk_indexes for cid in channels
                   if cid in ci.message_index_offsets]
        times: list[int] = []
        for offset in offsets:
            times.extend(t for t, _ in _message_index(stream, offset, path).records)
    # a time beyond int64 (MCAP's are unsigned) is no time here: its message is skipped when it is decoded
    return np.sort(np.array([t for t in times if t <= INT64_MAX], dtype=np.int64))


def _message_index(stream, offset: int, path: Path) -> MessageIndex:
    """The MessageIndex record at byte ``offset``."""
    stream.seek(offset)
    data = ReadDataStream(stream)
    try:
        if data.read1() != OP_MESSAGE_INDEX:
            raise InputError(path, f"no message index at byte {offset}, where the chunk index points")
        data.read8()  # record length
        return MessageIndex.read(data)
    except (McapError, EOFError) as exc:
        raise InputError(path, f"message index at byte {offset} is damaged ({type(exc).__name__})") from None


def _times_by_reading(path: Path, topic: str) -> np.ndarray:
    times = [raw.log_time_ns for raw in iter_raw_messages(path, [topic])]
    return np.sort(np.array([t for t in times if t <= INT64_MAX], dtype=np.int64))
