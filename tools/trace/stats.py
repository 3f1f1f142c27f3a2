"""Statistics of a trace, streamed (memory does not grow with the trace): frames by
channel and id, bus load; for a trace of wsan-nav's frames, also by type, node and
phase, and Fig. 4's metric."""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import lru_cache

from wsan_nav.bus.trace import SIMULATION, TraceFrame
from wsan_nav.dbc import UGV_ID
from wsan_nav.dbc.protocol import meaning
from wsan_nav.tools.trace.busload import (
    BIT_COUNTING,
    DEFAULT_BITRATES,
    BusyWindows,
    ReceivedWindows,
    frame_bits,
    payload_bits,
)
from wsan_nav.tools.trace.records import INTERNAL_NAMES, Record

LEVELS_STAGE = "levels"
#: Distinct (channel, id) pairs counted one by one; frames of any other id are counted
#: together (``other_ids``), so a capture of random ids cannot fill the memory.
MAX_IDS = 4096

#: A frame's bits, remembered for the contents seen most lately (a trace repeats them:
#: the same sample, the same request), a bounded number of them.
_bits = lru_cache(maxsize=1 << 16)(frame_bits)

#: Decimal places a busy fraction keeps: a window busy from end to end by frames back
#: to back is 1.0, not 1.0000000000000002 from adding up the pieces.
_BUSY_DIGITS = 9  # far below the microseconds a .log stamps


@dataclass
class TraceStats:
    """What ``wsan trace stats`` reports. ``ours``: frames that are messages of the
    DBC; ``by_type`` to ``alg1_messages_per_node`` count those alone."""

    frames: int
    channels: dict[str, int]
    by_type: dict[str, int]
    by_node: dict[int, int]
    by_phase: dict[str, dict[str, int]]
    nodes: int
    alg1_messages: int
    alg1_messages_per_node: dict[str, float]
    duration_s: float
    bus_load: dict[str, dict[str, dict[str, float]]]
    bit_counting: str = BIT_COUNTING
    window_s: float = 0.01
    ours: int = 0
    by_id: dict[str, dict[str, float | int | None]] = field(default_factory=dict)
    other_ids: int = 0
    late_frames: int = 0


class StatsCollector:
    """Takes a trace's frames one at a time, in file order, and keeps only counters and
    the bus load's open windows. A frame is counted by the channel the file names it
    by where that name is not ours (``vcan0``: one bus, whatever its frames), else by
    its trace channel."""

    def __init__(
        self,
        bitrates: tuple[int, ...] | dict[str | None, tuple[int, ...]] = DEFAULT_BITRATES,
        window_s: float = 0.01,
        canbusload: bool = False,
    ) -> None:
        self._bitrates = bitrates if isinstance(bitrates, dict) else {None: tuple(bitrates)}
        self.window_s = window_s
        self._canbusload = canbusload
        self.frames = self.ours = self.other_ids = 0
        self.channels: Counter[str] = Counter()
        self._received: dict[str, ReceivedWindows] = {}
        self._busy: dict[str, dict[int, BusyWindows]] = {}
        self._ids: dict[tuple[str, str], list[float]] = {}  # frames, first, last
        self._first = self._last = None
        self.by_type: Counter[str] = Counter()
        self.by_node: Counter[int] = Counter()
        self.by_phase: dict[str, Counter[str]] = defaultdict(Counter)
        self._levels: Counter[int] = Counter()
        self._phase = LEVELS_STAGE

    def add(self, frame: TraceFrame, record: Record | None) -> None:
        """One frame, and its record if it is a message of the DBC."""
        channel = frame.named or frame.channel
        self.frames += 1
        self.channels[channel] += 1
        stamp = frame.timestamp
        self._first = stamp if self._first is None else min(self._first, stamp)
        self._last = stamp if self._last is None else max(self._last, stamp)
        self._count_id(channel, frame)
        self._load(channel, frame)
        if record is not None:
            self._ours(record)

    def _count_id(self, channel: str, frame: TraceFrame) -> None:
        key = (channel, f"{frame.can_id:0{8 if frame.extended else 3}X}")
        entry = self._ids.get(key)
        if entry is None:
            if len(self._ids) >= MAX_IDS:
                self.other_ids += 1
                return
            entry = self._ids[key] = [0, frame.timestamp, frame.timestamp]
        entry[0] += 1
        entry[2] = frame.timestamp

    def _load(self, channel: str, frame: TraceFrame) -> None:
        rates = self._bitrates.get(channel, self._bitrates.get(None, ()))
        if not rates:
            return
        if channel not in self._received:
            self._received[channel] = ReceivedWindows(self.window_s, self._canbusload)
            self._busy[channel] = {rate: BusyWindows(rate, self.window_s) for rate in rates}
        bits = _bits(frame.can_id, frame.extended, frame.data)
        self._received[channel].add(frame.timestamp, bits, payload_bits(frame.data))
        for busy in self._busy[channel].values():
            busy.add(frame.timestamp, bits)

    def _ours(self, record: Record) -> None:
        self.ours += 1
        self.by_type[record.name] += 1
        if record.name not in INTERNAL_NAMES and record.channel != SIMULATION:
            if record.sender != UGV_ID:
                self.by_node[record.sender] += 1
        if meaning(record.name) == "UGV_REQUEST" and record.sender == UGV_ID:
            self._phase = str(record.signals["Phase"])
        self.by_phase[self._phase][record.name] += 1
        if meaning(record.name) == "LEVEL":
            self._levels[record.sender] += 1

    def result(self, nodes: int | None = None) -> TraceStats:
        """The statistics of the frames taken (call once, after the last)."""
        for received in self._received.values():
            received.finish()
        for by_rate in self._busy.values():
            for busy in by_rate.values():
                busy.finish()
        count = nodes if nodes is not None else len(self.by_node)
        alg1 = sum(self._levels.values())
        duration = self._last - self._first if self.frames else 0.0
        return TraceStats(
            frames=self.frames,
            channels=dict(self.channels),
            by_type=dict(sorted(self.by_type.items())),
            by_node=dict(sorted(self.by_node.items())),
            by_phase={phase: dict(sorted(c.items())) for phase, c in self.by_phase.items()},
            nodes=count,
            alg1_messages=alg1,
            alg1_messages_per_node={
                "mean": alg1 / count if count else 0.0,
                "max": float(max(self._levels.values(), default=0)),
            },
            duration_s=duration,
            bus_load={c: self._channel_load(c) for c in sorted(self._received)},
            window_s=self.window_s,
            ours=self.ours,
            by_id={f"{c} {i}": _rates(entry, duration) for (c, i), entry in self._ids.items()},
            other_ids=self.other_ids,
            late_frames=sum(r.late for r in self._received.values()),
        )

    def canbusload(self) -> dict[str, dict[str, list[list[float]]]]:
        """canbusload -e's lines, per channel and bitrate: [window start s, frames, bits,
        payload bits, percent] for every window that holds frames; percent as canbusload
        computes it (bits * 100 // bitrate over a 1 s interval: here over the window).
        Only with ``canbusload``, after ``result``."""
        lines = {}
        for channel, received in self._received.items():
            merged: dict[int, list[int]] = {}
            for index, count, bits, payload in received.kept or ():
                entry = merged.setdefault(index, [0, 0, 0])  # a late frame's window twice
                entry[0], entry[1], entry[2] = entry[0] + count, entry[1] + bits, entry[2] + payload
            lines[channel] = {
                str(rate): [
                    [i * self.window_s, n, b, p, int(b * 100 // (rate * self.window_s))]
                    for i, (n, b, p) in sorted(merged.items())
                ]
                for rate in self._busy[channel]
            }
        return lines

    def _channel_load(self, channel: str) -> dict[str, dict[str, float]]:
        """One channel's load per bitrate, its frames' bits counted exactly
        (``BIT_COUNTING``):

        - ``frames``, ``bits``: totals (canbusload -e's counts, summed over its intervals);
        - ``mean``: the bits' time on the wire over the windows from the one the first
          frame began in to the last that holds a frame (so it never exceeds ``busy_peak``);
        - ``busy_peak`` (at ``busy_peak_at_s``, a window's start): the busiest window by
          the time frames were on the wire in it, each frame's time ending at its
          timestamp and shared out over the windows it crosses; above 1 only where frames
          overlap (a trace recorded without bit timing);
        - ``peak`` (at ``peak_at_s``): canbusload's figure, the bits of the frames whose
          timestamp falls in the window over what the window holds; it can exceed 1 for a
          window even on a bus that never did (a frame begun in the previous window).
        """
        received, window = self._received[channel], self.window_s
        end_s = (received.last + 1) * window
        loads = {}
        for rate, busy in self._busy[channel].items():
            span = end_s - (busy.began // window) * window
            loads[str(rate)] = {
                "frames": received.frames,
                "bits": float(received.bits),
                "mean": received.bits / rate / span,
                "peak": received.peak[2] / (rate * window),
                "peak_at_s": received.peak[0] * window,
                "busy_peak": round(busy.peak[1] / window, _BUSY_DIGITS),
                "busy_peak_at_s": busy.peak[0] * window,
            }
        return loads


def _rates(entry: list[float], duration_s: float) -> dict[str, float | int | None]:
    """An id's frames, their rate over the trace and their mean period (None: one frame)."""
    frames, first, last = entry
    return {
        "frames": int(frames),
        "per_s": frames / duration_s if duration_s > 0 else None,
        "period_s": (last - first) / (frames - 1) if frames > 1 else None,
    }


def trace_stats(
    records: Iterable[Record],
    nodes: int | None = None,
    bitrates: tuple[int, ...] | dict[str | None, tuple[int, ...]] = DEFAULT_BITRATES,
    window_s: float = 0.01,
) -> TraceStats:
    """Everything ``stats`` prints, from a trace's records alone (``nodes`` if known).

    ``bitrates``: the same for every channel, or per channel name (``None``: the
    channels not named; a channel with no bitrate has no bus load)."""
    collector = StatsCollector(bitrates, window_s)
    for record in records:
        collector.add(record.frame, record)
    return collector.result(nodes)
