"""Every claim a scenario makes, and what verify does with it.

``CLAIMS`` gives each key the scenario writers put in a file (``tools/scenario.py``,
``tools/hil/mission.py``) its decision: **checked**, by the checks named (which must
have given a verdict for it to count), or **not checkable**, and why (what no trace of
any mode holds: the machine's record, receptions, settings). A key may be checked in
some modes and not in this one: it is then *unchecked* here, and the run is not
verified in full. ``accounted_for`` walks the document against the table after every
other check has run: a key the table does not know is a claim nobody checked, so it
is unchecked too (a claim added to a writer without a decision shows up at once).

The checks here compare the claims no other check compares: the UGV's id and its
per-UGV row, the copies a scenario keeps of its own settings, and the figures the
trace gives (Algorithm 1 and 2 frames per node, the mission's time, the bus's frames,
the ADC readings of zero and full scale).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from wsan_nav.dbc import UGV_ID
from wsan_nav.dbc.protocol import choices, meaning
from wsan_nav.tools.trace.busload import frame_bits
from wsan_nav.tools.trace.records import Record
from wsan_nav.tools.trace.verify.adc import READINGS, frames_per_set
from wsan_nav.tools.trace.verify.checks import FAIL, PASS, UNCHECKED, WARN, Check, check, listing
from wsan_nav.tools.trace.verify.events import Event
from wsan_nav.tools.trace.verify.model import Scenario
from wsan_nav.tools.trace.verify.navigation import Navigation

_MINIMUM = choices("UGV_OFF", "Reason")["MINIMUM"]


@dataclass(frozen=True)
class Checked:
    """Compared with the trace by every check of ``by`` (none: by reading the file,
    which refuses a scenario that makes it false)."""

    by: tuple[str, ...] = ()


@dataclass(frozen=True)
class Unchecked:
    """A claim checked in other modes, which this run's trace cannot check."""

    why: str


@dataclass(frozen=True)
class NotCheckable:
    """What no trace of any mode holds, and why."""

    why: str


Decision = Checked | Unchecked | NotCheckable

MACHINE = "the machine's record (wall times, versions, the command line), no fact of the frames"
RECEPTIONS = (
    "receptions: a trace holds each frame once, as it was on the bus, not who heard, lost "
    "or dropped it"
)
SETTING = "a setting the run was made with: no frame carries it"
GEOMETRY = (
    "the geometry every check works from: a change that alters who hears whom fails them, "
    "a smaller one leaves no mark in a trace"
)
BOUND = (
    "a bound the checks work from: one looser than the run had loosens them, one tighter fails them"
)
PHYSICS = "the physics of the readings, which verify takes from the trace's ADC frames"
JUDGED = "when the run judged Algorithm 1 over: the trace shows its frames, not the judgement"
PLANNED = "faults planned for after the run ended: nothing of them is in the trace"
UNTIL_ALG1 = (
    "as they were when the run judged Algorithm 1 over; the same ones at the end of the "
    "run are checked ('frames accounted for', 'faults as recorded')"
)
QUEUES = (
    "the emulated bus's load and queue waits, as it measured them: a bit-timed trace "
    "stamps when a frame left the bus, not when it was queued"
)

UGV = "UGV as the scenario says"
SETTINGS = "settings as the scenario repeats them"
ALGORITHM_1 = "Algorithm 1 figures as the trace gives them"
ALGORITHM_2 = "Algorithm 2 frames per node as the trace gives them"
MISSION = "mission time as the trace gives it"
BUS = "bus frames as the trace gives them"
ACTUATORS = "actuators as the trace gives them"
ACCOUNTED = "scenario claims accounted for"
_LEVELS = "levels summary as the trace gives it"
_SUMMARY = "summary as the trace gives it"
_METRICS = "d, d* and R as reported"
_FRAMES = "frames accounted for"
_STEERED = "steered by the listeners"


def _hardened(reason: str, checked: Checked) -> Callable[[Scenario, tuple], Decision]:
    """Checked, unless the run was hardened (soft state)."""
    return lambda scenario, _: Unchecked(reason) if scenario.mode.hardened else checked


def _final_level(scenario: Scenario, path: tuple) -> Decision:
    """A node's level at the end is the last it sent, but under soft state or for a
    node that failed (as 'levels summary as the trace gives it' knows)."""
    failed = {int(fault["node"]) for fault in scenario.faults_applied}
    if scenario.mode.hardened:
        return Unchecked("under soft state a node's level at the end need not be one it sent")
    if scenario.document["nodes"][int(path[1])]["id"] in failed:
        return Unchecked("a failed node's level at the end need not be one it sent")
    return Checked((_LEVELS,))


def _adaptive_only(scenario: Scenario, _) -> Decision:
    """The listeners' ring and the adaptive step's tolerance: only the adaptive step's
    moves depend on them (the paper's step goes toward a listener, whatever the ring)."""
    if (scenario.navigation or {}).get("params", {}).get("stepping") == "adaptive":
        return Checked((_STEERED,))
    return NotCheckable(PHYSICS)


#: every key of a scenario -> its decision (``*``: any key or index; a key matched is
#: decided as a whole, with everything under it)
CLAIMS: dict[str, Decision | Callable[[Scenario, tuple], Decision]] = {
    "format": Checked(),
    "dbc": Checked(),
    "provenance": NotCheckable(MACHINE),
    "kind": NotCheckable("how the positions were drawn: the checks use the positions"),
    "seed": NotCheckable(
        "the seed of the run's random draws: verify does not rerun the run (with --auth, "
        "the key it derives is tested by every frame's MAC)"
    ),
    "rc": NotCheckable(GEOMETRY),
    "width": NotCheckable("the field's size: the checks use the positions themselves"),
    "height": NotCheckable("the field's size: the checks use the positions themselves"),
    "nodes.*.id": Checked(),
    "nodes.*.x": NotCheckable(GEOMETRY),
    "nodes.*.y": NotCheckable(GEOMETRY),
    "nodes.*.target": Checked(("targets at level 0", "level frames explained")),
    "nodes.*.level": Checked(("levels as the scenario says",)),
    "nodes.*.final_level": _final_level,
    "nodes.*.advertised": Checked(("last advertised levels",)),
    "nodes.*.broadcasts": Checked((_LEVELS,)),
    "nodes.*.sent": Checked((_FRAMES,)),
    "mode.runtime": NotCheckable(SETTING),
    "mode.rehearsal": NotCheckable(SETTING),
    "mode.hardened": Checked(("frames of the mode",)),
    "mode.auth": Checked(("frames of the mode",)),
    "mode.delay_ms": NotCheckable(BOUND),
    "mode.query_window_ms": NotCheckable(BOUND),
    "mode.bitrates": NotCheckable(BOUND),
    "attackers": Checked((_FRAMES,)),
    "faults.channel": NotCheckable(
        "the channel's settings: what it may do, not what it did (what it did is receptions)"
    ),
    "faults.pending": NotCheckable(PLANNED),
    "faults.refused": NotCheckable(
        "planned faults refused when their time came (a reboot of a node removed before "
        "it): no frame of them is in the trace"
    ),
    "faults.applied": Checked(("faults as recorded",)),
    "faults.deliveries_lost": NotCheckable(RECEPTIONS),
    "faults.deliveries_duplicated": NotCheckable(RECEPTIONS),
    "faults.deliveries_reordered": NotCheckable(RECEPTIONS),
    "faults.frames_missed_while_down": NotCheckable(RECEPTIONS),
    "levels.nodes": Checked((_LEVELS,)),
    "levels.targets": Checked((_LEVELS,)),
    "levels.max_level": Checked((_LEVELS,)),
    "levels.unreachable": Checked((_LEVELS,)),
    "levels.broadcasts": _hardened(
        "soft state advertises on after Algorithm 1: where it ended is the run's judgement",
        Checked((_LEVELS,)),
    ),
    "levels.messages_per_node": _hardened(
        "soft state advertises on after Algorithm 1: where it ended is the run's judgement",
        Checked((ALGORITHM_1,)),
    ),
    "levels.frames": _hardened(
        "soft state advertises on after Algorithm 1: where it ended is the run's judgement",
        Checked((ALGORITHM_1,)),
    ),
    "levels.edges": Checked((ALGORITHM_1,)),
    "levels.rc": Checked((SETTINGS,)),
    "levels.density": Checked((SETTINGS,)),
    "levels.runtime": Checked((SETTINGS,)),
    "levels.seed": Checked((SETTINGS,)),
    "levels.mode": Checked((SETTINGS,)),
    "levels.clock_ms": lambda scenario, _: (
        Checked((MISSION,)) if scenario.navigation is not None else Checked((SETTINGS,))
    ),
    "levels.interface": NotCheckable(
        "the python-can interface the frames went through: a trace holds frames, not how "
        "they travelled"
    ),
    "levels.finished": NotCheckable(JUDGED),
    "levels.end_reason": NotCheckable(JUDGED),
    "levels.deliveries": NotCheckable(RECEPTIONS),
    "levels.dropped": NotCheckable(RECEPTIONS),
    "levels.levels_match_bfs": Checked(("levels equal BFS",)),
    "levels.mismatches": Checked(("levels equal BFS",)),
    "levels.wall_s": NotCheckable(MACHINE),
    "levels.attackers": NotCheckable(UNTIL_ALG1),
    "levels.faults": NotCheckable(UNTIL_ALG1),
    "levels.bus": NotCheckable(UNTIL_ALG1),
    "end_ms": NotCheckable(BOUND),
    "bus.*.bitrate": Checked((BUS,)),
    "bus.*.frames": Checked((BUS,)),
    "bus.*.unsent": Checked((_FRAMES,)),
    "bus.*.bits": Checked((BUS,)),
    "bus.*.load": NotCheckable(QUEUES),
    "bus.*.peak_load_10ms": NotCheckable(QUEUES),
    "bus.*.queueing": NotCheckable(QUEUES),
    "navigation.params.listeners": Checked((_STEERED,)),
    "navigation.params.rho": _adaptive_only,
    "navigation.params.step": Checked(("path follows MOVE_CMD",)),
    "navigation.params.m": NotCheckable(PHYSICS),
    "navigation.params.a": NotCheckable(PHYSICS),
    "navigation.params.ra": NotCheckable(PHYSICS),
    "navigation.params.adc": NotCheckable(PHYSICS),
    "navigation.params.adc_period_ms": Checked((MISSION,)),
    "navigation.params.runtime": Checked((SETTINGS,)),
    "navigation.params.seed": Checked((SETTINGS,)),
    "navigation.params.ugv_id": Checked((UGV,)),
    "navigation.params.ugvs": Checked((UGV,)),
    "navigation.params.beacon": Checked(
        ("triplets (C below B, A and C neighbours of B, actuated to match)",)
    ),
    "navigation.params.stepping": Checked((_STEERED,)),
    "navigation.params.tolerance": _adaptive_only,
    "navigation.params.controller": NotCheckable(
        "the controller's limits and waits: the outcome and the phase ends are checked by "
        "them, but a looser limit the run never reached leaves no mark"
    ),
    "navigation.params.start": NotCheckable(SETTING),
    "navigation.params.other_starts": NotCheckable(SETTING),
    "navigation.params.ugv_channel": NotCheckable(SETTING),
    "navigation.summary.reached": Checked(("outcome as reported",)),
    "navigation.summary.outcome": Checked(("outcome as reported",)),
    "navigation.summary.target": Checked(("outcome as reported",)),
    "navigation.summary.phases": Checked((_METRICS,)),
    "navigation.summary.steps": Checked((_METRICS,)),
    "navigation.summary.distance": Checked((_METRICS,)),
    "navigation.summary.shortest": Checked((_METRICS,)),
    "navigation.summary.R": Checked((_METRICS,)),
    "navigation.summary.lemma1_violations": Checked(("Lemma 1 at every local minimum",)),
    "navigation.summary.lemma1_checked": Checked(("Lemma 1 at every local minimum",)),
    "navigation.summary.straight": Checked((_SUMMARY,)),
    "navigation.summary.start": Checked((_SUMMARY,)),
    "navigation.summary.end": Checked((_SUMMARY,)),
    "navigation.summary.hijacked": Checked((_SUMMARY,)),
    "navigation.summary.frames": Checked((_SUMMARY,)),
    "navigation.summary.frames_by_type": Checked((_SUMMARY,)),
    "navigation.summary.levels_match_bfs": Checked((_SUMMARY,)),
    "navigation.summary.never_applied": Checked((_SUMMARY,)),
    "navigation.summary.lemma1_field_violations": Checked((_SUMMARY,)),
    "navigation.summary.lemma1_field_checked": Checked((_SUMMARY,)),
    "navigation.summary.phases_not_fully_on": Checked((_SUMMARY,)),
    "navigation.summary.frequency_conflicts": Checked((ACTUATORS,)),
    "navigation.summary.actuators_on_at_end": Checked((ACTUATORS,)),
    "navigation.summary.alg2_messages_per_node": Checked(
        (
            ALGORITHM_2,
            _FRAMES,
        )
    ),
    "navigation.summary.mission_ms": Checked((MISSION,)),
    "navigation.summary.nodes": Checked((SETTINGS,)),
    "navigation.summary.density": Checked((SETTINGS,)),
    "navigation.summary.bus": Checked((SETTINGS,)),
    "navigation.summary.zero_readings": Checked((READINGS,)),
    "navigation.summary.saturated_readings": Checked((READINGS,)),
    "navigation.summary.ugvs": Checked((UGV,)),
    "navigation.summary.deliveries": NotCheckable(RECEPTIONS),
    "navigation.summary.wall_s": NotCheckable(MACHINE),
    "navigation.summary.levels_wall_s": NotCheckable(MACHINE),
    "navigation.path": Checked(("path follows MOVE_CMD",)),
    "navigation.minima": Checked((_SUMMARY,)),
    "navigation.triplets": Checked(("scenario triplets equal the trace's", _SUMMARY)),
    "navigation.ugv_sent": Checked((_FRAMES,)),
    "navigation.adc_frames": Checked((_FRAMES,)),
}


def _pattern(path: tuple[str, ...]) -> str | None:
    """The table's key for ``path`` (None: the table does not decide it)."""
    for pattern in CLAIMS:
        parts = pattern.split(".")
        if len(parts) == len(path) and all(p in ("*", k) for p, k in zip(parts, path, strict=True)):
            return pattern
    return None


def keys(document: dict) -> Iterator[tuple[tuple[str, ...], str | None]]:
    """Every claim of ``document``, in its order: its path, and the table's key for it
    (None: a key the table does not know, at the deepest level it reaches). Walked
    with a stack of its own: a hostile document's depth is no recursion."""
    stack: list[tuple[tuple[str, ...], object]] = [((), document)]
    while stack:
        path, value = stack.pop()
        pattern = _pattern(path) if path else None
        if pattern is not None:
            yield path, pattern
        elif isinstance(value, dict) and value:
            stack += reversed([((*path, str(key)), item) for key, item in value.items()])
        elif isinstance(value, list) and value and path[:1] == ("nodes",):
            stack += reversed([((*path, str(i)), item) for i, item in enumerate(value)])
        else:
            yield path, None


def decide(scenario: Scenario, path: tuple[str, ...], pattern: str | None) -> Decision:
    if pattern is None:
        return Unchecked("a claim verify does not know")
    decision = CLAIMS[pattern]
    return decision if isinstance(decision, Decision) else decision(scenario, path)


def accounted_for(scenario: Scenario, checks: list[Check]) -> Check:
    """Every claim of the scenario checked by a check that gave a verdict, or of a kind
    no trace holds (listed, with why); UNCHECKED naming the claims this trace does not
    check (and why), or any the verifier does not know."""
    verdicts = {c.name: c.status for c in checks}
    unchecked: dict[str, str] = {}
    cannot: dict[str, list[str]] = {}
    checked = 0
    for path, pattern in keys(scenario.document):
        decision = decide(scenario, path, pattern)
        shown = pattern or _printable(".".join(path))
        if isinstance(decision, NotCheckable):
            if shown not in cannot.setdefault(decision.why, []):
                cannot[decision.why].append(shown)
            continue
        missing = [] if isinstance(decision, Unchecked) else _not_given(decision, verdicts)
        if isinstance(decision, Unchecked) or missing:
            why = decision.why if isinstance(decision, Unchecked) else "; ".join(missing)
            unchecked.setdefault(shown, why)
        else:
            checked += 1
    listed = "; ".join(f"{', '.join(names)} ({why})" for why, names in cannot.items())
    if unchecked:
        shown = [f"{name}: {why}" for name, why in unchecked.items()]
        return Check(ACCOUNTED, UNCHECKED, f"not checked in this run: {listing(shown, 5)}")
    return Check(ACCOUNTED, PASS, f"{checked} claims checked; not checkable by a trace: {listed}")


def _printable(text: str, limit: int = 80) -> str:
    """A key as a hostile document may spell it: escapes for what a terminal would
    act on, and cut short."""
    text = "".join(c if c.isprintable() else c.encode("unicode_escape").decode() for c in text)
    return text if len(text) <= limit else text[:limit] + "..."


def _not_given(decision: Checked, verdicts: dict[str, str]) -> list[str]:
    """The checks of ``decision`` that gave no verdict (SKIPped, UNCHECKED, not run)."""
    return [
        f"'{name}' {verdicts[name] if name in verdicts else 'did not run'}"
        for name in decision.by
        if verdicts.get(name) not in (PASS, FAIL, WARN)
    ]


# -- the checks of the claims no other check compares ---------------------------------


def ugv(network: list[Event], scenario: Scenario) -> Check:
    """The UGV's id is the one its frames carry; the scenario has one row per UGV, and
    that of a mission of one UGV says what the summary says (a scenario that gives no
    id or no rows, a rehearsal's, claims neither)."""
    params, summary = scenario.navigation["params"], scenario.navigation["summary"]
    traced = {e.sender for e in network if e.name == "UGV_REQUEST" and not e.hostile} or {UGV_ID}
    ugv_id = params.get("ugv_id", _ABSENT)
    bad = []
    if ugv_id is not _ABSENT and {ugv_id} != traced:
        bad.append(f"ugv_id {ugv_id!r:.20}, the UGV's frames say {sorted(traced)}")
    rows = summary.get("ugvs", _ABSENT)
    if rows is not _ABSENT:
        bad += _rows(rows, params.get("ugvs", 1), summary, traced)
    return check(UGV, bad, f"UGV {sorted(traced)[0]}, as its frames and its row say")


def _rows(rows: object, ugvs: object, summary: dict, traced: set[int]) -> list[str]:
    """What is wrong with the per-UGV rows of a mission of ``ugvs`` UGVs (one)."""
    if not isinstance(rows, list) or len(rows) != ugvs:
        count = len(rows) if isinstance(rows, list) else rows
        return [f"{count!r:.20} UGV rows for {ugvs!r:.20} UGVs"]
    bad = []
    for row in rows:
        if not isinstance(row, dict):
            bad.append(f"a UGV row {row!r:.30} is not an object")
            continue
        if {row.get("ugv_id")} != traced:
            bad.append(f"a row of UGV {row.get('ugv_id')!r:.20}, the frames are {sorted(traced)}")
        bad += [
            f"UGV {row.get('ugv_id')!r:.20}: {key} {row[key]!r:.30}, the summary's "
            f"{summary.get(key, 'nothing')!r:.30}"
            for key in row
            if key != "ugv_id" and not same(row[key], summary.get(key, _ABSENT))
        ]
    return bad


_ABSENT = object()


def same(one: object, other: object) -> bool:
    """Equal, numbers within rounding (a float written and read back), never a bool
    for a number."""
    if isinstance(one, bool) or isinstance(other, bool):
        return one is other
    if isinstance(one, int | float) and isinstance(other, int | float):
        return math.isclose(one, other, rel_tol=1e-9, abs_tol=1e-9)
    if isinstance(one, dict) and isinstance(other, dict):
        return one.keys() == other.keys() and all(same(one[k], other[k]) for k in one)
    if isinstance(one, list | tuple) and isinstance(other, list | tuple):
        return len(one) == len(other) and all(same(a, b) for a, b in zip(one, other, strict=True))
    return type(one) is type(other) and one == other


def settings_repeated(scenario: Scenario) -> Check:
    """The copies a scenario keeps of its own settings say what the settings say (the
    levels summary's r_c, seed, runtime and mode; the navigation's seed and runtime;
    densities from the node count, r_c and the field)."""
    document, mode = scenario.document, dict(scenario.document.get("mode") or {})
    runtime = mode.pop("runtime", None)
    n, rc = scenario.field_nodes, scenario.geometry.rc
    area = float(document.get("width", math.nan)) * float(document.get("height", math.nan))
    expected = {
        ("levels", "rc"): rc,
        ("levels", "seed"): document.get("seed"),
        ("levels", "runtime"): runtime,
        ("levels", "mode"): mode,
        ("levels", "density"): n * math.pi * rc * rc / area,
    }
    navigation = scenario.navigation
    if navigation is None:  # Algorithm 1 alone: its end is the run's
        expected[("levels", "clock_ms")] = document.get("end_ms")
    else:
        summary = navigation["summary"]
        expected |= {
            ("navigation", "params", "seed"): document.get("seed"),
            ("navigation", "params", "runtime"): runtime,
            ("navigation", "summary", "nodes"): n,
            ("navigation", "summary", "density"): n * math.pi * rc * rc / area,
        }
        if "bus" in summary or "bus" in document:
            expected[("navigation", "summary", "bus")] = document.get("bus", {})
    bad = []
    for path, value in expected.items():
        claimed = _at(document, path)
        if claimed is not _ABSENT and not same(claimed, value):
            bad.append(f"{'.'.join(path)} {claimed!r:.40}, not {value!r:.40}")
    return check(SETTINGS, bad, "r_c, seed, runtime, mode and densities as the scenario gives them")


def _at(document: dict, path: tuple[str, ...]) -> object:
    """The value at ``path`` (``_ABSENT``: there is none)."""
    value: object = document
    for key in path:
        if not isinstance(value, dict) or key not in value:
            return _ABSENT
        value = value[key]
    return value


def algorithm1(network: list[Event], scenario: Scenario) -> Check:
    """The levels summary's edges (the unit-disk graph of the positions) and, in the
    paper's protocol, its frames and LEVEL frames per node: the frames before the UGV's
    first request of the field and of attackers' own nodes (not those an attacker sent
    under another's id), and each node's LEVEL frames among them (soft state advertises
    on, so hardened runs are not checked here: ``CLAIMS`` says so)."""
    claim, field = scenario.document.get("levels") or {}, scenario.field_nodes
    adjacency = scenario.geometry.adjacency[:field]
    derived: dict[str, object] = {
        "edges": sum(sum(1 for other in row if other < field) for row in adjacency) // 2
    }
    if not scenario.mode.hardened:
        stage = next((e.line for e in network if e.name == "UGV_REQUEST"), math.inf)
        before = [e for e in network if e.line < stage]
        own = [e for e in before if not e.hostile and e.sender < field]
        levels = Counter(e.sender for e in own if e.name == "LEVEL")
        devices = {a.node for a in scenario.attackers if a.node is not None}
        derived["frames"] = len(own) + sum(1 for e in before if e.sender in devices)
        derived["messages_per_node"] = {
            "mean": sum(levels.values()) / field,
            "max": float(max(levels.values(), default=0)),
        }
    bad = [
        f"{key}: trace {value}, reported {claim[key]!r:.40}"
        for key, value in derived.items()
        if key in claim and not same(claim[key], value)
    ]
    return check(ALGORITHM_1, bad, ", ".join(sorted(derived)))


def algorithm2(scenario: Scenario) -> Check:
    """Algorithm 2's frames per node, mean and most: each node's frames but its LEVEL
    frames, from the counts that 'frames accounted for' holds to the trace."""
    per_node = [
        sum(int(n) for name, n in row["sent"].items() if meaning(name) != "LEVEL")
        for row in scenario.nodes
    ]
    derived = {"mean": sum(per_node) / len(per_node), "max": float(max(per_node))}
    claimed = scenario.navigation["summary"].get("alg2_messages_per_node", _ABSENT)
    if claimed is _ABSENT or same(claimed, derived):
        return Check(ALGORITHM_2, PASS, f"mean {derived['mean']:.3f}, max {derived['max']:.0f}")
    return Check(ALGORITHM_2, FAIL, f"trace {derived}, reported {claimed!r:.60}")


def mission(records: list[Record], scenario: Scenario) -> Check:
    """The mission's start (the levels summary's clock) and length: the ADC publishes a
    sample set every ``adc_period_ms`` from the mission's start until its end, the first
    on an idle bus, so the start is its first frame's (less that frame's time on a
    bit-timed channel) and the length lies within the last period. On the wall clock
    neither is in the trace."""
    navigation, mode = scenario.navigation, scenario.mode
    params, summary = navigation["params"], navigation["summary"]
    adc = [r for r in records if r.name == "ADC_SAMPLE"]
    if mode.delay_ms is None or not adc:
        why = "on the wall clock a period is no bound" if adc else "no ADC frame in the trace"
        return Check(MISSION, UNCHECKED, why)
    period, per_set = int(params["adc_period_ms"]), frames_per_set(int(params["listeners"]))
    sets, part = divmod(int(navigation.get("adc_frames", 0)), per_set)
    bad = []
    if part:
        bad.append(f"{navigation.get('adc_frames')} ADC frames are not whole sets of {per_set}")
    else:
        rate = mode.bitrates.get(adc[0].channel)
        start = adc[0].timestamp * 1000 - (0 if rate is None else _wire_ms(adc[0], rate))
        clock = (scenario.document.get("levels") or {}).get("clock_ms", _ABSENT)
        if clock is not _ABSENT and not (_number(clock) and abs(clock - start) <= _STAMP_MS):
            bad.append(f"levels.clock_ms {clock!r:.20}: the mission started at {start:.3f} ms")
        length = summary.get("mission_ms", _ABSENT)
        low, high = (sets - 1) * period, sets * period
        if length is not _ABSENT and not (_number(length) and low <= length <= high):
            bad.append(
                f"mission_ms {length!r:.20}: {sets} ADC sets, {period} ms apart, say {low}..{high}"
            )
    detail = f"{sets} ADC sets {period} ms apart: {summary.get('mission_ms')} ms"
    return check(MISSION, bad, detail)


def _number(value: object) -> bool:
    return type(value) in (int, float)


_STAMP_MS = 0.0015  # a .log stamps to the microsecond: two ends may each be off by half


def _wire_ms(record: Record, bitrate: int) -> float:
    frame = record.frame
    return frame_bits(frame.can_id, frame.extended, frame.data) / bitrate * 1000


def bus(records: list[Record], scenario: Scenario) -> Check:
    """Each bit-timed channel's bitrate, and the frames and bits (stuffed, as canbusload
    counts them) the trace has on it."""
    report = scenario.document.get("bus") or {}
    on, bits = Counter(r.channel for r in records), Counter()
    for record in records:
        frame = record.frame
        bits[record.channel] += frame_bits(frame.can_id, frame.extended, frame.data)
    bad = []
    for channel, row in report.items():
        if row.get("bitrate") != scenario.mode.bitrates.get(channel):
            bad.append(f"{channel}: bitrate {row.get('bitrate')!r:.20}, the mode's differs")
        if row.get("frames") != on[channel]:
            bad.append(f"{channel}: {row.get('frames')!r:.20} frames, the trace has {on[channel]}")
        if row.get("bits") != bits[channel]:
            bad.append(f"{channel}: {row.get('bits')!r:.20} bits, the trace's are {bits[channel]}")
    return check(BUS, bad, ", ".join(f"{c} {on[c]} frames" for c in report) or "no bus")


def actuators(nav: Navigation) -> Check:
    """Frequency conflicts and actuators on at the end, where the actuators are rebuilt
    from the trace exactly (what the plant saw); elsewhere they are not checked."""
    summary = nav.summary
    if not nav.actuators.exact:
        why = (
            "which actuators were on is rebuilt only on a lossless channel with bounded "
            "deliveries, in the paper's mode, without faults or attackers"
        )
        return Check(ACTUATORS, UNCHECKED, why)
    derived = {
        "frequency_conflicts": nav.actuators.conflicts,
        "actuators_on_at_end": len(nav.actuators.on),
    }
    bad = [
        f"{key}: trace {value}, reported {summary[key]!r:.20}"
        for key, value in derived.items()
        if key in summary and not same(summary[key], value)
    ]
    return check(ACTUATORS, bad, ", ".join(f"{k} {v}" for k, v in derived.items()))


def scenario_claims(records: list[Record], network: list[Event], scenario: Scenario) -> list[Check]:
    """The checks of the claims no other check compares (those of the navigation's
    phases apart: ``navigation_claims``)."""
    checks = [settings_repeated(scenario), algorithm1(network, scenario)]
    if scenario.document.get("bus"):
        checks.append(bus(records, scenario))
    if scenario.navigation is not None:
        checks += [ugv(network, scenario), algorithm2(scenario), mission(records, scenario)]
    return checks


def navigation_claims(nav: Navigation) -> list[Check]:
    """The claims checked against Algorithm 2 rebuilt phase by phase (each check where
    the scenario makes one of its claims)."""
    keys = ("frequency_conflicts", "actuators_on_at_end")
    return [actuators(nav)] if any(key in nav.summary for key in keys) else []
