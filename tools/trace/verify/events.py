"""The trace as the devices experienced it: each network frame in its plain meaning,
whether the receivers act on it, and whether an attacker sent it.

Authenticated frames (``*_AUTH``) mean what their plain counterparts mean; the verifier
holds the deployment's key (as a trusted analyser would) and accepts a frame exactly
when a receiver would: a good MAC and, for levels, a fresh, not repeated freshness
value. In authenticated mode plain frames are refused, as the firmware refuses them.
"""

from __future__ import annotations

from dataclasses import dataclass

from wsan_nav.bus.trace import SIMULATION
from wsan_nav.dbc import UGV_ID
from wsan_nav.firmware.secoc import TICK_MS, WINDOW_TICKS, Authenticator
from wsan_nav.tools.security import deployment_key
from wsan_nav.tools.trace.records import INTERNAL_NAMES, Record
from wsan_nav.tools.trace.verify.model import Scenario

#: authenticated message -> (plain meaning, signals the MAC covers, MAC bits)
AUTHENTICATED = {
    "LEVEL_AUTH": ("LEVEL", ("Level", "Fresh"), 32),
    "LEVEL_REPLY_AUTH": ("LEVEL_REPLY", ("Phase", "Level", "IsTarget"), 23),
    "NB_REPLY_AUTH": ("NB_REPLY", ("Dest", "Phase", "Level"), 24),
}
PLAIN = {plain for plain, _, _ in AUTHENTICATED.values()}


@dataclass(frozen=True)
class Event:
    """One network frame as the protocol sees it."""

    record: Record
    name: str  # the plain meaning
    accepted: bool  # a receiver acts on it
    hostile: bool  # sent by an attacker (as far as the trace shows it)

    @property
    def sender(self) -> int:
        return self.record.sender

    @property
    def signals(self) -> dict[str, int]:
        return self.record.signals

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
        self.auth = Authenticator(deployment_key(scenario.seed)) if scenario.mode.auth else None
        self.field_nodes = scenario.field_nodes
        self.targets = scenario.geometry.targets
        self.babble_victims = {a.victim for a in scenario.attackers if a.kind == "babble"}
        self.spoofed = {
            sender for a in scenario.attackers if a.kind == "spoof" for sender in a.sent
        }
        self.replayed = {a.victim for a in scenario.attackers if a.kind == "replay"}
        self.strict_levels = not scenario.mode.hardened  # a paper node never repeats a level
        self._seen_levels: set[tuple[int, bytes]] = set()
        self._fresh: dict[int, set[tuple[int, int]]] = {}

    def __call__(self, record: Record) -> Event:
        name = record.name
        plain, covered, bits = AUTHENTICATED.get(name, (name, (), 0))
        if name in AUTHENTICATED:
            accepted = self.auth is not None and self._authentic(record, covered, bits)
        else:
            accepted = not (self.auth is not None and name in PLAIN)
        hostile = record.sender >= self.field_nodes and record.sender != UGV_ID
        hostile = hostile or self._impersonation(record, plain)
        if plain == "LEVEL":
            self._seen_levels.add((record.sender, bytes(record.frame.data)))
        return Event(record, plain, accepted, hostile)

    def _authentic(self, record: Record, covered: tuple[str, ...], bits: int) -> bool:
        signals = record.signals
        values = tuple(signals[name] for name in covered)
        if not self.auth.verify(record.name, record.sender, values, signals["Mac"], bits):
            return False
        if record.name != "LEVEL_AUTH":
            return True
        # what every receiver checks: fresh now, and not this sender's value again
        age = (round(record.timestamp * 1000) // TICK_MS - signals["Fresh"]) & 0xFFFF
        seen = self._fresh.setdefault(record.sender, set())
        key = (signals["Fresh"], signals["Level"])
        if age > WINDOW_TICKS or key in seen:
            return False
        seen.add(key)
        return True

    def _impersonation(self, record: Record, plain: str) -> bool:
        """Frames under a field node's id that the node itself never sends."""
        sender, signals = record.sender, record.signals
        if plain == "NB_ACTUATE" and sender in self.babble_victims:
            return not 0 <= signals["Dest"] < self.field_nodes
        if plain != "LEVEL":
            return False
        repeat = (sender, bytes(record.frame.data)) in self._seen_levels
        if sender in self.spoofed and signals["Level"] == 0:
            # a target's own level 0 comes once, at power-on (soft state: can't tell)
            return sender not in self.targets or (self.strict_levels and repeat)
        return sender in self.replayed and self.strict_levels and repeat
