"""Statistics of a trace: frames by type, node and phase; Fig. 4's metric; bus load."""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass

from wsan_nav.bus.trace import SIMULATION
from wsan_nav.dbc import UGV_ID
from wsan_nav.dbc.protocol import meaning
from wsan_nav.tools.trace.busload import bus_load, frame_bits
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


def trace_stats(
    records: list[Record],
    nodes: int | None = None,
    bitrates: tuple[int, ...] = (125_000, 250_000, 500_000, 1_000_000),
    window_s: float = 0.01,
) -> TraceStats:
    """Everything ``stats`` prints, from the trace alone (``nodes`` if known)."""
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
        channel: _channel_load([r for r in records if r.channel == channel], bitrates, window_s)
        for channel in sorted(channels)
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
    )


def _channel_load(
    records: list[Record], bitrates: tuple[int, ...], window_s: float
) -> dict[str, dict[str, float]]:
    """Mean, peak (the busiest window) and bits, per bitrate. The mean is over the same
    windows as the peak, from the first that holds a frame to the last (so it never
    exceeds the peak)."""
    bits = [
        (r.timestamp, frame_bits(r.frame.can_id, r.frame.extended, r.frame.data)) for r in records
    ]
    total = sum(b for _, b in bits)
    windows = [timestamp // window_s for timestamp, _ in bits]
    span = (max(windows) - min(windows) + 1) * window_s if windows else window_s
    return {
        str(bitrate): {
            "mean": total / bitrate / span,
            "peak": max((load for _, load in bus_load(bits, bitrate, window_s)), default=0.0),
            "bits": float(total),
        }
        for bitrate in bitrates
    }
