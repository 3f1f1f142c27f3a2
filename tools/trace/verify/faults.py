"""Node faults: the trace's ``SIM_EVENT`` frames are exactly the scenario's applied
faults, and a node that is down sends nothing."""

from __future__ import annotations

from wsan_nav.tools.trace.verify.checks import PASS, WARN, Check, check
from wsan_nav.tools.trace.verify.events import Event
from wsan_nav.tools.trace.verify.model import TIME_SYNC_ERROR_MS, WALL_CLOCK_TRIP_MS, Scenario
from wsan_nav.tools.trace.verify.timeline import Faults

_TOLERANCE_MS = 0.5


def _on_time(event_ms: float, at_ms: float, scenario: Scenario) -> bool:
    """The trace has the fault when the scenario says; on the wall clock (a rehearsal)
    the frame that announces it reaches the tap a little later, stamped by a clock
    synchronised to the master's within a few ms (SYNC's own trip is not compensated)."""
    if scenario.mode.delay_ms is None:
        return at_ms - TIME_SYNC_ERROR_MS <= event_ms <= at_ms + WALL_CLOCK_TRIP_MS
    return abs(event_ms - at_ms) <= _TOLERANCE_MS


def recorded(faults: Faults, scenario: Scenario) -> Check:
    """Every fault the scenario says was applied is in the trace, when and where it says,
    and no other: a forged or deleted ``SIM_EVENT`` cannot explain a level."""
    trace = faults.events
    listed = scenario.faults_applied
    bad = []
    for index in range(max(len(trace), len(listed))):
        event = trace[index] if index < len(trace) else None
        entry = listed[index] if index < len(listed) else None
        if event is None:
            bad.append(f"{entry['kind']} of node {entry['node']}: in the scenario, not the trace")
        elif entry is None:
            bad.append(f"line {event.line}: {event.kind} of node {event.node}: not in the scenario")
        elif (event.kind, event.node, event.step) != (
            entry["kind"],
            entry["node"],
            _step(entry),
        ) or not _on_time(event.ms, float(entry["at_ms"]), scenario):
            bad.append(f"line {event.line}: {event.kind} of {event.node}, scenario {entry}")
    if bad:
        return check("faults as recorded", bad, "")
    if scenario.faults_pending:
        return Check(
            "faults as recorded",
            WARN,
            f"{len(trace)} applied; {len(scenario.faults_pending)} planned never happened",
        )
    return Check("faults as recorded", PASS, f"{len(trace)} faults, each in the scenario")


def _step(entry: dict) -> int:
    return min(int(entry["at_step"]), 0xFFFF)


def silent_when_down(events: list[Event], faults: Faults, scenario: Scenario) -> Check:
    """A crashed or removed node sends nothing until it reboots (frames under its id
    from an attacker that claims it are not its own). On the wall clock (a rehearsal)
    a node goes down when its program hears the fault's ``SIM_EVENT``: what it sent
    before that may reach the trace after it, within one trip; on a bit-timed bus, the
    frame it had on the wire ends after it."""
    down: dict[int, float] = {}  # node -> when its fault was recorded (ms)
    grace = WALL_CLOCK_TRIP_MS if scenario.mode.delay_ms is None else scenario.mode.frame_ms
    pending = list(faults.events)
    bad = []
    for event in events:
        while pending and pending[0].line < event.line:
            fault = pending.pop(0)
            if fault.kind == "reboot":
                down.pop(fault.node, None)
            else:
                down[fault.node] = fault.ms
        since = down.get(event.sender)
        if since is not None and event.ms - since > grace and not event.hostile:
            bad.append(f"line {event.line}: {event.name} from node {event.sender}, which is down")
    return check("failed nodes silent", bad, f"{len(faults.touched)} nodes failed")
