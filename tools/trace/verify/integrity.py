"""Is the trace what the recorder wrote? Readable, canonical, on the right channels,
in time order, and every frame accounted for by the device that sent it."""

from __future__ import annotations

import math
import re
from collections import Counter

from wsan_nav.bus.trace import INTERNAL, NETWORK, SIMULATION, TraceProblem
from wsan_nav.dbc import ADC_ID, CONTROLLER_ID, UGV_ID
from wsan_nav.dbc.protocol import plain_of, secured_forms
from wsan_nav.firmware.attacks import MALFORMED
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.trace.records import INTERNAL_NAMES, Record
from wsan_nav.tools.trace.verify.checks import FAIL, PASS, SKIP, Check, check, listing
from wsan_nav.tools.trace.verify.events import Event, began_s
from wsan_nav.tools.trace.verify.model import Scenario
from wsan_nav.tools.trace.verify.timeline import Advertised

_WRONG_LENGTH = re.compile(r"^wrong_length: (\w+) has ")
_TOLERANCE_MS = 0.5  # timestamps are written with microseconds; clocks tick in ms


def readable(records: list[Record], problems: list[TraceProblem], scenario: Scenario) -> Check:
    """Every line is a classic CAN frame of the DBC, and the trace is complete; the
    only frames allowed not to decode are a spoofer's malformed ones, as many as it
    says it sent."""
    malformed = sum(
        by_name.get(MALFORMED, 0) for a in scenario.attackers for by_name in a.sent.values()
    )
    explained = [p for p in problems if _WRONG_LENGTH.match(p.message)] if malformed else []
    other = [p for p in problems if p not in explained]
    faults = [f"line {p.line}: {p.message}" for p in other]
    if malformed and len(explained) != malformed:
        faults.append(f"{len(explained)} malformed frames, the spoofer sent {malformed}")
    if not records:
        faults.append("no frames")
    extra = f", {malformed} malformed frames from the spoofer" if malformed else ""
    return check("trace readable", faults, f"{len(records)} frames decode with the DBC{extra}")


def canonical(records: list[Record], codec: Codec) -> Check:
    """Each frame's bytes are exactly what encoding its signals gives (unused bits zero)."""
    faults = []
    for record in records:
        again = codec.encode(record.name, record.sender, **record.signals)
        if again.data != record.frame.data:
            faults.append(f"line {record.line}: {record.name} {record.frame.data.hex()}")
    return check("frames as the DBC encodes them", faults, "every frame re-encodes to its bytes")


def channels(records: list[Record]) -> Check:
    """Network, UGV-internal and simulation frames each on their own channel."""
    faults = []
    for record in records:
        expected = _channel_of(record)
        if record.channel != expected:
            faults.append(f"line {record.line}: {record.name} on {record.channel}")
    return check("frames on their channels", faults, "net, ugv and sim frames where they belong")


def _channel_of(record: Record) -> str:
    if record.name in INTERNAL_NAMES:
        return INTERNAL
    if record.name.startswith("SIM_"):
        return SIMULATION
    return NETWORK


def time_order(records: list[Record], scenario: Scenario) -> Check:
    """Timestamps never go back, and none lies beyond the end of the run."""
    faults, last = [], 0.0
    end = scenario.end_ms
    for record in records:
        ms = record.timestamp * 1000.0
        if ms < last - _TOLERANCE_MS or ms < -_TOLERANCE_MS:
            faults.append(f"line {record.line}: {record.timestamp:.6f} s goes back")
        elif end is not None and scenario.mode.delay_ms and ms > end + _TOLERANCE_MS:
            faults.append(f"line {record.line}: {record.timestamp:.6f} s after the end ({end} ms)")
        last = max(last, ms)
    return check("time order", faults, "timestamps monotone, within the run")


_STAMP_S = 1.5e-6  # a .log stamps to the microsecond: two ends may each be off by half


def on_the_wire(records: list[Record], scenario: Scenario) -> Check:
    """On a bit-timed channel one frame at a time: each takes its stuffed length at the
    channel's bitrate and ends at its timestamp, so none begins before the previous one
    ended (a frame moved in time, or one the bus never carried, breaks this)."""
    rates = scenario.mode.bitrates
    if not rates:
        return Check("frames fit the bitrate", SKIP, "no channel was bit-timed")
    bad, ended = [], {}
    for record in records:
        rate = rates.get(record.channel)
        if rate is None:
            continue
        began = began_s(record, rate)
        if began < ended.get(record.channel, -math.inf) - _STAMP_S:
            late = (ended[record.channel] - began) * 1e6
            bad.append(f"line {record.line}: begins {late:.0f} us before the frame before it ends")
        ended[record.channel] = max(ended.get(record.channel, -math.inf), record.timestamp)
    named = ", ".join(f"{channel} {rate} bit/s" for channel, rate in sorted(rates.items()))
    return check("frames fit the bitrate", bad, f"one frame at a time on {named}")


def accounted(records: list[Record], scenario: Scenario) -> Check:
    """Frames per (sender, message) equal what each device says it sent: every node,
    every attacker (under the ids it claims), the controller and the ADC (simulation
    frames are checked against the faults and the plant instead).

    A frame deleted, duplicated or moved to another sender breaks this."""
    expected = expected_frames(scenario)
    found = Counter((r.sender, r.name) for r in records if r.channel != SIMULATION)
    faults = [
        f"{_who(sender)} {name}: trace {found.get((sender, name), 0)}, scenario {count}"
        for (sender, name), count in sorted((expected | found).items())
        if found.get((sender, name), 0) != expected.get((sender, name), 0)
    ]
    total = sum(found.values())
    return Check(
        "frames accounted for",
        FAIL if faults else PASS,
        listing(faults) if faults else f"{total} frames, each from a device that says it sent it",
    )


def _who(sender: int) -> str:
    return "UGV" if sender == UGV_ID else f"sender {sender}"


def expected_frames(scenario: Scenario) -> Counter:
    """(sender, message) -> frames, from the scenario's own counts."""
    expected: Counter = Counter()
    for node in scenario.nodes:
        for name, count in node["sent"].items():
            expected[(int(node["id"]), name)] += int(count)
    for attacker in scenario.attackers:
        for sender, by_name in attacker.sent.items():
            for name, count in by_name.items():
                if name != MALFORMED:
                    expected[(sender, name)] += count
    navigation = scenario.navigation
    if navigation is not None:
        for name, count in navigation.get("ugv_sent", {}).items():
            expected[(CONTROLLER_ID if name in INTERNAL_NAMES else UGV_ID, name)] += int(count)
        expected[(ADC_ID, "ADC_SAMPLE")] = int(navigation.get("adc_frames", 0))
    for report in scenario.document.get("bus", {}).values():  # sent, never on the bus
        for sender, by_name in report.get("unsent", {}).items():
            for name, count in by_name.items():
                expected[(int(sender), name)] -= int(count)
    return +expected


def of_the_mode(events: list[Event], advertised: Advertised, scenario: Scenario, faults) -> Check:
    """Every device speaks as its mode makes it: authenticated frames only, and all of
    them good, in ``--auth`` runs (plain ones never); re-floods only hardened; and a
    hardened field re-advertises its levels (soft state), which the paper's never does.
    An attacker's frames, under whatever id, are not the devices'."""
    mode = scenario.mode
    bad = []
    for event in events:
        if event.hostile:
            continue
        name, where = event.record.name, f"line {event.line}: {event.record.name}"
        if name in plain_of() and not mode.auth:
            bad.append(f"{where} from {event.sender} in a run without --auth")
        elif name in secured_forms() and mode.auth:
            bad.append(f"{where} from {event.sender}, unauthenticated in an --auth run")
        elif name in plain_of() and not event.accepted and not event.stale:
            bad.append(f"{where} from {event.sender}: bad MAC or stale, and no attacker's")
        elif event.name == "REFLOOD" and not mode.hardened:
            bad.append(f"{where} from {event.sender} in the paper's protocol")
    if mode.hardened:
        silent = [
            node
            for node in range(scenario.field_nodes)
            if node not in faults.touched and len(advertised.sequence(node)) == 1
        ]
        if silent:
            bad.append(f"hardened, but nodes {silent[:5]} advertised their level only once")
    return check("frames of the mode", bad, "every device speaks as its mode makes it")
