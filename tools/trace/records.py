"""Read a trace into decoded records, reporting every frame that is not ours."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from wsan_nav.bus.trace import TraceFrame, TraceProblem, read_trace
from wsan_nav.firmware.frames import Codec, FrameError
from wsan_nav.firmware.hal import Frame

INTERNAL_NAMES = frozenset({"ADC_SAMPLE", "MOVE_CMD"})  # the UGV internal channel's frames
#: The most frames and problems a trace may hold to be read into memory (``verify``
#: needs it whole; ``decode`` and ``stats`` stream): 2.6 times the 190,565 frames of a
#: 20,000-node ``wsan navigate`` (whose verify peaks at 0.84 GB; records take about
#: 0.7 KB each, 0.35 GB at the limit). A larger trace, such as a gzip bomb, is refused
#: in one line naming it before verify begins.
MAX_FRAMES = 500_000
#: The environment variable that sets another limit (a whole number of frames).
MAX_FRAMES_VARIABLE = "WSAN_TRACE_MAX_FRAMES"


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
    trace has one starting "incomplete trace". The end-of-trace record is no record.
    Past ``max_frames()`` of them, ``ValueError`` naming the trace."""
    records, problems = [], []
    for item in within_memory(decoded_records(path), path):
        (problems if isinstance(item, TraceProblem) else records).append(item)
    return records, problems


def max_frames() -> int:
    """The most frames and problems ``within_memory`` lets through: ``MAX_FRAMES``, or
    the environment's ``MAX_FRAMES_VARIABLE``."""
    text = os.environ.get(MAX_FRAMES_VARIABLE)
    if text is None:
        return MAX_FRAMES
    try:
        limit = int(text)
    except ValueError:
        limit = 0
    if limit < 1:
        raise ValueError(f"{MAX_FRAMES_VARIABLE}={text[:40]!r}: expected a whole number of frames")
    return limit


def within_memory(items: Iterable, path: str | Path) -> Iterator:
    """``items`` of a trace read into memory, as they come; ``ValueError`` naming the
    trace ``path`` once they are more than ``max_frames()``, before memory runs out."""
    limit = max_frames()
    for count, item in enumerate(items, 1):
        if count > limit:
            raise ValueError(
                f"{path}: more than {limit:,} frames and problems, too many to read into memory "
                f"(a bigger trace than wsan-nav makes; {MAX_FRAMES_VARIABLE} sets the limit)"
            )
        yield item
