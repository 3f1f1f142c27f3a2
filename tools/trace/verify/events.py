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

from collections import deque
from dataclasses import dataclass

from wsan_nav.bus.trace import SIMULATION
from wsan_nav.dbc import UGV_ID
from wsan_nav.dbc.protocol import FRESH, MAC, SecuredForm, plain_of, secured_forms
from wsan_nav.firmware.secoc import CHALLENGES, Keys, ReplayWindow, restore, too_old_or_new
from wsan_nav.tools.security import deployment_key
from wsan_nav.tools.trace.records import INTERNAL_NAMES, Record
from wsan_nav.tools.trace.verify.model import Scenario


@dataclass(frozen=True)
class Event:
    """One network frame as the protocol sees it."""

    record: Record
    name: str  # the plain meaning
    signals: dict[str, int]  # ... and its signals (what a secured form leaves out, filled in)
    accepted: bool  # a receiver acts on it
    hostile: bool  # sent by an attacker (as far as the trace shows it)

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


def network_records(records: list[Record]) -> list[Record]:
    """The frames of the network channel (the radio), in trace order."""
    return [r for r in records if r.name not in INTERNAL_NAMES and r.channel != SIMULATION]


def events(records: list[Record], scenario: Scenario) -> list[Event]:
    """Every network frame with its meaning, acceptance and origin."""
    classify = _Classifier(scenario)
    return [classify(record) for record in network_records(records)]


class _Classifier:
    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.keys = Keys(deployment_key(scenario.seed)) if scenario.mode.auth else None
        self.forms, self.plain_of = secured_forms(), plain_of()
        self._replays = ReplayWindow()
        self._issued: dict[tuple[str, int], deque[int]] = {}  # (request, sender) -> values
        self.field_nodes = scenario.field_nodes
        self.targets = scenario.geometry.targets
        self.babble_victims = {a.victim for a in scenario.attackers if a.kind == "babble"}
        self.spoofed = {
            sender for a in scenario.attackers if a.kind == "spoof" for sender in a.sent
        }
        self.replayed = {a.victim for a in scenario.attackers if a.kind == "replay"}
        self.strict_levels = not scenario.mode.hardened  # a paper node never repeats a level
        self._seen_levels: set[tuple[int, bytes]] = set()

    def __call__(self, record: Record) -> Event:
        name, signals = record.name, record.signals
        plain = self.plain_of.get(name)
        if plain is not None:
            form = self.forms[plain]
            accepted = self.keys is not None and self._authentic(record, form)
            signals = {**dict(form.constants), **signals}
            signals.pop(MAC)
            signals.pop(FRESH, None)
        else:
            plain = name
            accepted = not (self.keys is not None and name in self.forms)
        hostile = record.sender >= self.field_nodes and record.sender != UGV_ID
        hostile = hostile or self._impersonation(record, plain, signals)
        if plain == "LEVEL":
            self._seen_levels.add((record.sender, bytes(record.frame.data)))
        return Event(record, plain, signals, accepted, hostile)

    def _authentic(self, record: Record, form: SecuredForm) -> bool:
        """What the receivers check (``SecuredLink.decode``), with the sender's clock at
        sending for theirs at receiving."""
        signals, sender = record.signals, record.sender
        values = tuple(signals[name] for name in form.carried)
        if form.answers is not None:
            requester = dict(form.constants).get("Dest", signals.get("Dest"))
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
        return True

    def _impersonation(self, record: Record, plain: str, signals: dict[str, int]) -> bool:
        """Frames under a field node's id that the node itself never sends."""
        sender = record.sender
        if plain == "NB_ACTUATE" and sender in self.babble_victims:
            return not 0 <= signals["Dest"] < self.field_nodes
        if plain != "LEVEL":
            return False
        repeat = (sender, bytes(record.frame.data)) in self._seen_levels
        if sender in self.spoofed and signals["Level"] == 0:
            # a target's own level 0 comes once, at power-on (soft state: can't tell)
            return sender not in self.targets or (self.strict_levels and repeat)
        return sender in self.replayed and self.strict_levels and repeat
