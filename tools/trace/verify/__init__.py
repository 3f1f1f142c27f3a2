"""Check a run from its trace and scenario alone, independently of the live run.

Every check recomputes from the trace's frames and the scenario's geometry: levels by
breadth-first search on the unit-disk graph of the positions, ranges by distance, the
UGV's pose from the recorded path replayed against the ``MOVE_CMD`` frames, the
outcome from the UGV's own frames. A check ``FAIL``s when the trace and the scenario
disagree (a tampered, cut or mixed-up file) or the protocol broke a promise it makes in
the run's mode; it ``WARN``s for true facts the run itself reported (a Lemma 1
violation; levels a lossy channel left unlike BFS); it ``SKIP``s what means nothing in
the run's mode (the delivery window on the wall clock), saying why.
"""

from __future__ import annotations

import math

from wsan_nav.bus.trace import TraceProblem
from wsan_nav.dbc import UGV_ID
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.trace.records import Record
from wsan_nav.tools.trace.verify import (
    adc,
    claims,
    faults,
    integrity,
    levels,
    navigation,
    outcome,
    steering,
)
from wsan_nav.tools.trace.verify.checks import FAIL, PASS, SKIP, UNCHECKED, WARN, Check
from wsan_nav.tools.trace.verify.events import Event, events
from wsan_nav.tools.trace.verify.model import Scenario, ScenarioError, load_scenario
from wsan_nav.tools.trace.verify.timeline import Advertised, Faults, fault_events

__all__ = ["FAIL", "PASS", "SKIP", "UNCHECKED", "WARN", "Check", "ScenarioError", "verify"]


def verify(records: list[Record], problems: list[TraceProblem], document: object) -> list[Check]:
    """Every check, in a fixed order."""
    try:
        scenario = load_scenario(document)
    except ScenarioError as error:
        return [Check("scenario", FAIL, str(error))]
    try:
        checks = _checks(records, problems, scenario)
        return [*checks, claims.accounted_for(scenario, checks)]
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as error:
        detail = f"incomplete or inconsistent scenario ({type(error).__name__}: {error})"
        return [Check("scenario", FAIL, detail)]


def _checks(records: list[Record], problems: list[TraceProblem], scenario: Scenario):
    network = events(records, scenario)
    node_faults = Faults(fault_events(records))
    advertised = Advertised(network, node_faults)
    soft = levels.SoftLevels(network, scenario, node_faults)
    checks = [
        integrity.readable(records, problems, scenario),
        integrity.canonical(records, Codec()),
        integrity.channels(records),
        integrity.time_order(records, scenario),
        integrity.on_the_wire(records, scenario),
        integrity.accounted(records, scenario),
        integrity.of_the_mode(network, advertised, scenario, node_faults),
        faults.recorded(node_faults, scenario),
        faults.silent_when_down(network, node_faults, scenario),
    ]
    checks += _levels(network, advertised, node_faults, scenario)
    checks.append(levels.soft_state(network, soft, scenario))
    if scenario.navigation is not None:
        checks += _navigation(records, network, advertised, node_faults, scenario, soft)
    elif any(event.sender == UGV_ID for event in network):
        checks.append(Check("navigation", FAIL, "UGV frames in the trace, none in the scenario"))
    return checks + claims.scenario_claims(records, network, scenario)


def _levels(network: list[Event], advertised: Advertised, node_faults: Faults, scenario):
    request = next((e for e in network if e.name == "UGV_REQUEST"), None)
    stage = math.inf if request is None else request.line
    down = node_faults.down_at(stage)
    stage_ms = math.inf if request is None else request.ms
    _, as_claimed = levels.stage_levels(advertised, scenario, stage, down, stage_ms)
    claimed = [row["level"] for row in scenario.nodes]
    finished = bool(scenario.document.get("levels", {}).get("finished", True))
    return [
        levels.targets_at_zero(advertised, scenario, node_faults),
        levels.justified(network, scenario),
        levels.falling(advertised, scenario, node_faults),
        levels.responsive(network, advertised, scenario, node_faults),
        as_claimed,
        levels.last_advertised(advertised, scenario),
        levels.against_bfs(claimed, scenario, down, finished),
        levels.summary_as_traced(advertised, scenario, stage, node_faults),
    ]


#: Algorithm 2 frames that neither answer within a window nor are answered: B's relay of
#: UGV_OFF names its phase, and its rebuild finds that phase by number however late it is
_OUTSIDE_WINDOWS = frozenset({"NB_OFF"})


def _waited_too_long(network: list[Event], scenario: Scenario) -> str | None:
    """Why Algorithm 2 cannot be rebuilt phase by phase: on a bit-timed bus, a frame of
    it may have waited so long that, delivered late on top, it missed the window its
    receiver waits for answers (B's query window, as long as the UGV's reply window; the
    delivery window where the scenario does not give it). None: every one came in time,
    or the bus is not bit-timed."""
    window = scenario.mode.delay_ms
    if scenario.mode.bitrate is None or window is None:
        return None
    stage = next((i for i, e in enumerate(network) if e.name == "UGV_REQUEST"), len(network))
    waits = [e.ms - e.earliest_ms for e in network[stage:] if e.name not in _OUTSIDE_WINDOWS]
    late = window[1] + scenario.mode.late_ms
    answers = scenario.mode.answer_window_ms
    worst, bound = max(waits, default=0.0), late if answers is None else answers - late
    if worst <= bound:
        return None
    return (
        f"on a bit-timed bus a frame may have waited {worst:.0f} ms for it, beyond the "
        f"{bound} ms the protocol's waits allow: a late answer's phase is not in the trace"
    )


def _navigation(records, network, advertised, node_faults, scenario, soft) -> list[Check]:
    section = scenario.navigation
    path = [tuple(map(float, point)) for point in section["path"]]
    nav = navigation.Navigation(
        scenario=scenario,
        records=records,
        events=network,
        advertised=advertised,
        faults=node_faults,
        pose=navigation.Pose(records, path),
        params=section["params"],
        summary=section["summary"],
        triplets=section["triplets"],
        soft=soft,
    )
    unknown = navigation.unknown_modes(nav.params)
    if unknown:  # nothing can be replayed by rules the verifier does not know
        return [Check("navigation modes known", FAIL, unknown)]
    nav.late = _waited_too_long(network, scenario)
    navigation.rebuild(nav)
    checks = [
        navigation.path_follows_moves(nav),
        *navigation.rule_checks(nav),
        navigation.triplets_as_reported(nav),
        steering.steering(nav),
        *adc.checks(nav),
        navigation.lemma1(nav),
        navigation.metrics(nav),
        navigation.summary_as_traced(nav),
        outcome.outcome(nav),
        *claims.navigation_claims(nav),
    ]
    if nav.late is not None:  # which phase a late answer is of is not in the trace
        checks.append(_unchecked_for_lateness(nav))
    return checks


def _unchecked_for_lateness(nav: navigation.Navigation) -> Check:
    """What the phase-by-phase rebuild could not check when answers may have been late."""
    unplaced = f"; {len(nav.unplaced)} answers of phases already over not placed" * bool(
        nav.unplaced
    )
    return Check(
        "Algorithm 2, phase by phase",
        UNCHECKED,
        f"{nav.late}: not checked that every node in range answered the UGV and every "
        f"neighbour answered B in time{unplaced}; every other rule checked",
    )
