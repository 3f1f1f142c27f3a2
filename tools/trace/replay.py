"""Play a trace onto python-can buses, with python-can's player machinery: onto one bus,
or each trace channel onto its own (``canplayer vcan0=net0 vcan1=ugv1``), once or in a
loop (``canplayer -l``)."""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import can

from wsan_nav.bus.factory import BusConfig
from wsan_nav.bus.trace import (
    CHANNELS,
    STDIN,
    TraceFrame,
    TraceProblem,
    _channel_of_type,
    first_channel,
    read_trace,
    trace_format,
)

#: The formats that number their channels, and the number each writes in the file for
#: python-can's channel 0 (ASC and BLF count from 1 in the file; python-can reads them
#: from 0; its TRC reader reads the file's number as it is, and so does its MF4 reader).
NUMBERED_FORMATS = {".asc": 1, ".blf": 1, ".trc": 0, ".mf4": 0}


def channel_numbering(
    path: str | Path, numbers: Mapping[int, str]
) -> Callable[[TraceFrame], TraceFrame]:
    """Rename each frame's channel by the number the file gives it (``--channels
    net=1,ugv=2``: the number as the file holds it, as the tools that write the format
    show it); a frame on a number not named is told from its message type, as in a
    format without channels. Only for formats that number their channels."""
    suffix = "-" if str(path) == STDIN else trace_format(path)
    if suffix not in NUMBERED_FORMATS:
        raise ValueError(
            f"--channels: {path} does not number its channels (a .log names them, a .csv "
            f"has none: they are told from the message type); --channels is for "
            f"{', '.join(NUMBERED_FORMATS)}"
        )
    shift = NUMBERED_FORMATS[suffix] + first_channel(path)  # our reading took it off

    def renumber(frame: TraceFrame) -> TraceFrame:
        if frame.channel in CHANNELS:
            read: int | None = CHANNELS.index(frame.channel)
        else:
            read = int(frame.channel) if frame.channel.lstrip("-").isdigit() else None
        label = None if read is None else numbers.get(read + shift)
        if label is None:
            message = can.Message(arbitration_id=frame.can_id, is_extended_id=frame.extended)
            label = _channel_of_type(message)
        return dataclasses.replace(frame, channel=label)

    return renumber


def trace_messages(
    path: str | Path,
    problems: list[TraceProblem],
    only: str | None = None,
    numbering: Callable[[TraceFrame], TraceFrame] | None = None,
) -> Iterator[can.Message]:
    """The trace's frames as python-can messages (optionally one channel's), read as
    they are played, each with its trace channel as its ``channel``; what is not a
    frame goes to ``problems``. The end-of-trace record is not a frame: it is never
    played."""
    for item in read_trace(path):
        if isinstance(item, TraceProblem):
            problems.append(item)
            continue
        if numbering is not None:
            item = numbering(item)
        if only is None or item.channel == only:
            yield can.Message(
                timestamp=item.timestamp,
                arbitration_id=item.can_id,
                is_extended_id=item.extended,
                is_remote_frame=item.remote,
                is_error_frame=item.error,
                channel=item.channel,
                data=None if item.remote else item.data,
                dlc=len(item.data) if not item.remote else 0,
            )


MAX_GAP_S = 5.0  # the longest pause a real-time replay keeps


@dataclass
class Replay:
    """A replay's progress, kept up to date while it plays (so that an interrupted one
    can still say what it did): frames sent per trace channel, frames of channels not
    played, loops begun, and the trace's problems (read on the first loop only)."""

    sent: Counter[str] = field(default_factory=Counter)
    skipped: Counter[str] = field(default_factory=Counter)
    loops: int = 0
    problems: list[TraceProblem] = field(default_factory=list)

    @property
    def total(self) -> int:
        return sum(self.sent.values())


def play(
    path: str | Path,
    buses: Mapping[str | None, can.BusABC],
    progress: Replay,
    realtime: bool = True,
    loops: int | None = 1,
    numbering: Callable[[TraceFrame], TraceFrame] | None = None,
) -> Replay:
    """Send the trace's frames, each onto ``buses[its channel]`` (or ``buses[None]``,
    one bus for every channel; a channel with neither is not played, only counted),
    with their original spacing across channels (``realtime``: one ``can.MessageSync``
    over the merged stream, as ``python -m can.player`` does) or as fast as possible.
    A pause longer than ``MAX_GAP_S`` in the trace is played as ``MAX_GAP_S``
    (python-can's ``skip``), so a stray timestamp cannot stall the replay for ever.

    ``loops`` times (None: until interrupted), the time base restarting each time; a
    loop that plays nothing ends the replay (nothing would ever be played)."""
    if loops is not None and loops < 1:
        raise ValueError("loops must be at least 1")
    if loops != 1 and str(path) == STDIN:
        raise ValueError("--loop: standard input cannot be read twice")
    while loops is None or progress.loops < loops:
        progress.loops += 1
        problems: list[TraceProblem] = progress.problems if progress.loops == 1 else []
        before = progress.total
        wanted = _played(trace_messages(path, problems, numbering=numbering), buses, progress)
        for message in can.MessageSync(wanted, timestamps=realtime, gap=0.0, skip=MAX_GAP_S):
            buses.get(message.channel, buses.get(None)).send(message)
            progress.sent[message.channel] += 1
        if progress.total == before:
            break
    return progress


def _played(
    messages: Iterator[can.Message], buses: Mapping[str | None, can.BusABC], progress: Replay
) -> Iterator[can.Message]:
    """The messages some bus takes; the others counted as skipped (on the first loop)."""
    for message in messages:
        if message.channel in buses or None in buses:
            yield message
        elif progress.loops == 1:
            progress.skipped[message.channel] += 1


def replay(
    path: str | Path,
    bus_config: BusConfig,
    realtime: bool = True,
    only: str | None = None,
    bus: can.BusABC | None = None,
) -> tuple[int, list[TraceProblem]]:
    """Send the trace's frames (optionally one channel's) onto one bus, once: the
    frames sent and the trace's problems (see ``play``)."""
    own = bus is None
    bus = bus or bus_config.open()
    try:
        progress = play(path, {only: bus}, Replay(), realtime)
    finally:
        if own:
            bus.shutdown()
    return progress.total, progress.problems
