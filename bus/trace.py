"""Frame traces: record every frame of every channel with python-can's writers, and
read traces back robustly (a bad line is reported with its number, not fatal).

Formats follow the file extension, as in ``can.Logger``: ``.log`` (candump; ``.log.gz``
compressed; ``-`` reads candump lines from standard input), ``.asc``, ``.blf``, ``.csv``,
``.trc``, ``.mf4`` (with asammdf). Channels are named in ``.log`` traces (``net0``,
``ugv1``, ``sim2``: the digits are the numbers of the others) and numbered (0 = network,
1 = UGV internal, 2 = simulation; in ``.mf4`` from 1, asammdf's bus channel 0 meaning
"any") in the others; where none of ours is carried (``.csv``, another tool's names),
the channel is told by the message type.

Frames are stamped on the emulation's clock from ``TRACE_EPOCH_S``, not from 0 (can-utils'
``log2asc`` takes a first frame at 0 s for "no time yet"), and read back from 0. A trace
on another clock's time of day (``candump -L``, ``asc2log``) reads from its first frame,
as an ``.asc`` always does (python-can's and log2asc's writers stamp from the first frame).

A trace is never half-written at its path. The recorder writes a partial file next
to it, named so that it is recognisable and still read by its suffix (``run.log`` is
written as ``run.<pid>.partial.log``), and renames it into place only when the run
completes (``close()``), after an end-of-trace record: ``SIM_TRACE_END`` on channel
``sim``, counting the frames before it. A run that does not complete keeps its partial
file (``abort()``, or a killed process), and the reader reports any trace without a
correct end record as incomplete: cut short, interrupted, or recorded by another tool.
A trace at a symbolic link is its target's (the link stays a link). One into a FIFO, a
character device or ``-`` (candump lines on standard output) is written through as it
is recorded, in the formats that never seek back (``STREAMED``), and never replaced: its
reader tells it complete by the same end record (``bus/outputs.py``: which path is what).
"""

from __future__ import annotations

import contextlib
import gc
import gzip
import importlib.util
import io
import math
import os
import sys
import threading
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import can

from wsan_nav.bus.channels import CHANNELS, INTERNAL, NETWORK, SIMULATION
from wsan_nav.bus.frames import to_message
from wsan_nav.bus.medium import drain
from wsan_nav.bus.outputs import OutputError, Target, output_target, stream_output
from wsan_nav.bus.segment import FIRST_SIMULATION_TYPE
from wsan_nav.dbc import (
    FORMER_LAYOUTS,
    SENDER_BITS,
    SIM_SENDER,
    TYPE_MASK,
    dbc_version,
    layout_text,
)
from wsan_nav.dbc.protocol import on_channel
from wsan_nav.firmware.frames import Codec, FrameError
from wsan_nav.firmware.hal import Frame

FORMATS = (".log", ".log.gz", ".asc", ".blf", ".csv", ".trc")  # recorded and read
#: the formats python-can writes front to back: a FIFO or a device can take them as they
#: come (a BLF's header is rewritten at the end, an MF4 is written whole from memory)
STREAMED = (".log", ".log.gz", ".asc", ".csv", ".trc")
#: recorded as a partial ``.log`` and converted when complete: python-can's MF4 writer
#: keeps every frame in memory until it closes, so a killed run would leave no partial file
CONVERTED = (".mf4",)
#: The bus channel an ``.mf4`` gives the network; the others follow. asammdf reads bus
#: channel 0 as "any channel", so none of ours is 0 (traces before this numbered from 0,
#: and still read).
MF4_FIRST_CHANNEL = 1
#: wsan-nav stamps its traces on the emulation's clock from this instant (2001-09-09
#: 01:46:40 UTC), not from 0: log2asc starts an .asc at the first frame whose seconds
#: are not 0 (a header per frame before it, each frame at 0.000000). Read back from 0.
TRACE_EPOCH_S = 1_000_000_000
#: A trace whose first frame lies from ``TRACE_EPOCH_S`` up to this much later is on the
#: emulation's clock (115 days: no emulated run lasts that long).
EMULATED_SPAN_S = 10_000_000
#: A first frame from this time on (1973), not on the emulation's clock, is on another
#: clock's time of day (``candump -L``, ``asc2log``): the trace reads from its first frame.
TIME_OF_DAY_S = 100_000_000
STDIN = "-"  # read_trace("-"): candump lines (``candump -L``) from standard input
END_RECORD = "SIM_TRACE_END"
INCOMPLETE = "incomplete trace"
#: Longest text line read: a frame takes under 200 characters in every text format.
MAX_LINE = 4096
_NUMBERED = {label: number for number, label in enumerate(CHANNELS)}
#: a ``.log``'s interface names: the label, and the number python-can's writers of the
#: numbered formats read from its digits (``channel2int``), so conversions keep the split
LOG_NAMES = {label: f"{label}{number}" for label, number in _NUMBERED.items()}
_LABELS = {**{name: label for label, name in LOG_NAMES.items()}, **{c: c for c in CHANNELS}}
_CLASSIC_MAX_BYTES = 8
_STANDARD_ID_MAX, _EXTENDED_ID_MAX = (1 << 11) - 1, (1 << 29) - 1
_CODEC = Codec()
END_ID = _CODEC.frame_id(END_RECORD, SIM_SENDER)
#: MOVE_CMD and ADC_SAMPLE (the UGV internal channel) live from the lowest of them up
#: the end record's id in each former frame-id layout (message types numbered as now,
#: sent by that layout's SIM_SENDER, its highest id): a trace of one is refused
FORMER_END_IDS = {
    (END_ID & TYPE_MASK) >> SENDER_BITS << bits | (1 << bits) - 1: version
    for version, bits in FORMER_LAYOUTS.items()
}
_FIRST_INTERNAL_TYPE = min(_CODEC.frame_id(name, 0) for name in on_channel("internal"))


class TraceLayoutError(ValueError):
    """A trace recorded with a former frame-id layout: its ids mean other messages and
    senders, so it is refused, not read."""

    def __init__(self, name: str, version: str) -> None:
        super().__init__(
            f"{name}: recorded with the frame ids of {layout_text(version)}, not this DBC's "
            f"{layout_text(dbc_version())}: its ids name other messages and senders; "
            "record it again"
        )


def trace_format(path: str | Path) -> str:
    """A trace's format: its suffix (``.log.gz``: gzip-compressed candump lines; ``-``,
    standard input or output: candump lines)."""
    if str(path) == STDIN:
        return ".log"
    name = Path(path).name.lower()
    return ".log.gz" if name.endswith(".log.gz") else Path(name).suffix


def check_trace_path(path: str | Path, reading: bool = False) -> Path:
    """The path, if its extension names a format recorded and read (``.mf4`` needs
    asammdf); ``reading`` is kept for the callers' sake: every format is both."""
    path = Path(path)
    fmt, known = trace_format(path), FORMATS + CONVERTED
    if fmt not in known:
        raise ValueError(f"{path}: trace format must be one of {', '.join(known)}")
    if fmt == ".mf4" and importlib.util.find_spec("asammdf") is None:
        raise ValueError(f"{path}: .mf4 traces need asammdf (pip install asammdf)")
    return path


def check_trace_output(path: str | Path, option: str = "--trace") -> Target:
    """Where a trace to record at ``path`` goes (``bus.outputs``), if its format can go
    there: ``OutputError`` for a BLF or an MF4 into a FIFO, a device or ``-``."""
    try:
        path = check_trace_path(path)
    except ValueError as error:
        raise OutputError(f"{option}: {error}") from None
    target = output_target(path, option)
    fmt = trace_format(path)
    if target.stream and fmt not in STREAMED:
        where = "standard output" if target.stdout else f"{path}, not a regular file"
        raise OutputError(
            f"{option}: a {fmt} trace is not written front to back, so it cannot go to "
            f"{where}: record a regular file, or a {', '.join(STREAMED)} trace"
        )
    return target


def _writer(path: Path) -> can.io.generic.MessageWriter:
    """python-can's writer of the format (``can.Logger`` takes a ``.gz`` name of exactly
    two suffixes, which a partial file's name is not: ``.log.gz`` is opened here)."""
    if trace_format(path) == ".log.gz":
        return can.CanutilsLogWriter(gzip.open(path, "wt", encoding="ascii"))
    return can.Logger(str(path))


def _stream_writer(target: Target, fmt: str, stack: contextlib.ExitStack):
    """python-can's writer of the format onto a stream it does not open itself (a FIFO,
    a device, standard output: ``bus.outputs.stream_output``), closed with ``stack``."""
    if fmt == ".log.gz":
        raw = stack.enter_context(stream_output(target, "wb"))
        return can.CanutilsLogWriter(gzip.open(raw, "wt", encoding="ascii"))
    handle = stack.enter_context(stream_output(target, "w", encoding="ascii"))
    return can.io.logger.MESSAGE_WRITERS[fmt](handle)


def partial_trace_path(path: str | Path) -> Path:
    """Where this process writes the trace ``path`` until it is complete: next to
    it, marked partial, with the same suffix (``run.log`` -> ``run.<pid>.partial.log``)."""
    path = Path(path)
    fmt = trace_format(path)
    stem = path.name[: len(path.name) - len(fmt)] if fmt else path.name
    return path.with_name(f"{stem}.{os.getpid()}.partial{path.name[len(stem) :]}")


class Taps:
    """Channels tapped with one unfiltered bus each, read in time order: what a trace
    recorder writes and a live view (``tools/view/live.py``) draws.

    Frames are stamped with their bus timestamps (the emulation's clock) or, with
    ``clock``, its reading when taken (buses whose timestamps come from other clocks,
    as in a rehearsal; ``observe`` sees each frame first, e.g. the time base's
    SYNC/FUP). ``SIM_*`` frames are labelled ``sim`` whichever bus carried them.
    """

    def __init__(
        self,
        clock: Callable[[], float] | None = None,
        observe: Callable[[can.Message], object] | None = None,
    ) -> None:
        self._clock = clock
        self._observe = observe
        self._taps: list[tuple[str, can.BusABC]] = []

    def tap(self, bus: can.BusABC, label: str) -> None:
        """Read everything ``bus`` receives, under channel ``label`` ("net"/"ugv")."""
        if label not in CHANNELS:
            raise ValueError(f"trace channel must be one of {', '.join(CHANNELS)}, not {label!r}")
        self._taps.append((label, bus))

    def take(self, wait_s: float = 0.0) -> list[tuple[float, str, can.Message]]:
        """Every frame the taps hold now, as (stamp, label, message) in stamp order;
        with ``wait_s``, after waiting up to that long for one on the first tap, so that
        a reader of its own sleeps on the socket instead of polling it (polling took
        enough CPU from a rehearsal on an emulated VM to change it)."""
        batch = []
        if wait_s > 0 and self._taps:
            label, bus = self._taps[0]
            message = bus.recv(timeout=wait_s)
            if message is not None:
                self._add(batch, -1, -1, label, message)
        for order, (label, bus) in enumerate(self._taps):
            for arrival, message in enumerate(drain(bus)):
                self._add(batch, order, arrival, label, message)
        if not batch:  # most calls: the runtime asks after every step
            return batch
        batch.sort(key=lambda item: item[:3])
        return [(stamp, label, message) for stamp, _, _, label, message in batch]

    def _add(self, batch: list, order: int, arrival: int, label: str, message: can.Message) -> None:
        if self._observe is not None:
            self._observe(message)
        stamp = message.timestamp if self._clock is None else self._clock()
        batch.append((stamp, order, arrival, label_of(label, message), message))

    def shut(self) -> None:
        """Shut every tap; the first that fails is raised once all were tried (a bus
        whose server died: python-can-remote's ``shutdown`` raises, and the bus is
        then marked shut, so that it is not tried again, noisily, at exit)."""
        taps, self._taps = self._taps, []
        failure = None
        for _, bus in taps:
            try:
                bus.shutdown()
            except Exception as error:
                can.BusABC.shutdown(bus)
                failure = failure or error
        if failure is not None:
            raise failure


def label_of(label: str, message: can.Message) -> str:
    """The trace channel of a frame a tap on channel ``label`` read: ``sim`` for the
    simulation's own frames, whichever bus carried them."""
    simulated = (
        message.is_extended_id and message.arbitration_id & TYPE_MASK >= FIRST_SIMULATION_TYPE
    )
    return SIMULATION if simulated else label


class TraceRecorder:
    """Taps channels with one unfiltered bus each and writes what they carry.

        The runtime calls ``poll()`` after every step; frames are written in timestamp
        order (the emulation's clock), kept monotone. With ``clock``, frames are stamped
        with its reading when polled instead (for buses whose timestamps come from other
        clocks, as in a rehearsal; ``observe`` sees each frame first, e.g. the time base's
    SYNC/FUP). ``SIM_*`` frames go on channel ``sim`` whichever bus
        carried them. The file is complete only after ``close()``; until then, and after
        ``abort()``, it is the partial file ``partial``, next to the file it replaces (a
        link's target). A stream (a FIFO, a device, ``-``) is written through: ``partial``
        is the stream itself, complete once it carries the end record.
    """

    def __init__(
        self,
        path: str | Path,
        clock: Callable[[], float] | None = None,
        observe: Callable[[can.Message], object] | None = None,
    ) -> None:
        self.path = check_trace_path(path)
        self._target = check_trace_output(self.path, "trace")
        self._opened = contextlib.ExitStack()
        fmt = trace_format(self.path)
        if self._target.stream:
            self.partial = self.path
            self._writer = _stream_writer(self._target, fmt, self._opened)
        else:
            real = self._target.path
            recorded = real.with_suffix(".log") if fmt in CONVERTED else real
            self.partial = partial_trace_path(recorded)
            self._writer = _writer(self.partial)
        self._named = trace_format(self.partial) in (".log", ".log.gz")
        self._taps = Taps(clock, observe)
        self._last = 0.0
        self._lock = threading.Lock()
        self._finished: Path | None = None
        self.frames = 0

    def tap(self, bus: can.BusABC, label: str) -> None:
        """Record everything ``bus`` receives, under channel ``label`` ("net"/"ugv")."""
        self._taps.tap(bus, label)

    def poll(self) -> None:
        """Write every frame the taps hold now."""
        with self._lock:
            if self._finished is not None:
                return
            for timestamp, label, message in self._taps.take():
                self._write(label, message, timestamp)
                self.frames += 1

    def event(self, can_id: int, data: bytes, timestamp: float) -> None:
        """Record a simulation event (e.g. an injected fault) on channel "sim"."""
        self.poll()
        with self._lock:
            if self._finished is not None:
                return
            self._write(SIMULATION, _message(can_id, data), timestamp)
            self.frames += 1

    def close(self) -> Path:
        """Complete the trace: write the frames left and the end record, flush, sync
        and rename the partial file into place. Returns the trace's path.

        After ``abort()`` (or a second call) it does nothing and returns where the
        file is: the first of ``close()`` and ``abort()`` decides.
        """
        self.poll()
        with self._lock:
            if self._finished is None:
                end = _CODEC.encode(END_RECORD, SIM_SENDER, Frames=self.frames)
                self._write(SIMULATION, _message(end.can_id, end.data), self._last)
                self._stop_writer()
                if not self._target.stream:
                    self._put_in_place()
                self._finished = self.path
                self._taps.shut()
            return self._finished

    def abort(self) -> Path:
        """Stop recording, without an end record: the run did not finish. What was
        written stays in the partial file (readers report it incomplete); returns its
        path. The trace's path keeps its previous file, or none."""
        with self._lock:
            if self._finished is None:
                self._stop_writer(complete=False)
                self._finished = self.partial
                self._taps.shut()
            return self._finished

    def _stop_writer(self, complete: bool = True) -> None:
        """Close the writer (and a stream's descriptor). A stream whose reader went
        away fails a complete trace (its reader lacks the end) and not an aborted one."""
        try:
            with self._opened:  # a stream's descriptor (nothing for a file)
                self._writer.stop()
        except BrokenPipeError:
            if complete:
                raise self._gone() from None

    def _gone(self) -> OutputError:
        return OutputError(f"trace {self.path}: its reader went away (a broken pipe)")

    def _put_in_place(self) -> None:
        """The complete partial file onto the trace's file (a link's target), synced."""
        _sync(self.partial)
        if trace_format(self.path) in CONVERTED:
            self._convert()
        else:
            os.replace(self.partial, self._target.path)
        _sync(self._target.path.parent)

    def _convert(self) -> None:
        """The complete partial ``.log`` into the trace's format, through a partial file
        of that format; the ``.log`` goes only once the trace is in place."""
        staged = partial_trace_path(self._target.path)
        with can.LogReader(str(self.partial)) as reader, can.Logger(str(staged)) as writer:
            for message in reader:
                writer.on_message_received(_numbered_from_first(message))
        _sync(staged)
        os.replace(staged, self._target.path)
        self.partial.unlink()

    def _write(self, label: str, message: can.Message, timestamp: float) -> None:
        self._last = max(self._last, timestamp)
        record = can.Message(
            timestamp=TRACE_EPOCH_S + self._last,
            arbitration_id=message.arbitration_id,
            is_extended_id=message.is_extended_id,
            is_remote_frame=message.is_remote_frame,
            is_error_frame=message.is_error_frame,
            is_fd=message.is_fd,
            bitrate_switch=message.bitrate_switch,
            error_state_indicator=message.error_state_indicator,
            channel=LOG_NAMES[label] if self._named else _NUMBERED[label],
            dlc=message.dlc,
            data=message.data,
            is_rx=True,
            check=False,
        )
        try:
            self._writer.on_message_received(record)  # received frames stay untouched
        except BrokenPipeError:  # a FIFO's or standard output's reader closed its end
            raise self._gone() from None


def _numbered_from_first(message: can.Message) -> can.Message:
    """A frame of the partial ``.log`` on its ``.mf4`` bus channel (from ``MF4_FIRST_CHANNEL``)."""
    message.channel = _NUMBERED[_LABELS[message.channel]] + MF4_FIRST_CHANNEL
    return message


def _message(can_id: int, data: bytes) -> can.Message:
    return to_message(Frame(can_id, data))


def _sync(path: Path) -> None:
    """Write a file's (or a folder's) data through to the disk."""
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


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
    #: the channel as the file names it where that name is not one of ours (candump's
    #: ``vcan0``, asc2log's ``can1``); None where the file names ours, numbers its
    #: channels or has none
    named: str | None = None


@dataclass(frozen=True)
class TraceProblem:
    """Something in a trace that is not a readable frame, and where."""

    line: int
    message: str


def read_trace(path: str | Path) -> Iterator[TraceFrame | TraceProblem]:
    """Every classic CAN frame of a trace, in file order, and a ``TraceProblem`` for
    every part that is not one; last, a problem starting "incomplete trace" unless the
    trace ends with its end record, the only one, counting the frames read before it.

    The end record itself is not yielded: it describes the trace, it is not a frame.
    Memory stays bounded whatever the file holds (lines are read at most
    ``MAX_LINE`` characters at a time). Raises ``FileNotFoundError``,
    ``IsADirectoryError`` or ``ValueError`` (unknown format) at once, before reading.
    ``STDIN`` ("-") reads candump lines from standard input. A trace of a former
    frame-id layout raises ``TraceLayoutError``: a ``.log`` before its first frame is
    yielded, another format (or standard input) when its end record is reached.
    """
    if str(path) == STDIN:
        return _read_stream(sys.stdin)
    path = check_trace_path(path, reading=True)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a directory, not a trace")
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if not path.is_file():  # a FIFO would block, a device never end
        raise OSError(f"{path}: not a regular file")
    return _read(path)


def _read(path: Path) -> Iterator[TraceFrame | TraceProblem]:
    if path.stat().st_size == 0:
        yield TraceProblem(0, f"{INCOMPLETE}: empty file")
        return
    if trace_format(path) == ".log":
        _check_layout_of_log(path)
    yield from _frames(_parse(path), first_channel(path), str(path))


def _read_stream(stream: TextIO) -> Iterator[TraceFrame | TraceProblem]:
    """candump lines from a stream (a pipe): read as they come."""
    lines = _parse_each_line(_Lines(stream), can.CanutilsLogReader)
    yield from _frames(lines, 0, "standard input")


def first_channel(path: str | Path) -> int:
    """The number python-can reads for the network channel of this file: 1 for a
    ``.trc`` (its TRC reader counts from 1, as the file), for an ``.mf4`` its first bus
    channel (``MF4_FIRST_CHANNEL``; 0 in a file with a frame on bus channel 0, written
    before), 0 for the others (python-can reads them from 0)."""
    suffix = "-" if str(path) == STDIN else trace_format(path)
    if suffix == ".trc":
        return 1
    return _first_channel_of_mf4(Path(path)) if suffix == ".mf4" else 0


def _first_channel_of_mf4(path: Path) -> int:
    """Looked up before the file is read: a file that cannot be read is said so then,
    once (asammdf's object of a file it failed to open complains as it goes: silenced)."""
    complain, sys.unraisablehook = sys.unraisablehook, lambda unraisable: None
    try:
        with can.MF4Reader(str(path)) as reader:
            return 0 if any(message.channel == 0 for message in reader) else MF4_FIRST_CHANNEL
    except Exception:  # unreadable: reading it says where and why
        return MF4_FIRST_CHANNEL
    finally:
        gc.collect()  # that object is in a reference cycle: gone now, while silenced
        sys.unraisablehook = complain


def time_origin(first: float) -> float:
    """What a trace's timestamps count from, by its first frame's: ``TRACE_EPOCH_S`` on
    the emulation's clock, the first frame itself on another clock's time of day, else
    0 (a trace of an earlier version, stamped from 0)."""
    if TRACE_EPOCH_S <= first < TRACE_EPOCH_S + EMULATED_SPAN_S:
        return TRACE_EPOCH_S
    return first if TIME_OF_DAY_S <= first < math.inf else 0.0


def _check_layout_of_log(path: Path) -> None:
    """Refuse a ``.log`` whose last frame is a former layout's end record before a frame
    is read (a trace of another format is refused when its end record is reached)."""
    with open(path, "rb") as handle:
        handle.seek(max(0, path.stat().st_size - MAX_LINE))
        words = handle.read().decode("ascii", "replace").split()
    frame = next((word for word in reversed(words) if "#" in word), "")  # (time) net ID#DATA R
    can_id = frame.split("#", 1)[0]
    try:
        former = FORMER_END_IDS.get(int(can_id, 16)) if len(can_id) == 8 else None
    except ValueError:
        return
    if former is not None:
        raise TraceLayoutError(str(path), former)


def _frames(parsed, first: int, name: str) -> Iterator[TraceFrame | TraceProblem]:
    """The frames and problems of a parsed trace whose network channel python-can reads
    as ``first``, the end record checked (a former layout's end record:
    ``TraceLayoutError``, naming the trace ``name``), timestamps from ``time_origin``."""
    ending, previous, origin = _Ending(name), None, None
    for line, item in parsed:
        if isinstance(item, TraceProblem):
            yield item
        elif not ending.take(line, item):
            if origin is None:
                origin = time_origin(float(item.timestamp))
            frame = _to_frame(line, item, first, origin)
            if isinstance(frame, TraceFrame):
                if previous is not None and frame.timestamp < previous:
                    yield TraceProblem(
                        line, f"timestamp {frame.timestamp} s is before the previous {previous} s"
                    )
                previous = frame.timestamp
            yield frame
    problem = ending.problem()
    if problem is not None:
        yield problem


class _Ending:
    """Watches for the end record while a trace is read: ``take`` counts every frame
    and says whether it was the end record."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.frames = self.after = self.last_line = 0
        self.end: tuple[int, int, int] | None = None  # line, its count, frames before it

    def take(self, line: int, message: can.Message) -> bool:
        self.last_line = line
        former = FORMER_END_IDS.get(message.arbitration_id) if message.is_extended_id else None
        if former is not None:
            raise TraceLayoutError(self.name, former)
        if self.end is not None:
            self.after += 1
            return _end_count(message) is not None
        count = _end_count(message)
        if count is None:
            self.frames += 1
            return False
        self.end = (line, count, self.frames)
        return True

    def problem(self) -> TraceProblem | None:
        if self.end is None:
            return TraceProblem(
                self.last_line + 1,
                f"{INCOMPLETE}: no end-of-trace record: cut short, or not recorded by wsan-nav",
            )
        line, count, before = self.end
        if self.after:
            return TraceProblem(
                line, f"{INCOMPLETE}: {self.after} frames after the end-of-trace record"
            )
        if count != before:
            return TraceProblem(
                line, f"{INCOMPLETE}: the end-of-trace record counts {count} frames, {before} read"
            )
        return None


def _end_count(message: can.Message) -> int | None:
    """The frame count of an end record; None for any other frame."""
    if message.arbitration_id != END_ID or not message.is_extended_id or message.is_fd:
        return None
    try:
        return _CODEC.decode(Frame(END_ID, bytes(message.data or b""), True)).signals["Frames"]
    except FrameError:
        return None  # the end record's id with a wrong payload: a frame like any other


#: Decimal places of a timestamp read from an origin: a trace stamps to the microsecond,
#: and a double holds a time from ``TRACE_EPOCH_S`` to about 0.1 us.
_STAMP_DIGITS = 6


def _to_frame(
    line: int, message: can.Message, first: int, origin: float
) -> TraceFrame | TraceProblem:
    data = bytes(message.data or b"")
    if message.is_fd or max(len(data), message.dlc) > _CLASSIC_MAX_BYTES:
        kind = "FD flag" if message.is_fd else f"{max(len(data), message.dlc)} data bytes"
        return TraceProblem(line, f"CAN FD frame: not classic CAN ({kind})")
    timestamp = float(message.timestamp)
    if not math.isfinite(timestamp):
        return TraceProblem(line, f"timestamp {timestamp} is not a finite number")
    if origin:
        timestamp = round(timestamp - origin, _STAMP_DIGITS)
    widest = _EXTENDED_ID_MAX if message.is_extended_id else _STANDARD_ID_MAX
    if not message.is_error_frame and not 0 <= message.arbitration_id <= widest:
        return TraceProblem(line, f"id {message.arbitration_id:#x} is not a CAN identifier")
    channel, named = message.channel, None
    if isinstance(channel, int):
        channel -= first
        channel = CHANNELS[channel] if 0 <= channel < len(CHANNELS) else str(channel)
    elif channel is not None:
        named = None if str(channel) in _LABELS else str(channel)
        channel = _LABELS.get(str(channel))
    if channel is None:  # not told (.csv), or by a name not ours: by type
        channel = _channel_of_type(message)
    return TraceFrame(
        line,
        timestamp,
        str(channel),
        message.arbitration_id,
        message.is_extended_id,
        data,
        message.is_remote_frame,
        message.is_error_frame,
        named,
    )


def _channel_of_type(message: can.Message) -> str:
    """The channel a frame's type belongs to (a format without channels, or a name
    another tool gave: ``vcan0``, or python-can's ``can1`` from a numbered format)."""
    kind = message.arbitration_id & TYPE_MASK if message.is_extended_id else 0
    if kind >= FIRST_SIMULATION_TYPE:
        return SIMULATION
    return INTERNAL if kind >= _FIRST_INTERNAL_TYPE else NETWORK


class _Lines:
    """A text file's lines that are not blank, numbered, none longer than
    ``MAX_LINE``: a longer line is skipped, its number kept for ``problems()``, so one
    huge line cannot fill the memory. An iterator over text lines, with ``close()``,
    as python-can's readers expect of a file."""

    def __init__(self, handle: TextIO) -> None:
        self._handle = handle
        self._pushed: list[str] = []
        self.number = 0
        self._too_long: list[int] = []

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        if self._pushed:
            return self._pushed.pop()
        while True:
            text = self._handle.readline(MAX_LINE + 1)
            if not text:
                raise StopIteration
            self.number += 1
            if len(text) > MAX_LINE and not text.endswith("\n"):
                while (rest := self._handle.readline(MAX_LINE)) and not rest.endswith("\n"):
                    pass
                self._too_long.append(self.number)
            elif text.strip():
                return text

    def push(self, text: str) -> None:
        """Give ``text`` back as the next line, uncounted (a header for a new reader)."""
        self._pushed.append(text)

    def problems(self) -> Iterator[tuple[int, TraceProblem]]:
        """The lines skipped as too long since the last call, as problems."""
        for number in self._too_long:
            yield number, TraceProblem(number, f"line longer than {MAX_LINE} characters")
        self._too_long.clear()

    def close(self) -> None:
        self._handle.close()


def _parse(path: Path) -> Iterator[tuple[int, can.Message | TraceProblem]]:
    """python-can's reading of the file: (line, message or problem) in file order."""
    suffix = trace_format(path)
    if suffix in _BINARY:
        yield from _parse_binary(path, _BINARY[suffix]())
        return
    if suffix == ".log.gz":
        yield from _parse_gzip(path)
        return
    with open(path, encoding="utf-8", errors="replace") as handle:
        lines = _Lines(handle)
        if suffix == ".log":
            yield from _parse_each_line(lines, can.CanutilsLogReader)
        elif suffix == ".csv":
            yield from _parse_csv(lines)
        else:
            yield from _parse_with_state(
                lines, can.ASCReader if suffix == ".asc" else can.TRCReader
            )


def _parse_each_line(
    lines: _Lines, reader_class: type[can.io.generic.TextIOMessageReader], header: str = ""
) -> Iterator[tuple[int, can.Message | TraceProblem]]:
    """Formats whose lines stand alone (.log, .csv): past a bad line, one problem, a
    new reader (given the format's ``header`` first) reads on from the next line."""
    while True:
        start = lines.number
        if header:
            lines.push(header)
        try:
            for message in reader_class(lines):
                yield from lines.problems()
                yield lines.number, message
            break
        except Exception as error:  # python-can readers raise anything on bad input
            if lines.number == start:
                raise  # not a line's fault (the file cannot be read): no way on
            yield from lines.problems()
            yield lines.number, TraceProblem(lines.number, f"unreadable line ({_describe(error)})")
    yield from lines.problems()


def _csv_header() -> str:
    """The header line python-can's CSV writer starts a file with."""
    buffer = io.StringIO()
    can.CSVWriter(buffer)
    return buffer.getvalue()


_CSV_HEADER = _csv_header()


def _parse_csv(lines: _Lines) -> Iterator[tuple[int, can.Message | TraceProblem]]:
    first = next(lines, "")
    yield from lines.problems()
    if first.strip() != _CSV_HEADER.strip():
        yield 1, TraceProblem(1, f"not a python-can CSV header (expected {_CSV_HEADER.strip()})")
        return
    yield from _parse_each_line(lines, can.CSVReader, _CSV_HEADER)


def _parse_with_state(
    lines: _Lines, reader_class: type[can.io.generic.TextIOMessageReader]
) -> Iterator[tuple[int, can.Message | TraceProblem]]:
    """Formats whose header sets how lines read (.asc, .trc): one reader for the whole
    file; past an error, nothing more can be read."""
    try:
        for message in reader_class(lines):
            yield from lines.problems()
            yield lines.number, message
    except Exception as error:  # a corrupted file: python-can raises anything
        yield from lines.problems()
        yield (
            lines.number,
            TraceProblem(lines.number, f"trace unreadable from here ({_describe(error)})"),
        )
    yield from lines.problems()


def _parse_gzip(path: Path) -> Iterator[tuple[int, can.Message | TraceProblem]]:
    """candump lines, gzip-compressed; a stream cut short (a killed run) is a problem
    at the line where it ends, not an error."""
    line = 0
    try:
        with gzip.open(path, "rt", encoding="utf-8", errors="replace") as handle:
            for line, item in _parse_each_line(_Lines(handle), can.CanutilsLogReader):
                yield line, item
    except (EOFError, OSError, zlib.error) as error:
        yield line + 1, TraceProblem(line + 1, f"trace unreadable from here ({_describe(error)})")


#: binary formats: their python-can readers (imported when used: MF4's needs asammdf)
_BINARY = {".blf": lambda: can.BLFReader, ".mf4": lambda: can.MF4Reader}


def _parse_binary(path: Path, reader_class) -> Iterator[tuple[int, can.Message | TraceProblem]]:
    """Binary logging: frames are numbered, there are no lines."""
    count = 0
    try:
        with reader_class(str(path)) as reader:
            for message in reader:
                count += 1
                yield count, message
    except Exception as error:  # a truncated or corrupted file: python-can raises anything
        yield count + 1, TraceProblem(count + 1, f"trace unreadable from here ({_describe(error)})")


def _describe(error: Exception) -> str:
    """One short line, whatever the error quotes of a hostile file."""
    return " ".join(f"{type(error).__name__}: {error}".split())[:200]
