"""Exact classic-CAN frame lengths on the wire, bit stuffing included, and bus load."""

from __future__ import annotations

import math
from collections.abc import Iterable

_CRC15_POLY = 0x4599
#: CRC delimiter, ACK slot, ACK delimiter, end of frame (7), interframe space (3).
_UNSTUFFED_TAIL = 1 + 1 + 1 + 7 + 3


def _bits(value: int, width: int) -> list[int]:
    return [(value >> shift) & 1 for shift in range(width - 1, -1, -1)]


def crc15(bits: Iterable[int]) -> int:
    """The CAN CRC-15 (polynomial 0x4599) of a bit sequence."""
    crc = 0
    for bit in bits:
        feedback = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= _CRC15_POLY
    return crc


def stuffed_length(bits: list[int]) -> int:
    """Length after bit stuffing: a complement bit after every run of five."""
    length, run, last = 0, 0, None
    for bit in bits:
        length += 1
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            length += 1  # the stuff bit, of the other value, starts a new run
            last, run = 1 - bit, 1
    return length


def frame_bits(can_id: int, extended: bool, data: bytes, remote: bool = False) -> int:
    """Bits a classic CAN data or remote frame occupies, from SOF to the end of the
    interframe space, with the stuff bits of its actual contents."""
    dlc = len(data)
    if extended:
        head = [0] + _bits(can_id >> 18, 11) + [1, 1] + _bits(can_id & 0x3FFFF, 18)
        head += [int(remote), 0, 0]
    else:
        head = [0] + _bits(can_id, 11) + [int(remote), 0, 0]
    head += _bits(dlc, 4)
    if not remote:
        for byte in data:
            head += _bits(byte, 8)
    head += _bits(crc15(head), 15)
    return stuffed_length(head) + _UNSTUFFED_TAIL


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
