"""Play a trace onto any python-can bus, with python-can's player machinery."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import can

from wsan_nav.bus.factory import BusConfig
from wsan_nav.bus.trace import TraceProblem, read_trace


def trace_messages(
    path: str | Path, problems: list[TraceProblem], only: str | None = None
) -> Iterator[can.Message]:
    """The trace's frames as python-can messages (optionally one channel's), read as
    they are played; what is not a frame goes to ``problems``. The end-of-trace
    record is not a frame: it is never played."""
    for item in read_trace(path):
        if isinstance(item, TraceProblem):
            problems.append(item)
        elif only is None or item.channel == only:
            yield can.Message(
                timestamp=item.timestamp,
                arbitration_id=item.can_id,
                is_extended_id=item.extended,
                is_remote_frame=item.remote,
                is_error_frame=item.error,
                data=None if item.remote else item.data,
                dlc=len(item.data) if not item.remote else 0,
            )


MAX_GAP_S = 5.0  # the longest pause a real-time replay keeps


def replay(
    path: str | Path,
    bus_config: BusConfig,
    realtime: bool = True,
    only: str | None = None,
    bus: can.BusABC | None = None,
) -> tuple[int, list[TraceProblem]]:
    """Send the trace's frames with their original spacing (``realtime``) or as fast
    as possible, through ``can.MessageSync`` as ``python -m can.player`` does; a pause
    longer than ``MAX_GAP_S`` in the trace is played as ``MAX_GAP_S`` (python-can's
    ``skip``), so a stray timestamp cannot stall the replay for ever."""
    problems: list[TraceProblem] = []
    messages = trace_messages(path, problems, only)
    own = bus is None
    bus = bus or bus_config.open()
    sent = 0
    try:
        synced = can.MessageSync(messages, timestamps=realtime, gap=0.0, skip=MAX_GAP_S)
        for message in synced:
            bus.send(message)
            sent += 1
    finally:
        if own:
            bus.shutdown()
    return sent, problems
