"""The trace as the devices experienced it: each network frame in its plain meaning,
whether the receivers act on it, and whether an attacker sent it.

Secured frames (``*_AUTH``, SecOC) mean what their plain counterparts mean; the verifier
holds the deployment's key (as a trusted analyser would) and accepts a frame exactly
when a receiver would (``firmware/secoc.py``): a good MAC over a freshness value
restored from the sender's clock, in the window and not used before by the sender, or,
for a response, over the freshness of one of the requester's recent requests. In
authenticated mode plain frames are refused, as the firmware refuses them.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass

from wsan_nav.bus.trace import NETWORK, SIMULATION
from wsan_nav.dbc import UGV_ID
from wsan_nav.dbc.protocol import FRESH, MAC, SecuredForm, plain_of, secured_forms
from wsan_nav.firmware.secoc import CHALLENGES, Keys, ReplayWindow, restore, too_old_or_new
from wsan_nav.tools.security import deployment_key
from wsan_nav.tools.trace.busload import frame_bits
from wsan_nav.tools.trace.records import INTERNAL_NAMES, Record
from wsan_nav.tools.trace.verify.model import TIME_SYNC_ERROR_MS, WALL_CLOCK_TRIP_MS, Scenario

_MICROSECOND_MS = 0.001


@dataclass(frozen=True)
class Event:
    """One network frame as the protocol sees it."""

    record: Record
    name: str  # the plain meaning
    signals: dict[str, int]  # ... and its signals (what a secured form leaves out, filled in)
    accepted: bool  # a receiver acts on it
    hostile: bool  # sent by an attacker (as far as the trace shows it)
    stale: bool = False  # authentic when sent, but it waited for a bit-timed bus too long
    busy_since: float | None = None  # bit-timed: the bus was busy from then (ms) until it began

    @property
    def sender(self) -> int:
        return self.record.sender

    @property
    def ms(self) -> float:
        """The sender's clock when it sent the frame, in ms."""
        return self.record.timestamp * 1000.0

    @property
    def line(self) -> int:
        return self.record.line

    @property
    def earliest_ms(self) -> float:
        """The earliest its sender can have sent it: when it began, or on a bit-timed bus
        the start of the busy stretch it waited through."""
        return self.ms if self.busy_since is None else self.busy_since


def network_records(records: list[Record]) -> list[Record]:
    """The frames of the network channel (the radio), in trace order."""
    return [r for r in records if r.name not in INTERNAL_NAMES and r.channel != SIMULATION]


def events(records: list[Record], scenario: Scenario) -> list[Event]:
    """Every network frame with its meaning, acceptance and origin."""
    network = network_records(records)
    bitrate = scenario.mode.bitrates.get(NETWORK)
    classify = _Classifier(scenario, None if bitrate is None else _busy_since(network, bitrate))
    return [classify(record) for record in network]


def began_s(record: Record, bitrate: int) -> float:
    """When a frame began on a bit-timed bus (s): it ends at its timestamp and takes its
    stuffed length (``frame_bits``) at ``bitrate``."""
    frame = record.frame
    return record.timestamp - frame_bits(frame.can_id, frame.extended, frame.data) / bitrate


def _busy_since(records: list[Record], bitrate: int) -> dict[int, float]:
    """Line -> since when (ms) the bus had been busy without a pause when the frame began:
    the earliest its sender can have sent it (a frame waits only while the bus is busy)."""
    since, run, end = {}, 0.0, -math.inf
    for record in records:
        ms, start = record.timestamp * 1000.0, began_s(record, bitrate) * 1000.0
        if start > end + _MICROSECOND_MS:  # a .log stamps to the microsecond
            run = start
        since[record.line], end = run, ms
    return since


class _Classifier:
    def __init__(self, scenario: Scenario, busy_since: dict[int, float] | None) -> None:
        self.scenario = scenario
        self._busy_since = busy_since
        self._wall_clock = scenario.mode.delay_ms is None
        self._newest: dict[int, int] = {}  # sender -> its latest frame's freshness value
        self._ever_issued: dict[tuple[str, int], set[int]] = {}  # for responses gone stale
        self.keys = Keys(deployment_key(scenario.seed)) if scenario.mode.auth else None
        self.forms, self.plain_of = secured_forms(), plain_of()
        self._replays = ReplayWindow()
        self._issued: dict[tuple[str, int], deque[int]] = {}  # (request, sender) -> values
        self.field_nodes = scenario.field_nodes
        self._attackers_frames: Counter[tuple[int, int, bytes]] = Counter()
        for attacker in scenario.attackers:
            self._attackers_frames.update(attacker.frames)

    def __call__(self, record: Record) -> Event:
        name, signals = record.name, record.signals
        plain = self.plain_of.get(name)
        if plain is not None:
            form = self.forms[plain]
            asker = self._asker(form, record) if self.keys and form.to_asker else UGV_ID
            accepted = self.keys is not None and self._authentic(record, form, asker)
            stale = not accepted and self.keys is not None and self._went_stale(record, form, asker)
            signals = {**dict(form.constants), **dict.fromkeys(form.to_asker, asker), **signals}
            signals.pop(MAC)
            signals.pop(FRESH, None)
        else:
            plain, stale = name, False
            accepted = not (self.keys is not None and name in self.forms)
        hostile = record.sender >= self.field_nodes and record.sender != UGV_ID
        hostile = self._an_attackers(record) or hostile
        since = None if self._busy_since is None else self._busy_since.get(record.line)
        return Event(record, plain, signals, accepted, hostile, stale, since)

    def _asker(self, form: SecuredForm, record: Record) -> int:
        """Whom a response without ``Dest`` answers: the device whose recent request
        its MAC covers (the first UGV if none: then it is not authentic)."""
        signals = record.signals
        for (kind, asker), issued in self._issued.items():
            covered = tuple(signals[name] for name in form.carried) + (asker,)
            if kind == form.answers and any(
                self.keys.mac(form, record.sender, covered, f) == signals[MAC] for f in issued
            ):
                return asker
        return UGV_ID

    def _authentic(self, record: Record, form: SecuredForm, asker: int) -> bool:
        """What the receivers check (``SecuredLink.decode``), with the sender's clock at
        sending for theirs at receiving."""
        signals, sender = record.signals, record.sender
        values = tuple(signals[name] for name in form.carried)
        if form.answers is not None:
            requester = signals.get("Dest", asker)
            values += (asker,) * len(form.to_asker)
            issued = self._issued.get((form.answers, requester), ())
            return any(self.keys.mac(form, sender, values, f) == signals[MAC] for f in issued)
        now = round(record.timestamp * 1000)
        freshness = restore(signals[FRESH], form.fresh_bits, now)
        if self.keys.mac(form, sender, values, freshness) != signals[MAC]:
            return False
        if too_old_or_new(freshness, now) is not None or not self._replays.accept(
            sender, freshness
        ):
            return False
        self._issued.setdefault((form.plain, sender), deque(maxlen=CHALLENGES)).append(freshness)
        self._ever_issued.setdefault((form.plain, sender), set()).add(freshness)
        self._newest[sender] = freshness
        return True

    def _went_stale(self, record: Record, form: SecuredForm, asker: int) -> bool:
        """A frame its receivers refuse may be the sender's own, stale by the time it got
        through (``_earliest``): its MAC is good for a freshness value of that time (for a
        response, of any request the requester made)."""
        earliest = self._earliest(record)
        if earliest is None:
            return False
        signals, sender, mac = record.signals, record.sender, self.keys.mac
        values = tuple(signals[name] for name in form.carried)
        if form.answers is not None:
            values += (asker,) * len(form.to_asker)
            issued = self._ever_issued.get((form.answers, signals.get("Dest", asker)), ())
            return any(mac(form, sender, values, f) == signals[MAC] for f in issued)
        step = 1 << max(form.fresh_bits - 1, 0)  # every value the low bits can stand for
        floor = earliest if self._wall_clock else -math.inf  # (below it: a replay)
        when = record.timestamp * 1000.0
        while when >= earliest - step:
            freshness = restore(signals[FRESH], form.fresh_bits, round(when))
            if freshness >= floor and mac(form, sender, values, freshness) == signals[MAC]:
                self._newest[sender] = freshness
                return True
            when -= step
        return False

    def _earliest(self, record: Record) -> float | None:
        """The earliest (ms) a refused frame can have been made, if it may be its sender's
        gone stale: on a bit-timed bus, when the bus became busy before it (a frame waits
        only while the bus is busy); on the wall clock, just after the sender's previous
        frame (its freshness values only grow, and a thread kept off the CPU of a loaded
        machine sends a frame any time after making it: 450 ms is past SecOC's window);
        None on the scheduler's clock, which delivers every frame within its window."""
        if self._busy_since is not None:
            return self._busy_since.get(record.line)
        if self._wall_clock:
            return self._newest.get(record.sender, -1) + 1
        return None

    def _an_attackers(self, record: Record) -> bool:
        """True for a frame an attacker says it sent (at that time, that id, those
        bytes): under whatever id it claims, it is not that device's. On the wall clock
        (a rehearsal) the trace stamps a frame when it reached the tap, a few ms after
        the attacker's clock said it sent it: the earliest listed send in that window."""
        frame = record.frame
        ms = round(record.timestamp * 1000)
        if self.scenario.mode.delay_ms is not None:
            candidates = [(ms, frame.can_id, bytes(frame.data))]
        else:
            window = range(ms - WALL_CLOCK_TRIP_MS, ms + TIME_SYNC_ERROR_MS + 1)
            candidates = [(sent, frame.can_id, bytes(frame.data)) for sent in window]
        for key in candidates:
            left = self._attackers_frames.get(key, 0)
            if left:
                self._attackers_frames[key] = left - 1
                return True
        return False
