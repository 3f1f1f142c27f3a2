"""Exact classic-CAN frame lengths on the wire, bit stuffing included, and bus load."""

from __future__ import annotations

import math
from collections.abc import Iterable
from functools import cache

#: The bitrates the bus load is given at when none are asked for.
DEFAULT_BITRATES = (125_000, 250_000, 500_000, 1_000_000)
_CRC15_POLY = 0x4599
#: CRC delimiter, ACK slot, ACK delimiter, end of frame (7), interframe space (3).
_UNSTUFFED_TAIL = 1 + 1 + 1 + 7 + 3


def _crc15_table() -> tuple[int, ...]:
    """The register after eight zero bits, from each byte in its top eight bits."""
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ _CRC15_POLY if crc & 0x4000 else crc << 1) & 0x7FFF
        table.append(crc)
    return tuple(table)


_CRC15_TABLE = _crc15_table()


def crc15(value: int, width: int) -> int:
    """The CAN CRC-15 (polynomial 0x4599) of the ``width`` bits of ``value``, most
    significant first: the odd bits one by one, then a byte at a time by table."""
    crc, odd = 0, width % 8
    for shift in range(width - 1, width - 1 - odd, -1):
        feedback = ((value >> shift) & 1) ^ (crc >> 14)
        crc = ((crc << 1) ^ _CRC15_POLY if feedback else crc << 1) & 0x7FFF
    for shift in range(width - odd - 8, -1, -8):
        crc ^= ((value >> shift) & 0xFF) << 7
        crc = ((crc << 8) & 0x7FFF) ^ _CRC15_TABLE[crc >> 7]
    return crc


def stuffed_length(value: int, width: int) -> int:
    """Length of the ``width`` bits of ``value`` (most significant first) after bit
    stuffing: a complement bit after every run of five equal bits, the stuff bit
    counting in the next run. The odd bits one by one, then a byte at a time through
    the stuffer's state table."""
    table, state, stuffs, odd = _stuffing_table(), _START, 0, width % 8
    for shift in range(width - 1, width - 1 - odd, -1):
        state, added = _stuff_bit(state, (value >> shift) & 1)
        stuffs += added
    for shift in range(width - odd - 8, -1, -8):
        state, added = table[state][(value >> shift) & 0xFF]
        stuffs += added
    return width + stuffs


_START = 5  # (last bit 1, run 0): the first bit, of either value, starts a run of one


def _stuff_bit(state: int, bit: int) -> tuple[int, int]:
    """The stuffer's state (last bit * 5 + length of its run, 0-4) after ``bit``, and
    the stuff bits that added (0 or 1)."""
    last, run = divmod(state, 5)
    run = run + 1 if bit == last else 1
    if run == 5:  # the stuff bit, of the other value, starts a new run
        return (1 - bit) * 5 + 1, 1
    return bit * 5 + run, 0


@cache
def _stuffing_table() -> tuple[tuple[tuple[int, int], ...], ...]:
    """For each state and byte: the state after its eight bits and the stuff bits."""
    table = []
    for state in range(10):
        row = []
        for byte in range(256):
            after, stuffs = state, 0
            for shift in range(7, -1, -1):
                after, added = _stuff_bit(after, (byte >> shift) & 1)
                stuffs += added
            row.append((after, stuffs))
        table.append(tuple(row))
    return tuple(table)


def frame_bits(can_id: int, extended: bool, data: bytes, remote: bool = False) -> int:
    """Bits a classic CAN data or remote frame occupies, from SOF to the end of the
    interframe space, with the stuff bits of its actual contents."""
    dlc = len(data)
    if extended:  # SOF, base id, SRR, IDE, extended id, RTR, r1, r0
        head, width = ((can_id >> 18) << 2 | 0b11) << 18 | (can_id & 0x3FFFF), 32
    else:  # SOF, id, RTR, IDE, r0
        head, width = can_id, 12
    head, width = (head << 3 | int(remote) << 2) << 4 | dlc, width + 7
    if not remote:
        head, width = head << 8 * dlc | int.from_bytes(data, "big"), width + 8 * dlc
    sequence = head << 15 | crc15(head, width)
    return stuffed_length(sequence, width + 15) + _UNSTUFFED_TAIL


def bus_load(
    frames: Iterable[tuple[float, int]], bitrate: int, window_s: float
) -> list[tuple[float, float]]:
    """Load of every window that holds frames: (window start in s, busy fraction),
    in time order, from (timestamp, bits) pairs.

    Windows without frames (load 0) are left out, so the result is never longer than
    the trace, whatever the window and however far apart the timestamps. The
    fraction may exceed 1: the emulation does not hold frames back for bus time.
    """
    if bitrate <= 0 or not 0 < window_s < math.inf:
        raise ValueError("bitrate and window must be positive and finite")
    busy: dict[int, int] = {}
    for timestamp, bits in frames:
        quotient = timestamp // window_s
        if not math.isfinite(quotient):
            raise ValueError(f"timestamp {timestamp} s is too far out for windows of {window_s} s")
        window = int(quotient)
        busy[window] = busy.get(window, 0) + bits
    capacity = bitrate * window_s
    return [(index * window_s, busy[index] / capacity) for index in sorted(busy)]


#: How ``frame_bits`` counts, in words, for reports: canbusload's ``-e``.
BIT_COUNTING = (
    "exact: stuff bits of each frame's contents, SOF to the end of the 3-bit interframe "
    "space (as canbusload -e)"
)
#: Overlap of two frames' times on the wire taken as none: a ``.log`` stamps to the
#: microsecond, so frames recorded back to back can seem to overlap by that much.
TIMESTAMP_RESOLUTION_S = 1e-6


def payload_bits(data: bytes) -> int:
    """canbusload's "bits payload": 8 per data byte."""
    return 8 * len(data)


#: The longest classic CAN frame on the wire, in bits: an extended 8-byte data frame
#: (118 bits from SOF to the CRC), stuffed at worst (a stuff bit per 4 after the first),
#: and its unstuffed tail.
LONGEST_FRAME_BITS = 118 + (118 - 1) // 4 + _UNSTUFFED_TAIL


class ReceivedWindows:
    """canbusload's accounting per window, streamed: the frames, bits and payload bits
    of the frames whose timestamp falls in each window (canbusload counts a frame when
    it is received, i.e. at its end).

    Frames come in time order, so a window is complete once a frame falls in a later
    one: only the current window is held (and, with ``keep``, every complete window's
    line, for ``--canbusload``). A frame stamped before the current window (a trace
    whose time goes back) still counts in the totals; its window is summed again
    apart, so a peak may leave it out: ``late`` counts such frames.
    """

    def __init__(self, window_s: float, keep: bool = False) -> None:
        _check_window(window_s)
        self.window_s = window_s
        self.frames = self.bits = self.late = 0
        self.last: int | None = None  # the latest window that holds a frame
        self.peak = (0, 0, 0, 0)  # (window, frames, bits, payload bits): most bits, first
        self.kept: list[tuple[int, int, int, int]] | None = [] if keep else None
        self._open: dict[int, list[int]] = {}

    def add(self, timestamp: float, bits: int, payload: int) -> None:
        window = _window_of(timestamp, self.window_s)
        if self.last is not None and window < self.last:
            self.late += 1
        elif self.last is None or window > self.last:
            self._close(window)
            self.last = window
        entry = self._open.setdefault(window, [0, 0, 0])
        entry[0] += 1
        entry[1] += bits
        entry[2] += payload
        self.frames += 1
        self.bits += bits

    def finish(self) -> None:
        """Close every window still open (call once, after the last frame)."""
        self._close(None)

    def _close(self, before: int | None) -> None:
        for index in sorted(w for w in self._open if before is None or w < before):
            line = (index, *self._open.pop(index))
            if line[2] > self.peak[2]:
                self.peak = line
            if self.kept is not None:
                self.kept.append(line)


class BusyWindows:
    """Busy time of the windows any frame's time on the wire touches, streamed.

    Each frame is taken to occupy the wire over ``[timestamp - bits / bitrate,
    timestamp]``, its timestamp being the end of its time on the wire (what a receiver
    stamps; ``wsan navigate --bitrate`` records so), and its time is shared out over
    the windows that interval crosses. Frames that overlap (a trace recorded without
    bit timing) count twice where they overlap, so a window can be busy for longer
    than it lasts: over capacity. An overlap of at most ``TIMESTAMP_RESOLUTION_S`` is
    taken for the timestamps' rounding and left out, so a trace recorded at the
    bitrate never exceeds 100 %.

    Frames come in time order, so no later frame reaches back further than the
    longest frame's time before the latest end: only the windows since are held.
    """

    def __init__(self, bitrate: int, window_s: float) -> None:
        if bitrate <= 0:
            raise ValueError("bitrate must be positive")
        _check_window(window_s)
        self.bitrate, self.window_s = bitrate, window_s
        self.began = math.inf  # when the first frame's time on the wire began
        self.peak = (0, 0.0)  # (window, busy s): the busiest, first
        self._open: dict[int, float] = {}
        self._previous_end = -math.inf
        self._longest_s = LONGEST_FRAME_BITS / bitrate
        self._final = -math.inf  # the windows before it are complete

    def add(self, timestamp: float, bits: int) -> None:
        end = timestamp
        start = end - bits / self.bitrate
        self.began = min(self.began, start)
        if self._previous_end - TIMESTAMP_RESOLUTION_S <= start < self._previous_end:
            start = self._previous_end  # back to back, but for the timestamps' rounding
        if end > self._previous_end:
            self._previous_end = end
            final = _window_of(end - self._longest_s, self.window_s)  # none reaches back
            if final > self._final:
                self._final = final
                self._close(final)
        if start >= end:
            return
        first, last = _window_of(start, self.window_s), _window_of(end, self.window_s)
        for index in range(first, last + 1):
            low = max(start, index * self.window_s)
            high = min(end, (index + 1) * self.window_s)
            if high > low:
                self._open[index] = self._open.get(index, 0.0) + (high - low)

    def finish(self) -> None:
        """Close every window still open (call once, after the last frame)."""
        self._close(None)

    def _close(self, before: int | None) -> None:
        for index in sorted(w for w in self._open if before is None or w < before):
            busy = self._open.pop(index)
            if busy > self.peak[1]:
                self.peak = (index, busy)


def _check_window(window_s: float) -> None:
    if not 0 < window_s < math.inf:
        raise ValueError("the window must be positive and finite")


def _window_of(timestamp: float, window_s: float) -> int:
    quotient = timestamp // window_s
    if not math.isfinite(quotient):
        raise ValueError(f"timestamp {timestamp} s is too far out for windows of {window_s} s")
    return int(quotient)
