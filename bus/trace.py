"""Frame traces: record every frame of every channel with python-can's writers, and
read traces back robustly (a bad line is reported with its number, not fatal).

Formats follow the file extension, as in ``can.Logger``: ``.log`` (candump),
``.asc``, ``.blf``, ``.csv``, ``.trc``. Channels are named in ``.log`` traces and
numbered (0 = network, 1 = UGV internal) in the others; python-can's ``.csv`` has no
channel column, so there the channel is told by the message type.
"""

from __future__ import annotations

import io
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can

from wsan_nav.bus.medium import drain
from wsan_nav.dbc import TYPE_MASK

FORMATS = (".log", ".asc", ".blf", ".csv", ".trc")
NETWORK, INTERNAL, SIMULATION = "net", "ugv", "sim"
_NUMBERED = {NETWORK: 0, INTERNAL: 1, SIMULATION: 2}
_FIRST_INTERNAL_TYPE = 0x100 << 15  # MOVE_CMD and ADC_SAMPLE live from here up
_FIRST_SIMULATION_TYPE = 0x200 << 15  # SIM_EVENT: recorded, never sent on a device bus


def check_trace_path(path: str | Path) -> Path:
    """The path, if its extension names a supported format."""
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise ValueError(f"{path}: trace format must be one of {', '.join(FORMATS)}")
    return path


class TraceRecorder:
    """Taps channels with one unfiltered bus each and writes what they carry.

    The runtime calls ``poll()`` after every step; frames are written in timestamp
    order (the emulation's clock), kept monotone.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = check_trace_path(path)
        self._named = self.path.suffix.lower() == ".log"
        self._writer = can.Logger(str(self.path))
        self._taps: list[tuple[str, can.BusABC]] = []
        self._last = 0.0
        self._lock = threading.Lock()
        self.frames = 0

    def tap(self, bus: can.BusABC, label: str) -> None:
        """Record everything ``bus`` receives, under channel ``label`` ("net"/"ugv")."""
        self._taps.append((label, bus))

    def poll(self) -> None:
        """Write every frame the taps hold now."""
        with self._lock:
            batch = []
            for order, (label, bus) in enumerate(self._taps):
                for arrival, message in enumerate(drain(bus)):
                    batch.append((message.timestamp, order, arrival, label, message))
            batch.sort(key=lambda item: item[:3])
            for timestamp, _, _, label, message in batch:
                self._last = max(self._last, timestamp)
                record = can.Message(
                    timestamp=self._last,
                    arbitration_id=message.arbitration_id,
                    is_extended_id=message.is_extended_id,
                    is_remote_frame=message.is_remote_frame,
                    is_error_frame=message.is_error_frame,
                    channel=label if self._named else _NUMBERED.get(label, 0),
                    dlc=message.dlc,
                    data=message.data,
                    is_rx=True,
                    check=False,
                )
                self._writer.on_message_received(record)  # received frames stay untouched
                self.frames += 1

    def event(self, can_id: int, data: bytes, timestamp: float) -> None:
        """Record a simulation event (e.g. an injected fault) on channel "sim"."""
        self.poll()
        with self._lock:
            self._last = max(self._last, timestamp)
            record = can.Message(
                timestamp=self._last,
                arbitration_id=can_id,
                is_extended_id=True,
                channel=SIMULATION if self._named else _NUMBERED[SIMULATION],
                data=data,
                is_rx=True,
                check=False,
            )
            self._writer.on_message_received(record)
            self.frames += 1

    def close(self) -> None:
        """Write what is left, close the file and the tap buses."""
        self.poll()
        self._writer.stop()
        for _, bus in self._taps:
            bus.shutdown()
        self._taps = []


@dataclass(frozen=True)
class TraceFrame:
    """One frame read from a trace."""

    line: int
    timestamp: float
    channel: str
    can_id: int
    extended: bool
    data: bytes
    remote: bool = False
    error: bool = False


@dataclass(frozen=True)
class TraceProblem:
    """Something in a trace that is not a readable frame, and where."""

    line: int
    message: str


def read_trace(path: str | Path) -> Iterator[TraceFrame | TraceProblem]:
    """Every frame of a trace, and a ``TraceProblem`` for every unreadable part.

    Raises ``FileNotFoundError`` or ``ValueError`` (unknown format) before reading.
    """
    path = check_trace_path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if path.stat().st_size == 0:
        yield TraceProblem(0, "empty trace")
        return
    if suffix in (".log", ".csv"):
        yield from _read_by_line(path, suffix)
    else:
        yield from _read_whole(path)


def _to_frame(line: int, message: can.Message, suffix: str) -> TraceFrame:
    channel = message.channel
    if suffix == ".csv" or channel is None:
        kind = message.arbitration_id & TYPE_MASK if message.is_extended_id else 0
        channel = (
            SIMULATION
            if kind >= _FIRST_SIMULATION_TYPE
            else INTERNAL
            if kind >= _FIRST_INTERNAL_TYPE
            else NETWORK
        )
    elif isinstance(channel, int):
        if suffix == ".trc":
            channel -= 1  # python-can writes TRC channels 1-based and reads them back as is
        channel = {0: NETWORK, 1: INTERNAL, 2: SIMULATION}.get(channel, str(channel))
    return TraceFrame(
        line,
        float(message.timestamp),
        str(channel),
        message.arbitration_id,
        message.is_extended_id,
        bytes(message.data or b""),
        message.is_remote_frame,
        message.is_error_frame,
    )


def _read_by_line(path: Path, suffix: str) -> Iterator[TraceFrame | TraceProblem]:
    reader_class = can.CanutilsLogReader if suffix == ".log" else can.CSVReader
    with path.open("r", errors="replace") as lines:
        header = ""
        for number, text in enumerate(lines, start=1):
            if suffix == ".csv" and number == 1:
                header = text
                continue
            if not text.strip():
                continue
            try:
                messages = list(reader_class(io.StringIO(header + text)))
            except Exception as error:  # python-can readers raise anything on bad input
                yield TraceProblem(number, f"unreadable line ({type(error).__name__}: {error})")
                continue
            if len(messages) != 1:
                yield TraceProblem(number, "unreadable line")
                continue
            yield _to_frame(number, messages[0], suffix)


def _read_whole(path: Path) -> Iterator[TraceFrame | TraceProblem]:
    suffix, count = path.suffix.lower(), 0
    try:
        with can.LogReader(str(path)) as reader:
            for message in reader:
                count += 1
                yield _to_frame(count, message, suffix)
    except Exception as error:  # a truncated or corrupted binary/text file
        yield TraceProblem(
            count + 1, f"trace unreadable from here ({type(error).__name__}: {error})"
        )
