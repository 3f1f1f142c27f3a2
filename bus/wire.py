"""A bit-timed CAN channel: frames take their time on the wire, one at a time.

Without it a channel of the emulation carries any number of frames at once (the
default mission's network peaks at 317 % of 1 Mbit/s). A ``Wire`` holds each frame a
device sends until the bus is free and the frame wins arbitration, as ISO 11898-1 has
it: when the bus frees, of the frames waiting then, the lowest identifier goes first.
Each device sends from a FIFO (a controller in FIFO transmit mode), so only its oldest
frame contends and its frames keep their order, as the trace's checks rely on. A frame
occupies its exact stuffed length, interframe space included, at the channel's bitrate.
The frame reaches the other devices, and the trace, when its time on the wire ends; the
trace's timestamp is that end, so a recorded trace never asks more of its bus than the
bitrate.

The runtime drives it (``CooperativeScheduler``): ``submit`` when a device sends,
``advance`` when ``next_event_ms`` comes. Times are integer nanoseconds, so the
schedule is exact and the same on every run.
"""

from __future__ import annotations

import heapq
import math
import re
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import can

NS_PER_MS = 1_000_000
WINDOW_NS = 10 * NS_PER_MS  # the windows peak load is reported over, as `trace stats`
BITRATE_RANGE = (1_000, 1_000_000)  # classic CAN: at most 1 Mbit/s
_SUFFIXES = {"": 1, "k": 1_000, "M": 1_000_000}
_BITRATE = re.compile(r"(?P<number>[0-9]{1,7}(?:\.[0-9]{1,6})?)(?P<suffix>[kM]?)")


def parse_bitrate(text: str) -> int:
    """Bit/s from ``500000``, ``500k`` or ``1M`` (within ``BITRATE_RANGE``)."""
    form = _BITRATE.fullmatch(text)
    if form is None:
        raise ValueError(f"{text!r:.40} is not a bitrate (e.g. 500000, 500k, 83.3k, 1M)")
    value = Fraction(form["number"]) * _SUFFIXES[form["suffix"]]
    low, high = BITRATE_RANGE
    if not (low <= value <= high and value.denominator == 1):
        raise ValueError(f"{text!r:.40} is not a whole number of bit/s in {low}..{high}")
    return int(value)


def bitrate_text(bitrate: int) -> str:
    """The short form: 500k, 1M, 83333."""
    for suffix, scale in (("M", 1_000_000), ("k", 1_000)):
        if bitrate % scale == 0:
            return f"{bitrate // scale}{suffix}"
    return str(bitrate)


@dataclass(frozen=True)
class Bitrates:
    """The bitrate of each channel of a mission, in bit/s, or None: that channel is
    not bit-timed (a frame takes no time, as the paper's testbed)."""

    net: int | None = None
    ugv: int | None = None

    @classmethod
    def parse(cls, text: str) -> Bitrates:
        """``500k`` for both channels, or ``net=500k,ugv=125k`` (either may be left out)."""
        if "=" not in text:
            return cls(parse_bitrate(text), parse_bitrate(text))
        rates: dict[str, int] = {}
        for item in text.split(","):
            channel, _, value = item.partition("=")
            if channel not in ("net", "ugv") or channel in rates:
                raise ValueError(f"{item!r}: give net=RATE and/or ugv=RATE, each once")
            rates[channel] = parse_bitrate(value)
        return cls(**rates)

    @property
    def timed(self) -> bool:
        """True when any channel is bit-timed."""
        return self.net is not None or self.ugv is not None

    def of_group(self, group: str) -> int | None:
        """The bitrate of a runtime's channel group: the network, or a UGV's internal one."""
        return self.net if group == "network" else self.ugv

    def to_json(self) -> dict[str, int | None]:
        return {"net": self.net, "ugv": self.ugv}

    def __str__(self) -> str:
        parts = [f"{c}={bitrate_text(r)}" for c, r in self.to_json().items() if r is not None]
        return ",".join(parts) or "off"


UNTIMED = Bitrates()  # no channel bit-timed: today's emulation, and the paper's


@dataclass
class QueueingDelay:
    """How long frames of one type waited for the bus (from send to their first bit)."""

    frames: int = 0
    total_ns: int = 0
    worst_ns: int = 0

    def add(self, waited_ns: int) -> None:
        self.frames += 1
        self.total_ns += waited_ns
        self.worst_ns = max(self.worst_ns, waited_ns)

    def to_json(self) -> dict:
        return {
            "frames": self.frames,
            "mean_ms": self.total_ns / self.frames / NS_PER_MS,
            "worst_ms": self.worst_ns / NS_PER_MS,
        }


@dataclass(order=True)
class _Waiting:
    can_id: int
    order: int
    submitted_ns: int = field(compare=False)
    transmit: Callable[[can.Message], None] = field(compare=False)
    message: can.Message = field(compare=False)
    owner: object = field(compare=False)


class Wire:
    """One channel at ``bitrate`` bit/s; ``frame_bits(can_id, extended, data)`` is a
    frame's length on the wire (``tools/trace/busload.frame_bits``); ``kind(can_id)``
    groups the queueing delays (the message type)."""

    def __init__(
        self,
        bitrate: int,
        frame_bits: Callable[[int, bool, bytes], int],
        kind: Callable[[int], int],
    ) -> None:
        if bitrate <= 0:
            raise ValueError(f"bitrate must be positive, got {bitrate}")
        self.bitrate = bitrate
        self._frame_bits, self._kind = frame_bits, kind
        self._fifos: dict[int, deque[_Waiting]] = {}  # each device's frames, oldest first
        self._heads: list[_Waiting] = []  # heap of each device's oldest frame: the contenders
        self._on_wire: tuple[int, _Waiting] | None = None  # (end in ns, the frame)
        self._free_ns = 0
        self._order = 0
        self._first_ns: int | None = None  # the first send: the channel's load counts from it
        self.frames = 0
        self.bits = 0
        self.busy_ns = 0
        self.unsent: Counter[int] = Counter()  # by id: waiting when their sender lost power
        self.delays: dict[int, QueueingDelay] = {}
        self.window_busy_ns: dict[int, int] = {}

    def submit(
        self,
        owner: object,
        transmit: Callable[[can.Message], None],
        message: can.Message,
        now_ms: int,
    ) -> None:
        """A device sends ``message`` at ``now_ms``; ``transmit`` puts it on the medium
        when its time on the wire ends (with that time as its timestamp)."""
        self._order += 1
        if self._first_ns is None:
            self._first_ns = now_ms * NS_PER_MS
        entry = _Waiting(
            message.arbitration_id, self._order, now_ms * NS_PER_MS, transmit, message, owner
        )
        fifo = self._fifos.setdefault(id(owner), deque())
        if not fifo:
            heapq.heappush(self._heads, entry)
        fifo.append(entry)

    def cancel(self, owner: object) -> None:
        """Drop the frames ``owner`` still has waiting (its controller lost power): they
        count as ``unsent``. The frame already on the wire completes."""
        dropped = self._fifos.pop(id(owner), deque())
        self.unsent.update(entry.can_id for entry in dropped)
        self._heads = [entry for entry in self._heads if entry.owner is not owner]
        heapq.heapify(self._heads)

    def next_event_ms(self) -> int | None:
        """When the wire next has something to do: a frame's end, or arbitration."""
        if self._on_wire is not None:
            return -(-self._on_wire[0] // NS_PER_MS)
        if self._heads:
            return -(-max(self._free_ns, self._earliest_ns()) // NS_PER_MS)
        return None

    def advance(self, now_ms: int) -> None:
        """Complete every frame whose time on the wire ends by ``now_ms`` and start the
        next ones; frames sent up to ``now_ms`` take part in arbitration."""
        now_ns = now_ms * NS_PER_MS
        while True:
            if self._on_wire is None and not self._start_next(now_ns):
                return
            assert self._on_wire is not None
            end_ns, entry = self._on_wire
            if end_ns > now_ns:
                return
            self._on_wire = None
            self._free_ns = end_ns
            message = entry.message
            message.timestamp = end_ns / 1e9
            entry.transmit(message)

    def report(self, end_ms: int, name: Callable[[int], str]) -> dict:
        """The channel's load from its first frame to ``end_ms`` (a UGV's channel is
        used only once Algorithm 1 is over), and each type's queueing delays."""
        capacity = max(end_ms * NS_PER_MS - (self._first_ns or 0), NS_PER_MS)
        return {
            "bitrate": self.bitrate,
            "frames": self.frames,
            "bits": self.bits,
            "load": self.busy_ns / capacity,
            "peak_load_10ms": max(self.window_busy_ns.values(), default=0) / WINDOW_NS,
            "unsent": sorted(self.unsent.items()),  # (frame id, frames)
            "queueing": {name(kind): d.to_json() for kind, d in sorted(self.delays.items())},
        }

    def _earliest_ns(self) -> int:
        """When the oldest waiting frame was sent (a device's oldest is its FIFO's head)."""
        return min(entry.submitted_ns for entry in self._heads)

    def _start_next(self, now_ns: int) -> bool:
        """Arbitration: of the devices with a frame waiting when the bus frees, the one whose
        oldest frame has the lowest id sends it."""
        if not self._heads:
            return False
        start_ns = max(self._free_ns, self._earliest_ns())
        if start_ns > now_ns:
            return False
        later = []  # heads sent after the bus freed: not in this arbitration
        while (winner := heapq.heappop(self._heads)).submitted_ns > start_ns:
            later.append(winner)
        for entry in later:
            heapq.heappush(self._heads, entry)
        fifo = self._fifos[id(winner.owner)]
        fifo.popleft()
        if fifo:
            heapq.heappush(self._heads, fifo[0])
        message = winner.message
        bits = self._frame_bits(message.arbitration_id, message.is_extended_id, bytes(message.data))
        length_ns = math.ceil(bits * 1e9 / self.bitrate)
        self._on_wire = (start_ns + length_ns, winner)
        self.frames += 1
        self.bits += bits
        self.busy_ns += length_ns
        self._add_busy(start_ns, start_ns + length_ns)
        self.delays.setdefault(self._kind(winner.can_id), QueueingDelay()).add(
            start_ns - winner.submitted_ns
        )
        return True

    def _add_busy(self, start_ns: int, end_ns: int) -> None:
        while start_ns < end_ns:
            window = start_ns // WINDOW_NS
            upto = min(end_ns, (window + 1) * WINDOW_NS)
            self.window_busy_ns[window] = self.window_busy_ns.get(window, 0) + upto - start_ns
            start_ns = upto
