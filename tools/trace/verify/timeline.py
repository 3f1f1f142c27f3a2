"""Who was up when, and what each node had advertised when: the trace replayed in time.

Node faults come from the trace's ``SIM_EVENT`` frames (checked against the scenario's
list elsewhere); a node's advertisements from its own ``LEVEL`` frames.
"""

from __future__ import annotations

import bisect
from collections import defaultdict
from dataclasses import dataclass, field

from wsan_nav.tools.trace.records import Record
from wsan_nav.tools.trace.verify.events import Event
from wsan_nav.tools.trace.verify.model import EVENTS


@dataclass(frozen=True)
class FaultEvent:
    """One ``SIM_EVENT`` of the trace."""

    line: int
    ms: float
    kind: str
    node: int
    step: int


def fault_events(records: list[Record]) -> list[FaultEvent]:
    """The injected node faults, in trace order."""
    return [
        FaultEvent(
            r.line,
            r.timestamp * 1000.0,
            EVENTS.get(r.signals["Event"], str(r.signals["Event"])),
            r.signals["Node"],
            r.signals["Step"],
        )
        for r in records
        if r.name == "SIM_EVENT"
    ]


@dataclass
class Faults:
    """When each node went down and came back, by trace line."""

    events: list[FaultEvent]
    touched: frozenset[int] = field(init=False)

    def __post_init__(self) -> None:
        self.touched = frozenset(event.node for event in self.events)

    def down_at(self, line: float) -> set[int]:
        """Nodes down just before trace line ``line`` (crashed or removed, not rebooted)."""
        down: set[int] = set()
        for event in self.events:
            if event.line >= line:
                break
            (down.discard if event.kind == "reboot" else down.add)(event.node)
        return down

    def images_of(self, node: int) -> list[int]:
        """Lines where node ``node`` started a new firmware image (its reboots)."""
        return [e.line for e in self.events if e.node == node and e.kind == "reboot"]


class Advertised:
    """Each field node's own level advertisements (not an attacker's under its id):
    what it had said by any point of the trace, per firmware image."""

    def __init__(self, events: list[Event], faults: Faults) -> None:
        self._lines: dict[int, list[int]] = defaultdict(list)
        self._ms: dict[int, list[float]] = defaultdict(list)
        self._levels: dict[int, list[int]] = defaultdict(list)
        self._earliest: dict[int, list[float]] = defaultdict(list)
        for event in events:
            if event.name == "LEVEL" and (event.accepted or event.stale) and not event.hostile:
                self._lines[event.sender].append(event.line)
                self._ms[event.sender].append(event.ms)
                self._levels[event.sender].append(event.signals["Level"])
                self._earliest[event.sender].append(event.earliest_ms)
        self._reboots = {node: faults.images_of(node) for node in faults.touched}

    def at(self, node: int, line: float) -> int | None:
        """The level node ``node``'s current image had last advertised before ``line``
        (None: nothing since it booted)."""
        lines = self._lines.get(node, [])
        index = bisect.bisect_left(lines, line)
        if index == 0:
            return None
        reboots = [r for r in self._reboots.get(node, ()) if r < line]
        if reboots and lines[index - 1] < reboots[-1]:
            return None
        return self._levels[node][index - 1]

    def waiting_at(self, node: int, line: float, ms: float) -> set[int]:
        """The levels of the node's advertisements after ``line`` that it may have sent
        by ``ms`` (on a bit-timed bus, still waiting for the bus then)."""
        index = bisect.bisect_right(self._lines.get(node, []), line)
        pairs = zip(self._levels[node][index:], self._earliest[node][index:], strict=True)
        return {level for level, earliest in pairs if earliest <= ms}

    def by_time(self, node: int, ms: float) -> int | None:
        """The level node ``node`` had last advertised at or before ``ms`` (any image)."""
        index = bisect.bisect_right(self._ms.get(node, []), ms)
        return self._levels[node][index - 1] if index else None

    def sequence(self, node: int) -> list[tuple[int, int]]:
        """(line, level) of every advertisement of the node, in order."""
        return list(zip(self._lines.get(node, []), self._levels.get(node, []), strict=True))

    def last(self, node: int) -> int | None:
        """The level of the node's last advertisement (any image)."""
        levels = self._levels.get(node)
        return levels[-1] if levels else None
