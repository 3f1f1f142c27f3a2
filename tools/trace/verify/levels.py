"""Algorithm 1 from the trace: every level a node advertised is explained by what it
could hear, and the levels the run claims are the ones its frames carried."""

from __future__ import annotations

import math
from collections import defaultdict

from wsan_nav.dbc import UNASSIGNED_LEVEL
from wsan_nav.tools.trace.verify.checks import FAIL, PASS, SKIP, WARN, Check, check, listing
from wsan_nav.tools.trace.verify.events import Event
from wsan_nav.tools.trace.verify.model import Scenario
from wsan_nav.tools.trace.verify.timeline import Advertised, Faults

_TOLERANCE_MS = 0.5


def delivery_window(scenario: Scenario) -> tuple[float, float] | None:
    """(soonest, latest) ms between a frame and the answers it causes, when the run's
    clock is the scheduler's and no bit-timed bus held frames back (else None: no bound)."""
    delay = scenario.mode.delay_ms
    if delay is None or not scenario.mode.bounded:
        return None
    return delay[0] - _TOLERANCE_MS, delay[1] + scenario.mode.late_ms + _TOLERANCE_MS


def justified(events: list[Event], scenario: Scenario) -> Check:
    """Each level a node advertised came after a neighbour's advertised level one lower
    (heard within the delivery window where it is known); level 0 only from a target."""
    geometry = scenario.geometry
    window = delivery_window(scenario) if not scenario.mode.hardened else None
    heard: dict[tuple[int, int], list[float]] = defaultdict(list)  # (level, sender) -> ms
    faults = []
    for event in events:
        if event.name != "LEVEL" or not event.accepted:
            continue
        sender, level = event.sender, event.signals["Level"]
        if not event.hostile and sender < scenario.field_nodes:
            if level == 0:
                ok = sender in geometry.targets
            else:
                ok = any(
                    _heard_in(heard.get((level - 1, other), ()), event.ms, window)
                    for other in geometry.adjacency[sender]
                )
            if not ok:
                faults.append(f"line {event.line}: node {sender} advertised {level}")
        heard[(level, sender)].append(event.ms)
    bound = "" if window is None else f", within {window[1]:.0f} ms"
    return check(
        "level frames explained",
        faults,
        f"every LEVEL l followed a neighbour's LEVEL l-1{bound} (or came from a target)",
    )


def _heard_in(times, now: float, window: tuple[float, float] | None) -> bool:
    if window is None:
        return bool(times)
    return any(window[0] <= now - ms <= window[1] for ms in reversed(times))


def falling(advertised: Advertised, scenario: Scenario, faults: Faults) -> Check:
    """The paper's nodes advertise only when their level falls (per firmware image)."""
    if scenario.mode.hardened:
        return Check("levels only fall", SKIP, "not the rule in hardened mode (soft state)")
    bad = []
    for node in range(scenario.field_nodes):
        reboots = faults.images_of(node)
        previous = None
        for line, level in advertised.sequence(node):
            if reboots and reboots[0] < line:
                reboots.pop(0)
                previous = None
            if previous is not None and level >= previous:
                bad.append(f"line {line}: node {node} {previous} -> {level}")
            previous = level
    return check("levels only fall", bad, "each node's advertised levels strictly decrease")


def responsive(events: list[Event], advertised: Advertised, scenario: Scenario, faults: Faults):
    """On a perfect channel every neighbour hears each level within the delivery
    window: by then it must have advertised at most that level + 1."""
    window = delivery_window(scenario)
    if window is None:
        return Check("levels heard in time", SKIP, scenario.mode.unbounded_because)
    if not scenario.mode.timed:
        return Check("levels heard in time", SKIP, "frames may be lost in this mode")
    if scenario.mode.hardened:
        return Check("levels heard in time", SKIP, "soft state rate-limits advertisements")
    geometry, bad = scenario.geometry, []
    for event in events:
        if event.name != "LEVEL" or not event.accepted:
            continue
        due, level = event.ms + window[1], event.signals["Level"] + 1
        for node in geometry.adjacency[event.sender]:
            if node >= scenario.field_nodes or node in geometry.targets or node in faults.touched:
                continue
            had = advertised.by_time(node, due)
            if had is None or had > level:
                bad.append(f"line {event.line}: node {node} still at {had} by {due:.0f} ms")
    return check(
        "levels heard in time",
        bad,
        f"every neighbour took up each level within {window[1]:.0f} ms",
    )


def stage_levels(
    advertised: Advertised,
    scenario: Scenario,
    stage_line: float,
    down: set[int],
    stage_ms: float = math.inf,
) -> tuple[list[int | None], Check]:
    """The levels the trace shows at the end of Algorithm 1 (before the UGV's first
    request), and whether they are those the scenario gives each node (a node down by
    then is not asked: it may have died before it could advertise its last change; on a
    bit-timed bus its last change may still have been waiting for the bus at ``stage_ms``:
    a later advertisement whose busy stretch began by then)."""
    derived = [advertised.at(node, stage_line) for node in range(scenario.field_nodes)]
    bad = []
    for node, row in enumerate(scenario.nodes):
        if node in down:
            continue
        claimed = row["level"]
        # soft state: a node may lose its level without saying so
        if claimed is None and scenario.mode.hardened:
            continue
        if derived[node] != claimed and scenario.mode.bitrate is not None:
            if claimed in advertised.waiting_at(node, stage_line, stage_ms):
                derived[node] = claimed  # sent by then, still waiting for the bus
        if derived[node] != claimed:
            bad.append(f"node {node}: scenario {claimed}, trace {derived[node]}")
    return derived, check(
        "levels as the scenario says", bad, "each node's level at the end of Algorithm 1"
    )


def last_advertised(advertised: Advertised, scenario: Scenario) -> Check:
    """The last level each node advertised is the one the scenario records."""
    rows = scenario.nodes
    bad = [
        f"node {row['id']}: scenario {row['advertised']}, trace {advertised.last(row['id'])}"
        for row in rows
        if advertised.last(row["id"]) != row["advertised"]
    ]
    return check("last advertised levels", bad, f"{len(rows)} nodes")


def against_bfs(
    levels: list[int | None], scenario: Scenario, down: set[int], finished: bool
) -> Check:
    """The levels against BFS on the surviving graph (from the positions), as the run claims;
    a mismatch fails where the protocol promises BFS in this mode, else it is reported."""
    geometry = scenario.geometry
    field = range(scenario.field_nodes)
    attackers = set(range(scenario.field_nodes, geometry.devices))
    reference = geometry.bfs(geometry.targets, gone=set(down) | attackers)
    wrong = [n for n in field if n not in down and levels[n] != reference.get(n)]
    claim = scenario.document.get("levels", {})
    inconsistent = []
    if "mismatches" in claim and claim["mismatches"] != len(wrong):
        inconsistent.append(
            f"{len(wrong)} nodes differ from BFS, the run says {claim['mismatches']}"
        )
    if "levels_match_bfs" in claim and claim["levels_match_bfs"] != (finished and not wrong):
        inconsistent.append(f"the run says levels_match_bfs {claim['levels_match_bfs']}")
    shown = [f"node {n}: {levels[n]}, BFS {reference.get(n)}" for n in wrong]
    if inconsistent:
        return Check("levels equal BFS", FAIL, listing(inconsistent + shown))
    if not wrong:
        return Check("levels equal BFS", PASS, f"{len(field) - len(down)} nodes checked")
    why = no_promise(scenario, finished)
    if why is None:
        return Check("levels equal BFS", FAIL, "promised in this mode: " + listing(shown))
    detail = f"{len(wrong)} differ, as reported ({why}): {listing(shown)}"
    return Check("levels equal BFS", WARN, detail)


def no_promise(scenario: Scenario, finished: bool) -> str | None:
    """Why this mode does not promise levels equal to BFS (None: it does)."""
    mode = scenario.mode
    if not finished:
        return "the run ended before the levels settled"
    kinds = {attacker.kind for attacker in scenario.attackers}
    forged = kinds & {"sinkhole", "spoof"}
    if forged and not mode.auth:
        return f"{', '.join(sorted(forged))} without authentication"
    if "replay" in kinds and mode.node_faults and not mode.auth:
        return "a replayed dead node"
    if not mode.hardened and mode.lossy:
        return "the paper's protocol on a lossy channel"
    if mode.stale:
        return "authenticated frames delivered later than SecOC accepts are dropped as stale"
    if not mode.hardened and mode.node_faults:
        return "the paper's protocol with failed nodes"
    if mode.hardened and mode.bitrate is not None:
        return "soft state on a bit-timed bus: a refresh may wait past its expiry"
    if mode.auth and mode.bitrate is not None:
        return "a bit-timed bus: an authenticated frame that waited too long is stale, dropped"
    return None


def targets_at_zero(advertised: Advertised, scenario: Scenario, faults: Faults) -> Check:
    """A target advertises level 0 (at power-on), and never another level; a node the
    scenario calls a target without that is not one."""
    bad = []
    for target in sorted(scenario.geometry.targets):
        levels = [level for _, level in advertised.sequence(target)]
        if any(level != 0 for level in levels):
            bad.append(f"target {target} advertised {sorted(set(levels) - {0})}")
        elif not levels and target not in faults.touched:
            bad.append(f"target {target} never advertised level 0")
    return check("targets at level 0", bad, f"{len(scenario.geometry.targets)} targets")


def summary_as_traced(
    advertised: Advertised, scenario: Scenario, stage_line: float, faults: Faults
) -> Check:
    """The levels summary and each node's counts, as the trace and geometry give them."""
    geometry, claim = scenario.geometry, scenario.document.get("levels", {})
    field = range(scenario.field_nodes)
    levels = [row["level"] for row in scenario.nodes]
    reached = geometry.bfs(geometry.targets, gone=set(range(len(field), geometry.devices)))
    derived = {
        "nodes": len(field),
        "targets": sorted(geometry.targets),
        "max_level": max((level for level in levels if level is not None), default=None),
        "unreachable": len(field) - len(reached),
    }
    if not scenario.mode.hardened:  # soft state keeps advertising as the UGV starts
        derived["broadcasts"] = sum(
            1 for node in field for line, _ in advertised.sequence(node) if line < stage_line
        )
    wrong = [
        f"{key}: trace {value}, reported {claim.get(key)}"
        for key, value in derived.items()
        if key in claim and claim[key] != value
    ]
    for row in scenario.nodes:
        node, sent = row["id"], row["sent"]
        if row["broadcasts"] != sent.get("LEVEL", 0) + sent.get("LEVEL_AUTH", 0):
            wrong.append(f"node {node}: {row['broadcasts']} broadcasts, {sent} sent")
        if not (scenario.mode.hardened or node in faults.touched):
            if row["final_level"] != advertised.last(node):
                wrong.append(f"node {node}: final level {row['final_level']}, trace says otherwise")
    return check("levels summary as the trace gives it", wrong, "counts, targets, levels")


class SoftLevels:
    """What a hardened node's level can be when it speaks (``LEVEL``, ``LEVEL_REPLY``,
    ``NB_QUERY``, ``NB_REPLY``): soft state makes it one more than the lowest level it
    holds from a neighbour's ``LEVEL`` (0 for a target), unadvertised in between, and
    "none" (``UNASSIGNED_LEVEL``, said only to the UGV) when it holds none or counts past
    the cap. So a level l needs a neighbour's l - 1 heard before (any mode); and where
    every frame is heard within the delivery window and nothing made a node forget
    (lossless, bounded, no fault, attack or re-flood), it is no more than one above what
    each neighbour had surely been heard to say by then."""

    def __init__(self, events: list[Event], scenario: Scenario, faults: Faults) -> None:
        self.scenario = scenario
        self._said: dict[int, list[tuple[int, float, int]]] = defaultdict(list)  # any sender
        self._own: dict[int, list[tuple[float, int]]] = defaultdict(list)  # the node's own
        claimed = {event.sender for event in events if event.hostile}
        for event in events:
            if event.name == "LEVEL" and event.accepted:
                level = event.signals["Level"]
                self._said[event.sender].append((event.line, event.ms, level))
                if not event.hostile:
                    self._own[event.sender].append((event.ms, level))
        mode = scenario.mode
        forgetting = any(event.name == "REFLOOD" for event in events)
        self._bounded = mode.timed and not forgetting and not scenario.attackers
        self._unsure = faults.touched | claimed  # whose neighbours' tables may differ
        window = delivery_window(scenario)
        self._window = window if window is not None else (0.0, math.inf)

    def problem(self, event: Event) -> str | None:
        """Why ``event``'s level is none its sender could have had (None: it could)."""
        node, level = event.sender, event.signals["Level"]
        geometry = self.scenario.geometry
        if node in geometry.targets:
            return None if level == 0 else f"target {node} at level {level}"
        if level == UNASSIGNED_LEVEL:
            return None if event.name == "LEVEL_REPLY" else f"no level in {event.name}"
        below = [
            other
            for other in geometry.adjacency[node]
            if any(line < event.line and said == level - 1 for line, _, said in self._said[other])
        ]
        if level == 0 or not below:
            return f"level {level}, but no neighbour of {node} had said {level - 1}"
        if self._bounded and node not in self._unsure:
            return self._above_a_neighbour(node, level, event.ms)
        return None

    def _above_a_neighbour(self, node: int, level: int, ms: float) -> str | None:
        soonest, latest = self._window
        for other in sorted(self.scenario.geometry.adjacency[node]):
            if other >= self.scenario.field_nodes or other in self._unsure:
                continue
            said = self._own.get(other, [])
            heard = [lv for when, lv in said if when < ms - latest]
            if not heard:
                continue  # maybe not heard yet: no bound
            # the last it heard: one sent in the window, or (reordered, duplicated) one
            # sent up to a window before the last it surely heard
            maybe = [lv for when, lv in said if ms - 2 * latest <= when <= ms - soonest]
            if level - 1 > max([heard[-1], *maybe]):
                return f"level {level}, but its neighbour {other} was at {heard[-1]}"
        return None


def soft_state(events: list[Event], soft: SoftLevels, scenario: Scenario) -> Check:
    """Hardened: each node's advertised level is one its soft state could hold."""
    if not scenario.mode.hardened:
        return Check("levels as soft state holds them", SKIP, "the paper's levels only fall")
    bad = [
        f"line {event.line}: LEVEL from {event.sender}: {problem}"
        for event in events
        if event.name == "LEVEL" and event.accepted and not event.hostile
        for problem in [soft.problem(event)]
        if problem is not None
    ]
    return check("levels as soft state holds them", bad, "each LEVEL one more than a neighbour's")
