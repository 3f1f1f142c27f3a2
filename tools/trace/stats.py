"""Statistics of a trace: frames by type, node and phase; Fig. 4's metric; bus load."""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from dataclasses import dataclass

from wsan_nav.bus.trace import SIMULATION
from wsan_nav.dbc import UGV_ID
from wsan_nav.dbc.protocol import meaning
from wsan_nav.tools.trace.busload import (
    BIT_COUNTING,
    DEFAULT_BITRATES,
    busy_windows,
    frame_bits,
    payload_bits,
    received_windows,
)
from wsan_nav.tools.trace.records import INTERNAL_NAMES, Record

LEVELS_STAGE = "levels"


def phase_of_each(records: list[Record]) -> list[str]:
    """The navigation phase each record falls in: "levels" before the UGV's first
    request, then the phase number of the latest ``UGV_REQUEST``."""
    current, phases = LEVELS_STAGE, []
    for record in records:
        if meaning(record.name) == "UGV_REQUEST" and record.sender == UGV_ID:
            current = str(record.signals["Phase"])
        phases.append(current)
    return phases


@dataclass
class TraceStats:
    """What ``wsan trace stats`` reports."""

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


#: Decimal places a busy fraction keeps: a window busy from end to end by frames back
#: to back is 1.0, not 1.0000000000000002 from adding up the pieces.
_BUSY_DIGITS = 9  # far below the microseconds a .log stamps


def trace_stats(
    records: list[Record],
    nodes: int | None = None,
    bitrates: tuple[int, ...] | dict[str | None, tuple[int, ...]] = DEFAULT_BITRATES,
    window_s: float = 0.01,
) -> TraceStats:
    """Everything ``stats`` prints, from the trace alone (``nodes`` if known).

    ``bitrates``: the same for every channel, or per channel name (``None``: the
    channels not named; a channel with no bitrate has no bus load)."""
    per_channel = bitrates if isinstance(bitrates, dict) else {None: tuple(bitrates)}
    by_type = Counter(record.name for record in records)
    channels = Counter(record.channel for record in records)
    network = [r for r in records if r.name not in INTERNAL_NAMES and r.channel != SIMULATION]
    by_node = Counter(r.sender for r in network if r.sender != UGV_ID)
    by_phase: dict[str, Counter[str]] = defaultdict(Counter)
    for record, phase in zip(records, phase_of_each(records), strict=True):
        by_phase[phase][record.name] += 1
    level_frames = Counter(r.sender for r in records if meaning(r.name) == "LEVEL")
    count = nodes if nodes is not None else len(by_node)
    alg1 = sum(level_frames.values())
    loads = {
        channel: channel_load(
            [r for r in records if r.channel == channel],
            per_channel.get(channel, per_channel.get(None, ())),
            window_s,
        )
        for channel in sorted(channels)
        if per_channel.get(channel, per_channel.get(None))
    }
    stamps = [record.timestamp for record in records]
    duration = max(stamps) - min(stamps) if stamps else 0.0
    return TraceStats(
        frames=len(records),
        channels=dict(channels),
        by_type=dict(sorted(by_type.items())),
        by_node=dict(sorted(by_node.items())),
        by_phase={phase: dict(sorted(c.items())) for phase, c in by_phase.items()},
        nodes=count,
        alg1_messages=alg1,
        alg1_messages_per_node={
            "mean": alg1 / count if count else 0.0,
            "max": float(max(level_frames.values(), default=0)),
        },
        duration_s=duration,
        bus_load=loads,
        window_s=window_s,
    )


def channel_load(
    records: list[Record], bitrates: tuple[int, ...], window_s: float
) -> dict[str, dict[str, float]]:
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
    bits = [
        (r.timestamp, frame_bits(r.frame.can_id, r.frame.extended, r.frame.data), r.frame.data)
        for r in records
    ]
    received = received_windows(((t, b, payload_bits(d)) for t, b, d in bits), window_s)
    total = sum(b for _, b, _ in bits)
    end_s = (received[-1][0] + 1) * window_s if received else window_s
    loads = {}
    for bitrate in bitrates:
        # from the window the first frame's time on the wire began in
        began = min((t - b / bitrate for t, b, _ in bits), default=0.0)
        span = end_s - math.floor(began / window_s) * window_s
        capacity = bitrate * window_s
        peak = max(received, key=lambda w: w[2], default=(0, 0, 0, 0))
        busy = busy_windows(((t, b) for t, b, _ in bits), bitrate, window_s)
        busy_peak = max(busy, key=lambda w: w[1], default=(0, 0.0))
        loads[str(bitrate)] = {
            "frames": len(bits),
            "bits": float(total),
            "mean": total / bitrate / span,
            "peak": peak[2] / capacity,
            "peak_at_s": peak[0] * window_s,
            "busy_peak": round(busy_peak[1] / window_s, _BUSY_DIGITS),
            "busy_peak_at_s": busy_peak[0] * window_s,
        }
    return loads
