"""Read a trace into decoded records, reporting every frame that is not ours."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from wsan_nav.bus.trace import TraceFrame, TraceProblem, read_trace
from wsan_nav.firmware.frames import Codec, FrameError
from wsan_nav.firmware.hal import Frame

INTERNAL_NAMES = frozenset({"ADC_SAMPLE", "MOVE_CMD"})  # the UGV internal channel's frames


@dataclass(frozen=True)
class Record:
    """A decoded frame of a trace."""

    line: int
    timestamp: float
    channel: str
    sender: int
    name: str
    signals: dict[str, int]
    frame: TraceFrame


def decoded_records(
    path: str | Path, codec: Codec | None = None
) -> Iterator[Record | TraceProblem]:
    """Every frame of the trace decoded with the DBC, or a problem with its line,
    streamed: memory does not grow with the trace."""
    codec = codec or Codec()
    for item in read_trace(path):
        yield item if isinstance(item, TraceProblem) else decode(item, codec)


def decode(item: TraceFrame, codec: Codec) -> Record | TraceProblem:
    """One frame, read with the DBC (a problem if it is not one of ours)."""
    if item.error or item.remote:
        kind = "error frame" if item.error else "remote frame"
        return TraceProblem(item.line, f"{kind} 0x{item.can_id:X} on {item.channel}")
    try:
        decoded = codec.decode(Frame(item.can_id, item.data, item.extended))
    except FrameError as error:
        return TraceProblem(item.line, str(error))
    return Record(
        item.line,
        item.timestamp,
        item.channel,
        decoded.sender,
        decoded.name,
        decoded.signals,
        item,
    )


def load(path: str | Path) -> tuple[list[Record], list[TraceProblem]]:
    """All records of a trace in file order, and all its problems: an incomplete
    trace has one starting "incomplete trace". The end-of-trace record is no record."""
    records, problems = [], []
    for item in decoded_records(path):
        (problems if isinstance(item, TraceProblem) else records).append(item)
    return records, problems
