"""Check a run from its trace and scenario alone, independently of the live run.

Every check recomputes from the trace's frames and the scenario's geometry: levels by
breadth-first search on the unit-disk graph, ranges by distance, the UGV's pose from
the recorded path replayed against the ``MOVE_CMD`` frames.
"""

from __future__ import annotations

import math
from collections import defaultdict, deque
from dataclasses import dataclass

import numpy as np

from wsan_nav.bus.trace import SIMULATION, TraceProblem
from wsan_nav.dbc import NONE_ID, UGV_ID, UNASSIGNED_LEVEL
from wsan_nav.tools.trace.records import INTERNAL_NAMES, Record

_F1, _F3 = 0, 2
_RECOVERY = 3  # UGV_OFF Reason: the phase ended without a local minimum
_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Check:
    """One verified property."""

    name: str
    passed: bool
    detail: str


class ScenarioError(ValueError):
    """A scenario file that cannot be used."""


class _Geometry:
    def __init__(self, scenario: dict) -> None:
        try:
            nodes = sorted(scenario["nodes"], key=lambda node: int(node["id"]))
            self.positions = np.array([[float(n["x"]), float(n["y"])] for n in nodes])
            self.rc = float(scenario["rc"])
            self.targets = {int(n["id"]) for n in nodes if n.get("target")}
            self.nodes = nodes
        except (KeyError, TypeError, ValueError) as error:
            raise ScenarioError(f"not a scenario ({error})") from None
        if [int(n["id"]) for n in nodes] != list(range(len(nodes))) or not self.rc > 0:
            raise ScenarioError("node ids must be 0..n-1 and r_c positive")
        self.n = len(nodes)
        self.adjacency = self._adjacency()
        self.down: set[int] = set()
        self.neighbours = self.adjacency

    def drop(self, down: set[int]) -> None:
        """Nodes that failed: out of the graph the levels must match (the radio
        geometry, ``neighbours``, stays as it was)."""
        self.down = set(down)
        self.neighbours = [set(adjacent) for adjacent in self.adjacency]
        for node in down:
            for other in self.adjacency[node]:
                self.adjacency[other].discard(node)

    def _adjacency(self) -> list[set[int]]:
        adjacency: list[set[int]] = [set() for _ in range(self.n)]
        limit = self.rc * (1 + 1e-9)
        for start in range(0, self.n, 512):
            block = self.positions[start : start + 512]
            distance = np.linalg.norm(block[:, None, :] - self.positions[None, :, :], axis=2)
            for row, column in zip(*np.nonzero(distance <= limit), strict=True):
                i = start + int(row)
                if i != int(column):
                    adjacency[i].add(int(column))
        return adjacency

    def bfs(self) -> dict[int, int]:
        levels = {t: 0 for t in self.targets if t not in self.down}
        queue = deque(levels)
        while queue:
            node = queue.popleft()
            for other in self.adjacency[node]:
                if other not in levels:
                    levels[other] = levels[node] + 1
                    queue.append(other)
        return levels

    def near(self, node: int, point) -> bool:
        return 0 <= node < self.n and math.dist(self.positions[node], point) <= self.rc * (1 + 1e-9)


def verify(records: list[Record], problems: list[TraceProblem], scenario: dict) -> list[Check]:
    """Every check, passed or not, in a fixed order."""
    try:
        geometry = _Geometry(scenario)
    except ScenarioError as error:
        return [Check("scenario", False, str(error))]
    checks = [
        Check(
            "trace readable",
            not problems and bool(records),
            "no frames" if not records else _problems(problems),
        )
    ]
    down = _down_at_end(records)
    geometry.drop(down)
    lossy = any(
        value
        for key, value in scenario.get("faults", {}).get("channel", {}).items()
        if key in ("loss", "burst_enter", "duplicate", "reorder", "jitter_ms")
    )
    network = [r for r in records if r.name not in INTERNAL_NAMES and r.channel != SIMULATION]
    network = _without_repeats(network)
    checks += _check_levels(network, geometry)
    navigation = scenario.get("navigation")
    if navigation is None:
        if any(r.sender == UGV_ID for r in network):
            checks.append(
                Check("navigation", False, "UGV frames in the trace, no navigation in the scenario")
            )
        return checks
    try:
        path = [tuple(map(float, point)) for point in navigation["path"]]
        params, summary = navigation["params"], navigation["summary"]
        triplets = navigation["triplets"]
    except (KeyError, TypeError, ValueError) as error:
        return checks + [Check("navigation", False, f"incomplete navigation section ({error})")]
    pose = _PoseTimeline(records, path)
    checks.append(_check_path(records, path, float(params["step"])))
    checks.append(_check_ranges(network, geometry, pose))
    checks += _check_triplets(network, geometry, triplets, lossy)
    checks.append(_check_lemma1(network, geometry, pose, navigation.get("minima", [])))
    checks.append(_check_metrics(records, network, pose, path, summary))
    checks.append(_check_outcome(network, geometry, summary))
    return checks


def _down_at_end(records: list[Record]) -> set[int]:
    """Nodes whose last injected fault left them down (crash or removal)."""
    down: set[int] = set()
    for record in records:
        if record.name == "SIM_EVENT":
            node = record.signals["Node"]
            (down.discard if record.signals["Event"] == 1 else down.add)(node)
    return down


def _without_repeats(network: list[Record]) -> list[Record]:
    """Hardened mode sends some frames twice (UGV_OFF, NB_ACTUATE) and B may re-send
    its NB_IDS: keep the first of each identical frame per phase."""
    seen, kept = set(), []
    for record in network:
        if record.name in ("UGV_OFF", "NB_ACTUATE", "NB_IDS"):
            key = (record.name, record.sender, tuple(sorted(record.signals.items())))
            if key in seen:
                continue
            seen.add(key)
        kept.append(record)
    return kept


def _problems(problems: list[TraceProblem]) -> str:
    if not problems:
        return "every frame decodes with the DBC"
    shown = "; ".join(f"line {p.line}: {p.message}" for p in problems[:3])
    return f"{len(problems)} unreadable or unknown frames ({shown})"


def _check_levels(network: list[Record], geometry: _Geometry) -> list[Check]:
    final: dict[int, int] = {}
    count: dict[int, int] = defaultdict(int)
    seen: dict[int, set[int]] = defaultdict(set)
    unjustified = []
    for record in network:
        if record.name != "LEVEL":
            continue
        sender, level = record.sender, record.signals["Level"]
        final[sender] = level
        count[sender] += 1
        if level == 0:
            ok = sender in geometry.targets
        else:
            heard = (
                geometry.adjacency[sender] | geometry.down if 0 <= sender < geometry.n else set()
            )
            ok = bool(heard & seen[level - 1])
        if not ok:
            unjustified.append(f"line {record.line}: node {sender} level {level}")
        seen[level].add(sender)
    reference = geometry.bfs()
    wrong = [
        f"node {node}: advertised {final.get(node)}, BFS {reference.get(node)}"
        for node in range(geometry.n)
        if node not in geometry.down and final.get(node) != reference.get(node)
    ]
    wrong += [f"sender {s} is not a node" for s in final if not 0 <= s < geometry.n]
    checks = [
        Check("levels equal BFS", not wrong, _listing(wrong, f"{len(reference)} nodes checked")),
        Check(
            "level frames heard from within r_c",
            not unjustified,
            _listing(
                unjustified,
                "every LEVEL l came after a LEVEL l-1 of a neighbour (or from a target)",
            ),
        ),
    ]
    mismatched = [
        f"node {n['id']}: scenario {n['level']}, trace {final.get(int(n['id']))}"
        for n in geometry.nodes
        if "level" in n
        and int(n["id"]) not in geometry.down
        and n["level"] != final.get(int(n["id"]))
    ]
    mismatched += [
        f"node {n['id']}: scenario {n['broadcasts']} broadcasts, trace {count.get(int(n['id']), 0)}"
        for n in geometry.nodes
        if "broadcasts" in n and n["broadcasts"] != count.get(int(n["id"]), 0)
    ]
    checks.append(
        Check(
            "scenario agrees with trace",
            not mismatched,
            _listing(mismatched, "levels and broadcasts"),
        )
    )
    return checks


class _PoseTimeline:
    """The UGV's true position at any trace line: the path index is the number of
    ``MOVE_CMD`` frames seen so far (the controller waits for each move to finish)."""

    def __init__(self, records: list[Record], path: list[tuple[float, float]]) -> None:
        self.path = path
        self.moves_before: dict[int, int] = {}
        moves = 0
        for record in records:
            self.moves_before[record.line] = moves
            if record.name == "MOVE_CMD":
                moves += 1

    def at(self, record: Record) -> tuple[float, float] | None:
        index = self.moves_before.get(record.line, 0)
        return self.path[index] if index < len(self.path) else None


def _check_path(records: list[Record], path: list[tuple[float, float]], step: float) -> Check:
    moves = [r for r in records if r.name == "MOVE_CMD"]
    if len(moves) != len(path) - 1:
        return Check(
            "path follows MOVE_CMD", False, f"{len(moves)} moves, {len(path) - 1} path steps"
        )
    bad = []
    for index, (move, here, there) in enumerate(zip(moves, path, path[1:], strict=False)):
        angle = 2 * math.pi * (move.signals["Direction"] - 1) / move.signals["Directions"]
        expected = (here[0] + step * math.cos(angle), here[1] + step * math.sin(angle))
        if math.dist(expected, there) > _TOLERANCE * max(1.0, step):
            bad.append(f"step {index + 1} (line {move.line})")
    return Check("path follows MOVE_CMD", not bad, _listing(bad, f"{len(moves)} steps replayed"))


def _check_ranges(network: list[Record], geometry: _Geometry, pose: _PoseTimeline) -> Check:
    """Every Algorithm 2 frame was sent by someone who could hear what it answers."""
    bad = []
    request_phase: set[int] = set()
    queried: dict[int, int] = {}  # phase -> B that queried
    ugv_at: dict[int, tuple[float, float] | None] = {}
    for r in network:
        s, sig = r.sender, r.signals
        where = f"line {r.line}: {r.name} from {s}"
        if r.name == "UGV_REQUEST":
            request_phase.add(sig["Phase"])
            ugv_at[sig["Phase"]] = pose.at(r)
        elif r.name == "LEVEL_REPLY":
            point = ugv_at.get(sig["Phase"])
            if point is None or not geometry.near(s, point):
                bad.append(f"{where}: not within r_c of the UGV")
        elif r.name == "UGV_NB_ON":
            point = pose.at(r)
            if point is None or not geometry.near(sig["Dest"], point):
                bad.append(f"{where}: B {sig['Dest']} not within r_c of the UGV")
        elif r.name == "NB_QUERY":
            queried[sig["Phase"]] = s
        elif r.name == "NB_REPLY":
            b = sig["Dest"]
            if queried.get(sig["Phase"]) != b or not geometry.near(s, geometry.positions[b]):
                bad.append(f"{where}: not a neighbour of querying B {b}")
        elif r.name == "NB_ACTUATE":
            if not (0 <= s < geometry.n and geometry.near(sig["Dest"], geometry.positions[s])):
                bad.append(f"{where}: {sig['Dest']} not within r_c of B")
        elif r.name == "NB_IDS":
            point = pose.at(r)
            if point is None or not geometry.near(s, point):
                bad.append(f"{where}: B not within r_c of the UGV")
    return Check(
        "Algorithm 2 frames heard from within r_c",
        not bad,
        _listing(bad, "replies, queries, actuations"),
    )


def _check_triplets(
    network: list[Record], geometry: _Geometry, triplets: list[dict], lossy: bool = False
) -> list[Check]:
    reference = geometry.bfs()
    advertised: dict[int, int] = {}  # the last LEVEL each node sent, as time goes on
    replies: dict[int, dict[int, int]] = defaultdict(dict)
    actuated: dict[int, dict[int, int]] = defaultdict(dict)
    phases: list[dict] = []
    single: dict[int, bool] = {}  # phase -> single-beacon baseline
    bad = []
    for r in network:
        sig = r.signals
        if r.name == "LEVEL":
            advertised[r.sender] = sig["Level"]
        if r.name == "LEVEL_REPLY" and sig["Level"] != UNASSIGNED_LEVEL:
            replies[sig["Phase"]][r.sender] = sig["Level"]
        elif r.name == "UGV_NB_ON":
            phase_replies = replies.get(sig["Phase"], {})
            b = sig["Dest"]
            # on a lossy channel the UGV may not have heard every reply the trace shows
            lowest = min(phase_replies.values(), default=None)
            if b not in phase_replies or not lossy and phase_replies[b] != lowest:
                bad.append(f"line {r.line}: B {b} is not a lowest-level replier")
            actuated.pop(sig["Phase"], None)
            single[sig["Phase"]] = bool(sig["Beacon"])
        elif r.name == "NB_ACTUATE":
            actuated[sig["Phase"]][sig["Dest"]] = sig["Frequency"]
        elif r.name == "NB_IDS":
            a, c, b = sig["NodeA"], sig["NodeC"], r.sender
            phases.append(
                {"A": None if a == NONE_ID else a, "B": b, "C": None if c == NONE_ID else c}
            )
            sent = actuated.get(sig["Phase"], {})
            if single.get(sig["Phase"]):
                if a != NONE_ID or c != NONE_ID or sent:
                    bad.append(f"line {r.line}: a single beacon recruited A or C")
                continue
            if a != NONE_ID and sent.get(a) != _F1 or c != NONE_ID and sent.get(c) != _F3:
                bad.append(f"line {r.line}: NB_ACTUATE frames do not match A={a}, C={c}")
            # with failures levels change: C must be below B as they advertised then
            levels = advertised if (lossy or geometry.down) else reference
            if c == NONE_ID or levels.get(c, math.inf) >= levels.get(b, math.inf):
                bad.append(f"line {r.line}: C {c} is not below B {b}")
            for role, node in (("A", a), ("C", c)):
                if node != NONE_ID and node not in geometry.neighbours[b]:
                    bad.append(f"line {r.line}: {role} {node} is not a neighbour of B {b}")
    recorded = [{k: t.get(k) for k in ("A", "B", "C")} for t in triplets]
    agree = recorded == phases
    return [
        Check(
            "triplets (B lowest, C below B, A and C neighbours of B)",
            not bad,
            _listing(bad, f"{len(phases)} phases"),
        ),
        Check(
            "scenario triplets equal the trace's",
            agree,
            f"{len(phases)} phases"
            if agree
            else f"trace {phases[:3]}..., scenario {recorded[:3]}...",
        ),
    ]


def _check_lemma1(
    network: list[Record], geometry: _Geometry, pose: _PoseTimeline, minima: list
) -> Check:
    bad, checked = [], 0
    for r in network:
        if r.name != "UGV_OFF" or r.signals["Reason"] == _RECOVERY:
            continue
        point = pose.at(r)
        checked += 1
        for role in ("NodeA", "NodeB", "NodeC"):
            node = r.signals[role]
            if node in geometry.down:
                continue  # a failed node: Lemma 1 holds for the triplet that actuated
            if node != NONE_ID and (point is None or not geometry.near(node, point)):
                distance = math.inf if point is None else math.dist(point, geometry.positions[node])
                bad.append(f"line {r.line}: {role[-1]} {node} at {distance:.2f} > r_c")
    if len(minima) != checked:
        bad.append(f"{checked} local minima in the trace, {len(minima)} in the scenario")
    return Check("Lemma 1 at every local minimum", not bad, _listing(bad, f"{checked} minima"))


def _check_metrics(records, network, pose: _PoseTimeline, path, summary: dict) -> Check:
    distance = sum(math.dist(p, q) for p, q in zip(path, path[1:], strict=False))
    waypoints = [path[0]] + [
        pose.at(r) for r in network if r.name == "UGV_OFF" and r.signals["Reason"] != _RECOVERY
    ]
    if any(point is None for point in waypoints):
        return Check("d, d* and R as reported", False, "a local minimum lies beyond the path")
    shortest = sum(math.dist(p, q) for p, q in zip(waypoints, waypoints[1:], strict=False))
    ratio = distance / shortest if shortest > 0 else None
    steps = sum(1 for r in records if r.name == "MOVE_CMD")
    phases = sum(1 for r in network if r.name == "NB_IDS")
    wrong = []
    for name, value in (
        ("distance", distance),
        ("shortest", shortest),
        ("R", ratio),
        ("steps", steps),
        ("phases", phases),
    ):
        reported = summary.get(name)
        if value is None or reported is None:
            if value != reported:
                wrong.append(f"{name}: trace {value}, reported {reported}")
        elif not math.isclose(value, reported, rel_tol=1e-9, abs_tol=1e-9):
            wrong.append(f"{name}: trace {value:.6g}, reported {reported:.6g}")
    detail = f"d {distance:.3f}, d* {shortest:.3f}, R {ratio if ratio is None else round(ratio, 6)}"
    return Check("d, d* and R as reported", not wrong, _listing(wrong, detail))


def _check_outcome(network: list[Record], geometry: _Geometry, summary: dict) -> Check:
    last_phase, replies = None, {}
    for r in network:
        if r.name == "UGV_REQUEST":
            last_phase, replies = r.signals["Phase"], {}
        elif r.name == "LEVEL_REPLY" and r.signals["Phase"] == last_phase:
            if r.signals["Level"] != UNASSIGNED_LEVEL:
                replies[r.sender] = r.signals["Level"]
    reached_target = (
        bool(replies)
        and min(replies.values()) == 0
        and any(level == 0 and node in geometry.targets for node, level in replies.items())
    )
    if not summary.get("reached"):
        return Check("outcome", True, f"reported {summary.get('outcome')}: not checked further")
    ok = reached_target and summary.get("target") in geometry.targets
    return Check(
        "outcome",
        ok,
        "a target answered the last request" if ok else "no target answered the last request",
    )


def _listing(items: list[str], ok_text: str) -> str:
    if not items:
        return ok_text
    more = f" (+{len(items) - 3} more)" if len(items) > 3 else ""
    return "; ".join(items[:3]) + more
