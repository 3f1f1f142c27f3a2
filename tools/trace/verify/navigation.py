"""Algorithm 2 from the trace: each phase rebuilt from the frames (request, replies, B,
B's query, the triplet, the moves, the end), checked against geometry and the rules of
the protocol, and the mission's outcome derived from the UGV's own frames."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

from wsan_nav.dbc import NONE_ID, UGV_ID, UNASSIGNED_LEVEL
from wsan_nav.dbc.protocol import choices, meaning
from wsan_nav.firmware.attacks import MALFORMED
from wsan_nav.tools.faults import NodeFault
from wsan_nav.tools.trace.records import Record
from wsan_nav.tools.trace.verify.checks import FAIL, PASS, WARN, Check, check, listing
from wsan_nav.tools.trace.verify.events import Event
from wsan_nav.tools.trace.verify.levels import SoftLevels
from wsan_nav.tools.trace.verify.model import Scenario
from wsan_nav.tools.trace.verify.timeline import Advertised, Faults
from wsan_nav.ugv.controller.stepping import STEPPINGS

_TOLERANCE = 1e-6


_FREQUENCY = choices("NB_ACTUATE", "Frequency")
F1, F2, F3 = _FREQUENCY["F1"], _FREQUENCY["F2"], _FREQUENCY["F3"]
RECOVERY = choices("UGV_OFF", "Reason")["RECOVERY"]
_STEP_LIMIT = choices("UGV_OFF", "Reason")["STEP_LIMIT"]
_OSCILLATION = choices("UGV_OFF", "Reason")["OSCILLATION"]
_BEACON = {name.lower(): code for name, code in choices("UGV_NB_ON", "Beacon").items()}
#: MOVE_CMD, as the DBC's comments define it: Heading in 1/2^16 of a turn, Distance in
#: 1/1024 of the drive's step
_TURN, _ONE_STEP = 1 << 16, 1024


class Pose:
    """The UGV's true position at any trace line: the path index is the number of
    ``MOVE_CMD`` frames before it (the controller waits for each move to be made)."""

    def __init__(self, records: list[Record], path: list[tuple[float, float]]) -> None:
        self.path = path
        self._moves: dict[int, int] = {}
        moves = 0
        for record in records:
            self._moves[record.line] = moves
            moves += record.name == "MOVE_CMD"

    def at(self, line: int) -> tuple[float, float] | None:
        index = self._moves.get(line, 0)
        return self.path[index] if index < len(self.path) else None

    def moves_at(self, line: int) -> int:
        """Moves made before trace line ``line``."""
        return self._moves.get(line, 0)


@dataclass
class Round:
    """One round of B's: its query, the neighbours' replies, the actuations, its NB_IDS
    (the paper's B starts a new round at every UGV_NB_ON it hears)."""

    queries: list[Event] = field(default_factory=list)
    nb_replies: dict[int, Event] = field(default_factory=dict)
    actuated: dict[int, set[int]] = field(default_factory=dict)  # node -> frequencies
    ids: list[Event] = field(default_factory=list)

    @property
    def announced(self) -> tuple[int, int, int] | None:
        """(A, B, C) as the round's first NB_IDS names them (ids as on the wire)."""
        if not self.ids:
            return None
        signals = self.ids[0].signals
        return signals["NodeA"], self.ids[0].sender, signals["NodeC"]


@dataclass
class Phase:
    """One phase of Algorithm 2 as the trace shows it."""

    number: int  # the Phase signal (mod 256)
    requests: list[Event] = field(default_factory=list)
    replies: dict[int, Event] = field(default_factory=dict)  # of the latest request (late: any)
    b: int | None = None
    nb_on: list[Event] = field(default_factory=list)
    rounds: list[Round] = field(default_factory=lambda: [Round()])
    moves: int = 0
    offs: list[Event] = field(default_factory=list)
    relayed: list[Event] = field(default_factory=list)  # B's NB_OFF for the phase
    silenced: list[Event] = field(default_factory=list)  # UGV_OFF of a B that never reported
    short_moves: int = 0  # moves no longer than rho (the adaptive step's refinements)
    on_at_minimum: dict[int, int] | None = None  # the actuators on when the UGV stopped

    @property
    def round(self) -> Round:
        """B's current round."""
        return self.rounds[-1]

    @property
    def triplet(self) -> tuple[int | None, int, int | None] | None:
        """(A, B, C) the UGV ended the phase with (its UGV_OFF), or, if the run ended in
        the phase, the triplet it moved with."""
        if self.offs:
            signals = self.offs[0].signals
            return _id(signals["NodeA"]), signals["NodeB"], _id(signals["NodeC"])
        announced = [r.announced for r in self.rounds if r.announced is not None]
        if announced and self.moves:
            a, b, c = announced[-1]
            return _id(a), b, _id(c)
        return None


def _id(value: int) -> int | None:
    return None if value == NONE_ID else value


@dataclass
class ActuatorField:
    """The actuators on, rebuilt from the commands of the trace: what a node heard is
    what was in range of its sender (exact on a lossless channel with bounded deliveries
    in the paper's mode; ``exact`` is False elsewhere, and the run's own claims are then
    taken: on the wall clock an actuator may switch on after the UGV has decided)."""

    exact: bool = False
    on: dict[int, int] = field(default_factory=dict)  # node -> frequency
    by: dict[int, tuple[int, int]] = field(default_factory=dict)  # node -> (B, phase)

    conflicts: int = 0  # switch-ons at a frequency another node held, as the plant counts
    now: float = 0.0  # the ms of the frame being replayed
    log: list[tuple[float, int, int | None]] = field(default_factory=list)  # each switch

    def switch_on(self, node: int, frequency: int, b: int, phase: int) -> None:
        if self.on.get(node) != frequency:
            self.log.append((self.now, node, frequency))
        self.on[node], self.by[node] = frequency, (b, phase)
        self.conflicts += sum(1 for f in self.on.values() if f == frequency) > 1

    def switch_off(self, nodes) -> None:
        for node in list(nodes):
            if self.on.pop(node, None) is not None:
                self.log.append((self.now, node, None))


@dataclass
class Navigation:
    """Everything the navigation checks need."""

    scenario: Scenario
    records: list[Record]
    events: list[Event]
    advertised: Advertised
    faults: Faults
    pose: Pose
    params: dict
    summary: dict
    triplets: list[dict]
    phases: list[Phase] = field(default_factory=list)
    problems: dict[str, list[str]] = field(default_factory=dict)
    obeyed: list[Event] = field(default_factory=list)  # forged commands the field took
    closing: list[Event] = field(default_factory=list)  # UGV_OFF again once it was over
    actuators: ActuatorField = field(default_factory=ActuatorField)
    soft: SoftLevels | None = None  # hardened: what each node's level can be
    late: str | None = None  # why an answer may have missed its window (a bit-timed bus)
    unplaced: list[Event] = field(default_factory=list)  # answers of a phase already over

    @property
    def answers_complete(self) -> bool:
        """Whoever must answer does, within the window its asker waits: a lossless
        run whose answers were all in time."""
        return self.scenario.mode.lossless and self.late is None

    def fault(self, rule: str, text: str) -> None:
        self.problems.setdefault(rule, []).append(text)


RULES = (
    ("requests", "UGV requests in phase order"),
    ("replies", "replies: from within r_c, the replier's own level"),
    ("b", "B a lowest-level replier, not a target"),
    ("queries", "B's query and its neighbours' replies"),
    ("triplet", "triplets (C below B, A and C neighbours of B, actuated to match)"),
    ("moves", "moves in sequence, inside a phase"),
    ("ends", "each phase ended with its own triplet"),
)


#: what an attacker sends that the UGV or B may act on (a sinkhole's answers, a forged
#: NB_IDS under B's id)
_HEEDED_FROM_ATTACKERS = frozenset({"LEVEL_REPLY", "NB_REPLY", "NB_IDS"})
#: commands that make a node act outside the UGV's phases when forged and obeyed
_COMMANDS = frozenset({"UGV_NB_ON", "NB_ACTUATE", "UGV_OFF", "REFLOOD"})


def rebuild(nav: Navigation) -> None:
    """Walk the trace once, phase by phase, noting every rule a frame breaks."""
    by_line = {event.line: event for event in nav.events}
    mode = nav.scenario.mode
    nav.actuators.exact = (
        mode.timed
        and not mode.late_ms  # a command delivered late may land after the UGV decided
        and not mode.hardened
        and not nav.faults.touched
        and not nav.scenario.attackers
    )
    phase: Phase | None = None
    for record in nav.records:
        if record.name == "MOVE_CMD":
            _on_move(nav, phase, record)
            continue
        event = by_line.get(record.line)
        if event is None or not event.accepted:
            continue
        nav.actuators.now = event.ms
        if event.hostile and event.name in _COMMANDS:
            nav.obeyed.append(event)
        if event.name == "UGV_REQUEST":
            if phase is not None and phase.b is None and nav.answers_complete:
                _everyone_replied(nav, phase)
            phase = _on_request(nav, phase, event)
        elif _closes_again(nav, phase, event):
            _on_off(nav, _earlier(nav, event.signals["Phase"]), event)
            nav.closing.append(event)
        elif phase is not None and (not event.hostile or event.name in _HEEDED_FROM_ATTACKERS):
            _on_frame(nav, phase, event)
    if phase is not None and phase.b is None and nav.answers_complete:
        _everyone_replied(nav, phase)
    _closing_is_last(nav)
    for ended in nav.phases:
        if ended.offs:
            _check_end(nav, ended, ended is nav.phases[-1])
            if nav.actuators.exact:
                _check_relay(nav, ended)


def _on_request(nav: Navigation, phase: Phase | None, event: Event) -> Phase:
    number = event.signals["Phase"]
    if phase is None:
        if number != 0:
            nav.fault("requests", f"line {event.line}: the first phase is {number}, not 0")
    elif number not in (phase.number, (phase.number + 1) % 256):
        nav.fault("requests", f"line {event.line}: phase {phase.number} -> {number}")
    elif number != phase.number and not _ended(nav, phase):
        nav.fault(
            "requests", f"line {event.line}: phase {number} before phase {phase.number} ended"
        )
    if phase is None or number != phase.number:
        phase = Phase(number)
        nav.phases.append(phase)
    elif phase.b is not None:
        nav.fault("requests", f"line {event.line}: a new request in phase {number} after B")
    phase.requests.append(event)
    if nav.late is None:  # else a reply to an earlier request may come after this one
        phase.replies = {}
    point, geometry, field = nav.pose.at(event.line), nav.scenario.geometry, nav.actuators
    field.switch_off(  # a node still on for an earlier phase goes off when it hears one
        node
        for node in field.on
        if field.by[node][1] != number and point is not None and geometry.near(node, point)
    )
    return phase


def _on_frame(nav: Navigation, phase: Phase, event: Event) -> None:
    handler = _HANDLERS.get(event.name)
    if handler is not None:
        handler(nav, phase, event)


def _on_reply(nav: Navigation, phase: Phase, event: Event) -> None:
    geometry, signals, sender = nav.scenario.geometry, event.signals, event.sender
    where = f"line {event.line}: LEVEL_REPLY from {sender}"
    if _late_answer(nav, phase, event):
        return
    point = nav.pose.at(phase.requests[-1].line)
    if signals["Phase"] != phase.number or signals["Dest"] != UGV_ID:
        nav.fault("replies", f"{where}: phase {signals['Phase']} in phase {phase.number}")
    if point is None or not geometry.near(sender, point):
        nav.fault("replies", f"{where}: not within r_c of the UGV")
    if not event.hostile:
        if bool(signals["IsTarget"]) != (sender in geometry.targets):
            nav.fault("replies", f"{where}: IsTarget {signals['IsTarget']}")
        if not nav.scenario.mode.hardened:
            own = nav.advertised.at(sender, event.line)
            own = UNASSIGNED_LEVEL if own is None else own
            if signals["Level"] != own:
                nav.fault("replies", f"{where}: level {signals['Level']}, it advertised {own}")
        else:
            _soft_level(nav, "replies", where, event)
    phase.replies[sender] = event


def _late_answer(nav: Navigation, phase: Phase, event: Event) -> bool:
    """On a bit-timed bus an answer of an earlier phase may come after the UGV moved on:
    it is not placed in a phase (``unplaced``: which one it missed is not in the trace)."""
    number = event.signals["Phase"]
    if nav.late is None or number == phase.number:
        return False
    if any(p.number == number for p in nav.phases[:-1]):
        nav.unplaced.append(event)
        return True
    return False


def _on_nb_on(nav: Navigation, phase: Phase, event: Event) -> None:
    b, signals = event.signals["Dest"], event.signals
    where = f"line {event.line}: UGV_NB_ON to {b}"
    beacon = _BEACON[nav.params.get("beacon", "triplet")]
    if signals["Phase"] != phase.number or signals["Beacon"] != beacon:
        nav.fault("b", f"{where}: phase {signals['Phase']}, beacon {signals['Beacon']}")
    known = {n: e for n, e in phase.replies.items() if e.signals["Level"] != UNASSIGNED_LEVEL}
    reply = known.get(b)
    if reply is None:
        nav.fault("b", f"{where}: not a replier with a level")
    else:
        if reply.signals["IsTarget"]:
            nav.fault("b", f"{where}: a target (the mission should have ended)")
        lowest = min(e.signals["Level"] for e in known.values())
        if nav.scenario.mode.timed and reply.signals["Level"] != lowest:
            nav.fault("b", f"{where}: level {reply.signals['Level']}, lowest {lowest}")
    if phase.b is not None and phase.b != b:
        nav.fault("b", f"{where}: B was {phase.b}")
    if phase.b is None and nav.answers_complete:
        _everyone_replied(nav, phase)
    phase.b = b
    phase.nb_on.append(event)


def _over(nav: Navigation, phase: Phase) -> bool:
    """The phase ended (its UGV_OFF), or a later one began (the UGV moved on)."""
    return bool(phase.offs or phase.silenced) or phase is not nav.phases[-1]


def _ended(nav: Navigation, phase: Phase) -> bool:
    """A phase ends with the UGV's UGV_OFF, or (hardened) when B stayed silent through
    every retry: the only way the UGV moves on without switching a triplet off."""
    if phase.offs or phase.silenced:
        return True
    retries = int(nav.params.get("controller", {}).get("retries", 3))
    return nav.scenario.mode.hardened and len(phase.nb_on) >= retries


def _everyone_replied(nav: Navigation, phase: Phase) -> None:
    """Lossless channel: every node within r_c of the UGV answered the request (but
    those a fault ever touched: they may have failed in the window)."""
    request = phase.requests[-1]
    point = nav.pose.at(request.line)
    if point is None:
        return
    down = nav.faults.touched
    shy = _required(nav, point, down) - set(phase.replies)
    for node in sorted(shy):
        nav.fault("replies", f"line {request.line}: node {node} in range did not answer")


def _required(nav: Navigation, point, down: set[int]) -> set[int]:
    """Live field nodes clearly within r_c of ``point`` (not on the edge of it)."""
    geometry = nav.scenario.geometry
    inner = geometry.rc * (1 - 1e-9)
    return {
        node
        for node in geometry.in_range(point, lambda n: n not in down)
        if math.dist(geometry.positions[node], point) <= inner
    }


def _on_query(nav: Navigation, phase: Phase, event: Event) -> None:
    where = f"line {event.line}: NB_QUERY from {event.sender}"
    if event.sender != phase.b or event.signals["Phase"] != phase.number:
        nav.fault("queries", f"{where}: not phase {phase.number}'s B {phase.b}")
        return
    if not nav.scenario.mode.hardened:
        own = nav.advertised.at(event.sender, event.line)
        if event.signals["Level"] != own:
            nav.fault("queries", f"{where}: level {event.signals['Level']}, advertised {own}")
    else:
        _soft_level(nav, "queries", where, event)
    if not nav.scenario.mode.hardened or phase.round.ids:
        phase.rounds.append(Round())  # B starts over (hardened: it asks again in a round)
    phase.round.queries.append(event)


def _on_nb_reply(nav: Navigation, phase: Phase, event: Event) -> None:
    geometry, signals = nav.scenario.geometry, event.signals
    where = f"line {event.line}: NB_REPLY from {event.sender}"
    if _late_answer(nav, phase, event):
        return
    if not phase.round.queries or signals["Dest"] != phase.b or signals["Phase"] != phase.number:
        nav.fault("queries", f"{where}: to {signals['Dest']}, which did not query")
        return
    if not geometry.neighbours(phase.b, event.sender):
        nav.fault("queries", f"{where}: not a neighbour of B {phase.b}")
    if event.hostile:
        pass  # an attacker's level: what it says is no node's
    elif not nav.scenario.mode.hardened:
        own = nav.advertised.at(event.sender, event.line)
        if signals["Level"] != own:
            nav.fault("queries", f"{where}: level {signals['Level']}, advertised {own}")
    else:
        _soft_level(nav, "queries", where, event)
    phase.round.nb_replies[event.sender] = event


def _soft_level(nav: Navigation, rule: str, where: str, event: Event) -> None:
    """Hardened: a level that soft state may hold unadvertised, but only such a one."""
    problem = None if nav.soft is None else nav.soft.problem(event)
    if problem is not None:
        nav.fault(rule, f"{where}: {problem}")


def _on_actuate(nav: Navigation, phase: Phase, event: Event) -> None:
    dest, frequency = event.signals["Dest"], event.signals["Frequency"]
    where = f"line {event.line}: NB_ACTUATE {event.sender} -> {dest}"
    if _renews_an_earlier_phase(nav, phase, event):
        return
    if event.sender != phase.b or event.signals["Phase"] != phase.number:
        nav.fault("triplet", f"{where}: not from phase {phase.number}'s B {phase.b}")
    elif not nav.scenario.geometry.neighbours(event.sender, dest) or frequency not in (F1, F3):
        nav.fault("triplet", f"{where}: not a neighbour of B, or frequency {frequency}")
    phase.round.actuated.setdefault(dest, set()).add(frequency)
    nav.actuators.switch_on(dest, frequency, event.sender, event.signals["Phase"])


def _renews_an_earlier_phase(nav: Navigation, phase: Phase, event: Event) -> bool:
    """The lease renewal of a member of an earlier phase by that phase's B, which has
    not heard the phase end yet (the member ignores it if it has)."""
    number, member = event.signals["Phase"], event.signals["Dest"]
    if number == phase.number:
        return False
    earlier = next((p for p in reversed(nav.phases[:-1]) if p.number == number), None)
    announced = [] if earlier is None else [r.announced for r in earlier.rounds if r.announced]
    return any(b == event.sender and member in (a, c) for a, b, c in announced)


def _on_ids(nav: Navigation, phase: Phase, event: Event) -> None:
    signals = event.signals
    where = f"line {event.line}: NB_IDS from {event.sender}"
    if event.sender != phase.b or signals["Phase"] != phase.number:
        nav.fault("triplet", f"{where}: not from phase {phase.number}'s B {phase.b}")
        return
    point = nav.pose.at(event.line)
    if point is None or not nav.scenario.geometry.near(event.sender, point):
        nav.fault("triplet", f"{where}: B not within r_c of the UGV")
    a, c = _id(signals["NodeA"]), _id(signals["NodeC"])
    current = phase.round
    if event.hostile:  # forged under B's id: the UGV may take it, B did not send it
        current.ids.append(event)
        return
    own = [e for e in current.ids if not e.hostile]
    if not own and nav.params.get("beacon", "triplet") != "hop":  # B's own actuator on
        nav.actuators.switch_on(event.sender, F2, event.sender, signals["Phase"])
    first = own[0].signals if own else signals
    if (a, c) != (_id(first["NodeA"]), _id(first["NodeC"])):
        nav.fault("triplet", f"{where}: another triplet than the round's first")
    current.ids.append(event)
    beacon = nav.params.get("beacon", "triplet")
    if beacon == "single":
        if a is not None or c is not None or current.actuated or current.queries:
            nav.fault("triplet", f"{where}: a single beacon recruited A or C")
        return
    if beacon == "hop" and a is not None:
        nav.fault("triplet", f"{where}: a hop's B recruited A {a}")
    _check_triplet(nav, current, a, c, where)


def _check_triplet(nav: Navigation, rnd: Round, a: int | None, c: int | None, where: str) -> None:
    expected = {node: {f} for node, f in ((a, F1), (c, F3)) if node is not None}
    if rnd.actuated != expected:
        nav.fault("triplet", f"{where}: NB_ACTUATE {rnd.actuated}, A={a} C={c}")
    b_level = rnd.queries[-1].signals["Level"] if rnd.queries else None
    levels = {node: e.signals["Level"] for node, e in rnd.nb_replies.items()}
    lower = {n: level for n, level in levels.items() if b_level is not None and level < b_level}
    for role, node in (("A", a), ("C", c)):
        if node is not None and node not in levels:
            nav.fault("triplet", f"{where}: {role} {node} did not reply")
    if a is not None and a == c:
        nav.fault("triplet", f"{where}: A and C are both {a}")
    if nav.scenario.mode.hardened:
        return  # B's own level may move unadvertised (soft state) after its query
    if c is not None and c not in lower:
        nav.fault("triplet", f"{where}: C {c} did not reply a level below B's {b_level}")
    if nav.answers_complete:
        _everyone_answered_b(nav, rnd, where)
    if not nav.scenario.mode.timed:
        return
    if lower and (c is None or lower.get(c) != min(lower.values())):
        nav.fault("triplet", f"{where}: C {c} is not a lowest lower neighbour")
    others = {node: level for node, level in levels.items() if node != c}
    if nav.params.get("beacon") == "hop":
        return  # no A: the next hop alone
    if (a is None) != (not others) or (a is not None and others.get(a) != min(others.values())):
        nav.fault("triplet", f"{where}: A {a} is not a lowest other neighbour")


def _everyone_answered_b(nav: Navigation, rnd: Round, where: str) -> None:
    """Lossless channel, the paper's nodes: every neighbour of B with a level answered
    its query (but those a fault ever touched)."""
    query = rnd.queries[-1]
    down = nav.faults.touched
    field_nodes = nav.scenario.field_nodes
    expected = {
        node
        for node in nav.scenario.geometry.adjacency[query.sender]
        if node < field_nodes
        and node not in down
        and nav.advertised.at(node, query.line) is not None
    }
    for node in sorted(expected - set(rnd.nb_replies)):
        nav.fault("queries", f"{where}: neighbour {node} of B did not answer")


def _on_off(nav: Navigation, phase: Phase, event: Event) -> None:
    where = f"line {event.line}: UGV_OFF"
    if event.signals["Phase"] != phase.number:
        nav.fault("ends", f"{where}: phase {event.signals['Phase']} in phase {phase.number}")
    if _silences_b(nav, phase, event):
        phase.silenced.append(event)
        _switch_off_heard(nav, event)
        return
    announced = [r.announced for r in phase.rounds if r.announced is not None]
    if event.record.name != event.name:  # the secured form names B only
        event = _with_announced_triplet(event, announced)
    signals = event.signals
    if (signals["NodeA"], signals["NodeB"], signals["NodeC"]) not in announced:
        nav.fault("ends", f"{where}: not a triplet B announced in the phase ({announced})")
    if phase.offs and phase.offs[0].signals != signals:
        nav.fault("ends", f"{where}: differs from the phase's first UGV_OFF")
    if not phase.offs:
        phase.on_at_minimum = dict(nav.actuators.on)
    phase.offs.append(event)
    _switch_off_heard(nav, event)


def _closes_again(nav: Navigation, phase: Phase | None, event: Event) -> bool:
    """The UGV's ``UGV_OFF`` of an earlier phase: once the mission is over, the last
    ``UGV_OFF`` it sent again, since B never relayed it (the run's last frames: the
    outcome is derived from the frames before them)."""
    return (
        event.name == "UGV_OFF"
        and phase is not None
        and not event.hostile
        and event.signals["Phase"] != phase.number
        and _earlier(nav, event.signals["Phase"]) is not None
    )


def _closing_is_last(nav: Navigation) -> None:
    """An earlier phase's UGV_OFF comes again only once the mission is over: nothing
    the UGV decides follows it."""
    if not nav.closing:
        return
    first, closed = nav.closing[0].line, nav.closing[0].signals["Phase"]
    hostile = {event.line for event in nav.events if event.hostile}

    def decides(r: Record) -> bool:
        if r.name == "MOVE_CMD":
            return True
        again = meaning(r.name) == "UGV_OFF" and r.signals["Phase"] == closed
        return r.sender == UGV_ID and not again

    later = next(
        (r for r in nav.records if r.line > first and r.line not in hostile and decides(r)), None
    )
    if later is not None:
        nav.fault(
            "ends", f"line {first}: an earlier phase's UGV_OFF again, and then line {later.line}"
        )


def _earlier(nav: Navigation, number: int) -> Phase | None:
    """The latest phase but the current one numbered ``number`` that a UGV_OFF ended."""
    ended = (p for p in reversed(nav.phases[:-1]) if p.number == number)
    return next((p for p in ended if p.offs or p.silenced), None)


def _silences_b(nav: Navigation, phase: Phase, event: Event) -> bool:
    """The UGV switching off a B that never reported its triplet, however often asked (it
    may have switched one on and lost its NB_IDS): a recovery naming B alone, before any
    move, once the UGV's wait for NB_IDS after its last UGV_NB_ON is over. A jammed
    triplet's switch-off, which may name B alone too, comes when its NB_IDS arrives,
    within that wait."""
    signals, wait = event.signals, nav.params.get("controller", {}).get("ids_wait_ms")
    return (
        wait is not None
        and signals["Reason"] == RECOVERY
        and (signals["NodeA"], signals["NodeC"]) == (NONE_ID, NONE_ID)
        and signals["NodeB"] == phase.b
        and not phase.moves
        and not phase.offs
        and len(phase.nb_on) >= int(nav.params["controller"].get("retries", 3))
        and event.ms - phase.nb_on[-1].ms >= wait
    )


def _switch_off_heard(nav: Navigation, event: Event) -> None:
    """In the rebuilt field: the nodes a UGV_OFF names, and those their B switched on for
    the phase, go off if they are within range of the UGV."""
    signals = event.signals
    point, geometry = nav.pose.at(event.line), nav.scenario.geometry
    named = {signals["NodeA"], signals["NodeB"], signals["NodeC"]}
    nav.actuators.switch_off(
        node
        for node in nav.actuators.on
        if (node in named or nav.actuators.by[node] == (signals["NodeB"], signals["Phase"]))
        and point is not None
        and geometry.near(node, point)
    )


def _on_nb_off(nav: Navigation, phase: Phase, event: Event) -> None:
    """B relays the UGV's UGV_OFF of its phase (the phase may already be the next one:
    the UGV asks again as soon as it has sent UGV_OFF), or, having lost it, relays the
    end of its phase when it hears the UGV's commands of a later one."""
    number, where = event.signals["Phase"], f"line {event.line}: NB_OFF from {event.sender}"
    ended = next((p for p in reversed(nav.phases) if p.number == number and _over(nav, p)), None)
    if ended is not None and _a_member_tells_b(nav, ended, event):
        return
    if ended is None or ended.b != event.sender:
        nav.fault("ends", f"{where}: not the B of an ended phase {number}")
    elif ended.triplet is not None and ended.triplet[0] is None and ended.triplet[2] is None:
        nav.fault("ends", f"{where}: B switched nobody on in phase {number}")
    elif ended.relayed and not nav.scenario.mode.hardened:
        nav.fault("ends", f"{where}: phase {number}'s off relayed twice")
    if ended is not None:
        ended.relayed.append(event)
    geometry, by = nav.scenario.geometry, (event.sender, number)
    nav.actuators.switch_off(
        node
        for node in nav.actuators.on
        if nav.actuators.by[node] == by and geometry.neighbours(event.sender, node)
    )


def _a_member_tells_b(nav: Navigation, ended: Phase, event: Event) -> bool:
    """A member of the ended phase answers its B's lease renewal with NB_OFF (B missed
    the end); the rebuilt field's B goes off if it hears it."""
    announced = [r.announced for r in ended.rounds if r.announced]
    if not any(event.sender in (a, c) for a, _, c in announced):
        return False
    if nav.scenario.geometry.neighbours(event.sender, ended.b):
        nav.actuators.switch_off([ended.b])
    return True


def _check_end(nav: Navigation, phase: Phase, last: bool) -> None:
    """The reason a phase ended with is one its moves allow: the step limit after that
    many moves; the oscillation guard of the adaptive step after more refinements than
    it makes, never for the paper's step without ADC noise (each move lowers the centre:
    its new reading is the old lowest ring reading); a recovery only where there is one
    (the hardened mode; in the paper's, the switch-off of a mission's jammed or blind end).
    The paper's step trips the guard only where the field changes under it (a fault, an
    attack, a late command): it is checked where the actuators are rebuilt exactly."""
    off = phase.offs[0]
    reason, where = off.signals["Reason"], f"line {off.line}: UGV_OFF"
    controller = nav.params.get("controller", {})
    stepping = nav.params.get("stepping", "fixed")
    noisy = nav.params.get("adc", {}).get("noise_lsb")
    if reason == _STEP_LIMIT and phase.moves != int(controller.get("max_steps_per_phase", 2000)):
        nav.fault("ends", f"{where}: the step limit after {phase.moves} moves")
    if reason == _OSCILLATION:
        refinements = int(controller.get("refinements", 8))
        if stepping == "adaptive" and phase.short_moves < refinements:
            nav.fault("ends", f"{where}: oscillation after {phase.short_moves} refinements")
        if stepping == "fixed" and not noisy and nav.actuators.exact:  # a constant field
            nav.fault("ends", f"{where}: oscillation, which the paper's step never trips")
    if reason == RECOVERY and not (nav.scenario.mode.hardened or last):
        nav.fault("ends", f"{where}: a recovery in the middle of a mission of the paper's mode")


def _check_relay(nav: Navigation, phase: Phase) -> None:
    """The paper's mode on a lossless channel: a B that heard the UGV's UGV_OFF relays it
    once, when it hears it (within the delivery window), if it switched anyone on."""
    off, triplet = phase.offs[0], phase.triplet
    point = nav.pose.at(off.line)
    heard = point is not None and nav.scenario.geometry.near(phase.b, point)
    due = heard and triplet is not None and (triplet[0], triplet[2]) != (None, None)
    where = f"line {off.line}: UGV_OFF of phase {phase.number}"
    if due and len(phase.relayed) != 1:
        nav.fault("ends", f"{where}: B {phase.b} relayed it {len(phase.relayed)} times, not once")
    elif not due and phase.relayed:
        nav.fault("ends", f"{where}: relayed by B {phase.b}, which did not hear it")
    low, high = nav.scenario.mode.delay_ms or (0, math.inf)
    for relay in phase.relayed:
        if not low <= round(relay.ms - off.ms, 3) <= high:
            nav.fault("ends", f"line {relay.line}: NB_OFF {relay.ms - off.ms:.3f} ms after UGV_OFF")


def _with_announced_triplet(event: Event, announced: list[tuple[int, int, int]]) -> Event:
    """A secured UGV_OFF with the A and C that its B announced last in the phase (it
    ends the triplet of B: B and the nodes B switched on)."""
    for a, b, c in reversed(announced):
        if b == event.signals["NodeB"]:
            return replace(event, signals={**event.signals, "NodeA": a, "NodeC": c})
    return event


def _on_move(nav: Navigation, phase: Phase | None, record: Record) -> None:
    signals = record.signals
    where = f"line {record.line}: MOVE_CMD"
    steps = sum(p.moves for p in nav.phases)
    if phase is None or not any(r.ids for r in phase.rounds) or phase.offs:
        nav.fault("moves", f"{where}: outside a phase with a triplet")
    if signals["Seq"] != (steps + 1) % 256:
        nav.fault("moves", f"{where}: Seq {signals['Seq']} after {steps} moves")
    listeners, stepping = int(nav.params.get("listeners", 0)), nav.params.get("stepping", "fixed")
    if stepping == "fixed" and (
        signals["Distance"] != _ONE_STEP or listener_of(signals["Heading"], listeners) is None
    ):
        nav.fault("moves", f"{where}: heading {signals['Heading']}, distance {signals['Distance']}")
    if phase is not None and signals["Distance"] * float(nav.params.get("step", 1.0)) <= (
        _ONE_STEP * float(nav.params.get("rho", 0.0)) + float(nav.params.get("step", 1.0))
    ):
        phase.short_moves += 1  # no longer than rho (to a unit): the adaptive step refining
    if phase is not None:
        phase.moves += 1


_HANDLERS = {
    "LEVEL_REPLY": _on_reply,
    "UGV_NB_ON": _on_nb_on,
    "NB_QUERY": _on_query,
    "NB_REPLY": _on_nb_reply,
    "NB_ACTUATE": _on_actuate,
    "NB_IDS": _on_ids,
    "UGV_OFF": _on_off,
    "NB_OFF": _on_nb_off,
}


def rule_checks(nav: Navigation) -> list[Check]:
    """One check per rule of the rebuilt phases. Where the field obeyed forged commands
    (a run without --auth), a broken rule may be the forgery's doing, not a device's:
    it is a warning that names both, never a pass."""
    checks = [check(text, nav.problems.get(rule, []), "holds") for rule, text in RULES]
    if not nav.obeyed:
        return checks
    forged = Counter(event.name for event in nav.obeyed)
    first = ", ".join(f"{n} {name}" for name, n in sorted(forged.items()))
    cause = f"the field obeyed forged commands ({first}; first at line {nav.obeyed[0].line})"
    return [
        Check(c.name, WARN, f"{cause}, so not checked: {c.detail}") if c.status == FAIL else c
        for c in checks
    ]


def path_follows_moves(nav: Navigation) -> Check:
    """The recorded path is the start plus one step per ``MOVE_CMD``, in its direction."""
    moves = [r for r in nav.records if r.name == "MOVE_CMD"]
    path, step = nav.pose.path, float(nav.params["step"])
    if len(moves) != len(path) - 1:
        return Check(
            "path follows MOVE_CMD", FAIL, f"{len(moves)} moves, {len(path) - 1} path steps"
        )
    bad = []
    for index, (move, here, there) in enumerate(zip(moves, path, path[1:], strict=False)):
        angle = 2 * math.pi * move.signals["Heading"] / _TURN
        length = step * move.signals["Distance"] / _ONE_STEP
        expected = (here[0] + length * math.cos(angle), here[1] + length * math.sin(angle))
        if math.dist(expected, there) > _TOLERANCE * max(1.0, step):
            bad.append(f"step {index + 1} (line {move.line})")
    return check("path follows MOVE_CMD", bad, f"{len(moves)} steps replayed")


def listener_of(heading: int, listeners: int) -> int | None:
    """The listener (1..N) a heading points at exactly, as the paper's step moves, or
    None (the nearest 1/2^16 of a turn to (j - 1) / N)."""
    if listeners < 1:
        return None
    index = round(heading * listeners / _TURN) % listeners
    return index + 1 if round(index * _TURN / listeners) % _TURN == heading else None


def triplets_as_reported(nav: Navigation) -> Check:
    """The scenario's triplets are the phases the trace shows."""
    trace = [p.triplet for p in nav.phases if p.triplet is not None]
    recorded = [(t.get("A"), t.get("B"), t.get("C")) for t in nav.triplets]
    steps = [p.moves for p in nav.phases if p.triplet is not None]
    recorded_steps = [t.get("steps") for t in nav.triplets]
    faults = []
    if trace != recorded:
        pairs = zip(trace, recorded, strict=False)
        first = next((i for i, (x, y) in enumerate(pairs) if x != y), None)
        where = "" if first is None else f"; phase {first}: {trace[first]} vs {recorded[first]}"
        faults.append(f"{len(trace)} phases in the trace, {len(recorded)} in the scenario{where}")
    elif steps != recorded_steps:
        faults.append(f"steps per phase: trace {steps}, scenario {recorded_steps}")
    return check("scenario triplets equal the trace's", faults, f"{len(trace)} phases")


def minima(nav: Navigation) -> list[tuple[Phase, tuple[float, float] | None]]:
    """The local minima: phases the UGV ended at a minimum (not by a recovery)."""
    return [
        (phase, nav.pose.at(phase.offs[0].line))
        for phase in nav.phases
        if phase.offs and phase.offs[0].signals["Reason"] != RECOVERY
    ]


def lemma1(nav: Navigation) -> Check:
    """Lemma 1 at every local minimum (a fact of the run, reported; the count and the
    number of minima must be the run's own)."""
    geometry, violations, checked = nav.scenario.geometry, [], 0
    for phase, point in minima(nav):
        checked += 1
        down = nav.faults.down_at(phase.offs[0].line)
        for role, node in zip("ABC", phase.triplet or (), strict=False):
            if node is None or node in down or role not in _roles(nav):
                continue
            if point is None or not geometry.near(node, point):
                far = math.inf if point is None else math.dist(point, geometry.positions[node])
                violations.append(f"line {phase.offs[0].line}: {role} {node} at {far:.2f} > r_c")
    claimed = nav.summary.get("lemma1_violations")
    claimed_minima = nav.summary.get("lemma1_checked")
    bad_phases = len({v.split(":")[0] for v in violations})
    if (
        claimed is not None
        and claimed != bad_phases
        or (claimed_minima is not None and claimed_minima != checked)
    ):
        return Check(
            "Lemma 1 at every local minimum",
            FAIL,
            f"trace: {bad_phases} of {checked} minima break it; run: {claimed} of "
            f"{claimed_minima}" + (f" ({listing(violations)})" if violations else ""),
        )
    if violations:
        return Check(
            "Lemma 1 at every local minimum",
            WARN,
            f"{bad_phases} of {checked} minima beyond r_c of a member, as reported: "
            + listing(violations),
        )
    return Check("Lemma 1 at every local minimum", PASS, f"{checked} minima")


def metrics(nav: Navigation) -> Check:
    """d, d*, R, steps and phases recomputed from the path and the trace."""
    path = nav.pose.path
    distance = sum(math.dist(p, q) for p, q in zip(path, path[1:], strict=False))
    waypoints = [path[0]] + [point for _, point in minima(nav)]
    if any(point is None for point in waypoints):
        return Check("d, d* and R as reported", FAIL, "a local minimum lies beyond the path")
    shortest = sum(math.dist(p, q) for p, q in zip(waypoints, waypoints[1:], strict=False))
    derived = {
        "distance": distance,
        "shortest": shortest,
        "R": distance / shortest if shortest > 0 else None,
        "steps": sum(1 for r in nav.records if r.name == "MOVE_CMD"),
        "phases": sum(1 for p in nav.phases if p.triplet is not None),
    }
    wrong = []
    for name, value in derived.items():
        reported = nav.summary.get(name)
        if value is None or reported is None:
            if value != reported:
                wrong.append(f"{name}: trace {value}, reported {reported}")
        elif not math.isclose(value, reported, rel_tol=1e-9, abs_tol=1e-9):
            wrong.append(f"{name}: trace {value:.6g}, reported {reported:.6g}")
    ratio = derived["R"]
    detail = f"d {distance:.3f}, d* {shortest:.3f}, R {ratio if ratio is None else round(ratio, 6)}"
    return check("d, d* and R as reported", wrong, detail)


def summary_as_traced(nav: Navigation) -> Check:
    """Every figure of the summary, the minima and the triplets that the trace and the
    geometry determine, recomputed and compared (the rest are settings)."""
    summary, path, geometry = nav.summary, nav.pose.path, nav.scenario.geometry
    # the run counts its own devices' frames, not the attackers' (accounted elsewhere)
    own = Counter(r.name for r in nav.records if r.channel != "sim")
    for attacker in nav.scenario.attackers:
        for by_name in attacker.sent.values():
            own.subtract({name: n for name, n in by_name.items() if name != MALFORMED})
    own = +own
    target = summary.get("target")
    ends = (
        [geometry.positions[target]]
        if target is not None
        else [geometry.positions[t] for t in geometry.targets]
    )
    derived = {
        "hijacked": summary.get("outcome") == "hijacked",
        "start": list(path[0]),
        "end": list(path[-1]),
        "straight": min(math.dist(path[0], point) for point in ends),
        "frames": sum(own.values()),
        "frames_by_type": dict(sorted(own.items())),
        "levels_match_bfs": nav.scenario.document.get("levels", {}).get("levels_match_bfs"),
        "never_applied": [str(NodeFault(**fault)) for fault in nav.scenario.faults_pending],
    }
    wrong = [
        f"{key}: trace {value}, reported {summary.get(key)}"
        for key, value in derived.items()
        if not _same(value, summary.get(key))
    ]
    claims = nav.scenario.navigation.get("minima") or []
    minima_rows = [
        _minimum_row(nav, index, phase, point, claims[n] if n < len(claims) else None)
        for n, (index, phase, point) in enumerate(_indexed_minima(nav))
    ]
    differ = [
        f"phase {row['phase']}: {key}"
        for row, claim in zip(minima_rows, claims, strict=False)
        for key in row.keys() | claim.keys()
        if not _same(row.get(key), claim.get(key))
    ]
    if len(minima_rows) != len(claims) or differ:
        wrong.append(f"minima: not the trace's ({listing(differ) or 'their number'})")
    counts = {
        "lemma1_field_checked": sum(bool(row["fully_on"]) for row in minima_rows),
        "lemma1_field_violations": sum(row["field_lemma1"] is False for row in minima_rows),
        "phases_not_fully_on": sum(row["fully_on"] is False for row in minima_rows),
    }
    if nav.actuators.exact:  # the actuators rebuilt from the trace: what the plant saw
        counts |= {
            "frequency_conflicts": nav.actuators.conflicts,
            "actuators_on_at_end": len(nav.actuators.on),
        }
    wrong += [
        f"{key}: trace {value}, reported {summary.get(key)}"
        for key, value in counts.items()
        if not _same(value, summary.get(key))
    ]
    rows = [_triplet_row(nav, index, phase) for index, phase in enumerate(nav.phases)]
    rows = [row for row in rows if row is not None]
    fields = ("phase", "A", "B", "C", "b_level", "steps")
    if [{k: r[k] for k in fields} for r in rows] != [
        {k: t.get(k) for k in fields} for t in nav.triplets
    ]:
        wrong.append("triplets: phase numbers, B's level or steps not the trace's")
    ends_ok = [
        _end_ok(row["end"], t.get("end")) for row, t in zip(rows, nav.triplets, strict=False)
    ]
    if not all(ends_ok):
        wrong.append("triplets: how a phase ended is not the trace's")
    return check("summary as the trace gives it", wrong, f"{len(derived) + 2} figures and lists")


def _same(one, other) -> bool:
    """Equal, numbers within rounding."""
    if isinstance(one, float) or isinstance(other, float):
        return (
            isinstance(one, int | float)
            and isinstance(other, int | float)
            and not isinstance(one, bool)
            and math.isclose(one, other, rel_tol=1e-9, abs_tol=1e-9)
        )
    if isinstance(one, dict) and isinstance(other, dict):
        return one.keys() == other.keys() and all(_same(one[k], other[k]) for k in one)
    if isinstance(one, list | tuple) and isinstance(other, list | tuple):
        return len(one) == len(other) and all(_same(a, b) for a, b in zip(one, other, strict=True))
    return one == other and type(one) is type(other)


def _indexed_minima(nav: Navigation):
    for index, phase in enumerate(nav.phases):
        if phase.offs and phase.offs[0].signals["Reason"] != RECOVERY:
            yield index, phase, nav.pose.at(phase.offs[0].line)


def _minimum_row(nav: Navigation, index: int, phase: Phase, point, claimed: dict | None) -> dict:
    """A minimum as the run reports it."""
    geometry = nav.scenario.geometry
    a, b, c = phase.triplet
    distances = {
        role: math.dist(geometry.positions[node], point)
        for role, node in (("A", a), ("B", b), ("C", c))
        if node is not None
    }
    row = {
        "phase": index,
        "step": nav.pose.moves_at(phase.offs[0].line),
        "x": point[0],
        "y": point[1],
        "reason": _REASON_NAMES[phase.offs[0].signals["Reason"]],
        "distances": distances,
        "lemma1": all(
            d <= geometry.rc * (1 + 1e-9) for r, d in distances.items() if r in _roles(nav)
        ),
    }
    return row | _field_row(nav, phase, point, claimed)


def unknown_modes(params: dict) -> str | None:
    """What in the scenario's beacon mode and stepping the verifier has no rules for."""
    beacon, stepping = params.get("beacon", "triplet"), params.get("stepping", "fixed")
    if beacon not in _BEACON:
        return f"beacon {beacon!r:.40} is none of {', '.join(_BEACON)}"
    if stepping not in STEPPINGS:
        return f"stepping {stepping!r:.40} is none of {', '.join(STEPPINGS)}"
    return None


def _roles(nav: Navigation) -> str:
    """The roles that actuate in the scenario's beacon mode: Lemma 1's members."""
    return {"triplet": "ABC", "single": "B", "hop": "C"}[nav.params.get("beacon", "triplet")]


def members_of(nav: Navigation, phase: Phase) -> dict[int, int]:
    """node -> frequency of the actuators the phase's beacon mode switches on."""
    a, b, c = phase.triplet
    roles = {"triplet": ((a, F1), (b, F2), (c, F3)), "single": ((b, F2),), "hop": ((c, F3),)}
    chosen = roles[nav.params.get("beacon", "triplet")]
    return {node: frequency for node, frequency in chosen if node is not None}


def _field_row(nav: Navigation, phase: Phase, point, claimed: dict | None) -> dict:
    """Lemma 1 at the continuous minimum of the actuators on when the UGV stopped: which
    were on is rebuilt from the trace where it can be (``ActuatorField.exact``), else
    the run's claim is taken; the minimum is found here by a shrinking grid search."""
    members = members_of(nav, phase)
    if nav.actuators.exact:
        ours = {n: f for n, f in (phase.on_at_minimum or {}).items() if f in (F1, F2, F3)}
        fully_on = ours == members
    else:
        fully_on = bool((claimed or {}).get("fully_on"))
    if not fully_on:
        return {"fully_on": False, "field_minimum": None, "field_lemma1": None}
    geometry = nav.scenario.geometry
    sources = np.array([geometry.positions[node] for node in sorted(members)], dtype=float)
    m = float(nav.params.get("m", 2.0))
    minimum = _grid_minimum(sources, m)
    claim = (claimed or {}).get("field_minimum")
    if _is_point(claim) and _potential(sources, claim, m) <= _potential(sources, minimum, m) * (
        1 + 1e-9
    ):
        minimum = np.array(claim, dtype=float)  # as low: another point of a flat minimum
    reach = [math.dist(source, minimum) for source in sources]
    return {
        "fully_on": True,
        "field_minimum": [float(minimum[0]), float(minimum[1])],
        "field_lemma1": all(d <= geometry.rc * (1 + 1e-9) for d in reach),
        "stop_to_minimum": math.dist(point, minimum),
    }


def _is_point(value) -> bool:
    return (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, int | float) and math.isfinite(v) for v in value)
    )


def _potential(sources: np.ndarray, point, m: float) -> float:
    return float((np.linalg.norm(sources - np.asarray(point, dtype=float), axis=1) ** m).sum())


def _grid_minimum(sources: np.ndarray, m: float) -> np.ndarray:
    """Where sum_i d_i^m is least: a 21 x 21 grid over the sources' box, re-centred on its
    best point and shrunk by 5 until finer than 1e-9 of the box (the potential is convex,
    so the best grid point stays next to the minimum)."""
    centre = sources.mean(axis=0)
    half = max(float(np.ptp(sources, axis=0).max()), 1.0)
    offsets = np.linspace(-1.0, 1.0, 21)
    while half > 1e-10 * max(1.0, float(np.abs(centre).max())):
        xs, ys = np.meshgrid(centre[0] + half * offsets, centre[1] + half * offsets)
        grid = np.column_stack((xs.ravel(), ys.ravel()))
        potential = (np.linalg.norm(grid[:, None] - sources[None], axis=2) ** m).sum(axis=1)
        centre, half = grid[np.argmin(potential)], half / 5
    return centre


def _triplet_row(nav: Navigation, index: int, phase: Phase) -> dict | None:
    """A phase as the run's triplets list reports it (None: no triplet formed)."""
    if phase.triplet is None:
        return None
    a, b, c = phase.triplet
    reply = phase.replies.get(b)
    end = ""
    if phase.offs:
        reason = phase.offs[0].signals["Reason"]
        end = "recovery" if reason == RECOVERY else _REASON_NAMES[reason]
    return {
        "phase": index,
        "A": a,
        "B": b,
        "C": c,
        "b_level": None if reply is None else reply.signals["Level"],
        "steps": phase.moves,
        "end": end,
    }


def _end_ok(traced: str, reported: str | None) -> bool:
    """A recovery's kind (jammed, lost, silent) is not on the wire: only that it was."""
    if traced == "recovery":
        return reported == "" or str(reported).startswith("recovery:")
    return traced == reported


_REASON_NAMES = {code: name.lower() for name, code in choices("UGV_OFF", "Reason").items()}
