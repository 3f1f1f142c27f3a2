"""Play a trace onto any python-can bus, with python-can's player machinery."""

from __future__ import annotations

from pathlib import Path

import can

from wsan_nav.bus.factory import BusConfig
from wsan_nav.bus.trace import TraceProblem, read_trace


def trace_messages(
    path: str | Path, only: str | None = None
) -> tuple[list[can.Message], list[TraceProblem]]:
    """The trace's frames as python-can messages (optionally one channel's)."""
    messages, problems = [], []
    for item in read_trace(path):
        if isinstance(item, TraceProblem):
            problems.append(item)
            continue
        if only is not None and item.channel != only:
            continue
        messages.append(
            can.Message(
                timestamp=item.timestamp,
                arbitration_id=item.can_id,
                is_extended_id=item.extended,
                is_remote_frame=item.remote,
                is_error_frame=item.error,
                data=None if item.remote else item.data,
                dlc=len(item.data) if not item.remote else 0,
            )
        )
    return messages, problems


def replay(
    path: str | Path,
    bus_config: BusConfig,
    realtime: bool = True,
    only: str | None = None,
    bus: can.BusABC | None = None,
) -> tuple[int, list[TraceProblem]]:
    """Send the trace's frames with their original spacing (``realtime``) or as fast
    as possible, through ``can.MessageSync`` as ``python -m can.player`` does."""
    messages, problems = trace_messages(path, only)
    own = bus is None
    bus = bus or bus_config.open()
    sent = 0
    try:
        for message in can.MessageSync(messages, timestamps=realtime, gap=0.0):
            bus.send(message)
            sent += 1
    finally:
        if own:
            bus.shutdown()
    return sent, problems
