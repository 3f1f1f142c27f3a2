"""What a scenario file tells the verifier: geometry, mode, attackers, faults, claims.

Everything here comes from the scenario; nothing from the code that made the run.
Geometry is recomputed from the node positions (the unit-disk graph by brute force),
never read from the run.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from wsan_nav.dbc import FIRST_LAYOUT, dbc_version, layout_text
from wsan_nav.dbc.protocol import choices
from wsan_nav.firmware.secoc import REPLAY_SPAN, WINDOW_MS
from wsan_nav.tools.scenario import FORMAT
from wsan_nav.tools.security import KINDS

#: what a scenario says of every node (see ``tools/scenario.py``)
NODE_KEYS = ("level", "final_level", "advertised", "broadcasts", "sent")
#: SIM_EVENT's Event codes, from the DBC's value table: 0 -> "crash", ...
EVENTS = {code: name.lower() for name, code in choices("SIM_EVENT", "Event").items()}


class ScenarioError(ValueError):
    """A scenario file that cannot be used."""


@dataclass
class Geometry:
    """Where every device is (the field's nodes, then attackers' own nodes) and r_c."""

    positions: np.ndarray
    rc: float
    field_nodes: int
    targets: frozenset[int]
    adjacency: list[frozenset[int]] = field(init=False)

    def __post_init__(self) -> None:
        self.adjacency = _adjacency(self.positions, self.rc)

    @property
    def devices(self) -> int:
        """Field nodes plus attackers' nodes."""
        return len(self.positions)

    def near(self, node: int, point) -> bool:
        """Within r_c of ``point`` (a known device only)."""
        return 0 <= node < self.devices and _close(self.positions[node], point, self.rc)

    def neighbours(self, a: int, b: int) -> bool:
        """Within r_c of each other (both known devices)."""
        return 0 <= a < self.devices and b in self.adjacency[a]

    def in_range(self, point, alive) -> list[int]:
        """Field nodes within r_c of ``point`` for which ``alive(node)`` holds."""
        distance = np.linalg.norm(self.positions[: self.field_nodes] - np.asarray(point), axis=1)
        limit = self.rc * (1 + 1e-9)
        return [int(node) for node in np.flatnonzero(distance <= limit) if alive(int(node))]

    def bfs(self, targets, gone=frozenset()) -> dict[int, int]:
        """Hop distances to the nearest of ``targets`` on the graph without ``gone``."""
        levels = {t: 0 for t in targets if t not in gone}
        queue = deque(levels)
        while queue:
            node = queue.popleft()
            for other in self.adjacency[node]:
                if other not in levels and other not in gone:
                    levels[other] = levels[node] + 1
                    queue.append(other)
        return levels


def _close(p, q, rc: float) -> bool:
    return math.dist(p, q) <= rc * (1 + 1e-9)


def _adjacency(positions: np.ndarray, rc: float) -> list[frozenset[int]]:
    """Every pair within r_c, by brute force in blocks (no grid, no project code)."""
    n = len(positions)
    adjacency: list[set[int]] = [set() for _ in range(n)]
    limit = rc * (1 + 1e-9)
    for start in range(0, n, 512):
        block = positions[start : start + 512]
        distance = np.linalg.norm(block[:, None, :] - positions[None, :, :], axis=2)
        for row, column in zip(*np.nonzero(distance <= limit), strict=True):
            if start + int(row) != int(column):
                adjacency[start + int(row)].add(int(column))
    return [frozenset(nodes) for nodes in adjacency]


@dataclass(frozen=True)
class Attacker:
    """One attacker of the run: its kind, its node (sinkhole) or victim, what it sent
    (claimed sender -> message name -> frames) and every frame it sent, as
    (send time in ms, frame id, data) -> how many."""

    kind: str
    node: int | None
    victim: int | None
    sent: dict[int, dict[str, int]]
    frames: dict[tuple[int, int, bytes], int]


# a rehearsal (wall clock): the most a frame takes from its sender to the trace's tap,
# and how far the tap's clock (a SYNC/FUP slave) may be behind its sender's
WALL_CLOCK_TRIP_MS = 100
TIME_SYNC_ERROR_MS = 10


@dataclass(frozen=True)
class Mode:
    """How the run was made, as far as the checks depend on it."""

    hardened: bool
    auth: bool
    delay_ms: tuple[int, int] | None  # the scheduler's delivery delays; None: wall clock
    lossy: bool  # frames may be lost (loss or bursts)
    late_ms: int  # the most a delivery may be late beyond delay_ms (jitter, reorder, dup)
    node_faults: bool  # faults were applied (planned ones that never happened are not)
    bitrates: dict[str, int] = field(default_factory=dict)  # bit-timed channels: bit/s
    answer_window_ms: int | None = None  # how long B waits for answers (None: not given)

    @property
    def bitrate(self) -> int | None:
        """The slowest bit-timed channel's bitrate (None: frames took no time on a bus)."""
        return min(self.bitrates.values(), default=None)

    @property
    def bounded(self) -> bool:
        """A frame's answers follow it within the delivery window: on the scheduler's
        clock, unless a bit-timed bus held them back for as long as it was busy (a
        trace stamps each frame when it left the bus, not when it was sent)."""
        return self.delay_ms is not None and self.bitrate is None

    @property
    def unbounded_because(self) -> str:
        if self.delay_ms is None:
            return "on the wall clock a delivery has no bound"
        return "on a bit-timed bus a frame waits for the bus: its send time is not in the trace"

    @property
    def frame_ms(self) -> float:
        """The longest a frame can take on the slowest bit-timed channel (160 bits: an
        8-byte extended frame, stuffed): a frame on the wire when its sender went down
        still ends."""
        return 0.0 if self.bitrate is None else 160 / self.bitrate * 1000.0

    @property
    def stale(self) -> bool:
        """Authenticated frames may reach a receiver too late for SecOC, which drops them:
        a delivery older than its acceptance window, or one that follows a later frame of
        its sender by a replay window or more (the latest delivery less the soonest)."""
        if not self.auth or self.delay_ms is None:
            return False
        soonest, latest = self.delay_ms[0], self.delay_ms[1] + self.late_ms
        return latest > WINDOW_MS or latest - soonest >= REPLAY_SPAN

    @property
    def lossless(self) -> bool:
        """Every frame reaches every device in range (late, perhaps): whoever must answer
        does, so a missing answer is a missing frame."""
        return not self.lossy and not self.stale

    @property
    def timed(self) -> bool:
        """Lossless, with bounded deliveries: every frame is heard within the delivery
        window, so every wait for answers (reply windows, B's query) hears them all."""
        return self.lossless and self.bounded


@dataclass
class Scenario:
    """The scenario file, checked and typed."""

    document: dict
    geometry: Geometry
    mode: Mode
    attackers: list[Attacker]
    faults_applied: list[dict]
    faults_pending: list[dict]
    seed: int | None
    nodes: list[dict]
    navigation: dict | None
    end_ms: int | None

    @property
    def field_nodes(self) -> int:
        return self.geometry.field_nodes

    def fake_targets(self) -> frozenset[int]:
        """Attackers' nodes whose level-0 frames the field accepts (no authentication)."""
        if self.mode.auth:
            return frozenset()
        return frozenset(a.node for a in self.attackers if a.kind == "sinkhole")


def layout_problem(document: object) -> str | None:
    """Why a scenario's trace cannot be read with this DBC: it names (or, of format 2
    and before, implies) another frame-id layout; None if it names this one or is no
    scenario at all (``load_scenario`` says what is wrong then)."""
    if not isinstance(document, dict) or not isinstance(document.get("format"), dict):
        return None
    written = document["format"]
    if written.get("name") != FORMAT["name"]:
        return None
    if "dbc" in document:
        layout = document["dbc"]
    elif isinstance(written.get("version"), int) and written["version"] < FORMAT["version"]:
        layout = FIRST_LAYOUT  # before the layout was named: the first one
    else:
        return None
    if layout == dbc_version():
        return None
    return (
        f"written with the frame ids of {layout_text(str(layout))}, not this DBC's "
        f"{layout_text(dbc_version())}: its trace is not readable; run it again"
    )


def load_scenario(document: object) -> Scenario:
    """Check and type a scenario document (``ScenarioError`` saying what is wrong)."""
    if not isinstance(document, dict):
        raise ScenarioError("not a scenario (not a JSON object)")
    _check_shape(document)
    problem = layout_problem(document)
    if problem is not None:
        raise ScenarioError(problem)
    if document.get("format") != FORMAT:
        raise ScenarioError(
            f"not a scenario of format {FORMAT['version']} ({document.get('format')!r}); "
            "write it again with --scenario-out"
        )
    try:
        nodes = sorted(document["nodes"], key=lambda node: _int(node["id"], "node id"))
        ids = [_int(node["id"], "node id") for node in nodes]
        if ids != list(range(len(nodes))) or not nodes:
            raise ScenarioError("node ids must be 0..n-1")
        missing = [key for key in NODE_KEYS if any(key not in node for node in nodes)]
        if missing:
            raise ScenarioError(f"nodes lack {', '.join(missing)}")
        rc = float(document["rc"])
        if not (math.isfinite(rc) and rc > 0):
            raise ScenarioError(f"r_c must be a positive number, got {rc}")
        attackers = [_attacker(row, len(nodes)) for row in document.get("attackers", [])]
        own = sorted((a.node, a) for a in attackers if a.node is not None)
        if [node for node, _ in own] != list(range(len(nodes), len(nodes) + len(own))):
            raise ScenarioError("attackers' node ids must follow the field's")
        points = [[float(n["x"]), float(n["y"])] for n in nodes]
        positions = np.array(points + [_where(document, a.node) for _, a in own])
        if not np.isfinite(positions).all():
            raise ScenarioError("positions must be finite numbers")
        targets = frozenset(int(n["id"]) for n in nodes if n.get("target") is True)
        geometry = Geometry(positions.reshape(-1, 2), rc, len(nodes), targets)
        faults = document.get("faults") or {}
        navigation = document.get("navigation")
        if navigation is not None and not isinstance(navigation, dict):
            raise ScenarioError("navigation must be an object")
        ugvs = (navigation or {}).get("params", {}).get("ugvs", 1)
        if type(ugvs) is not int or ugvs != 1:
            raise ScenarioError(f"a scenario of {ugvs!r} UGVs: verify checks missions of one UGV")
        mode = _mode(document, faults)
        if attackers and mode.bitrate is not None:
            raise ScenarioError(
                "attackers on a bit-timed bus: their frames are told from the field's by "
                "when they were sent, which a bit-timed trace does not hold"
            )
        return Scenario(
            document=document,
            geometry=geometry,
            mode=mode,
            attackers=attackers,
            faults_applied=list(faults.get("applied", [])),
            faults_pending=list(faults.get("pending", [])),
            seed=document.get("seed"),
            nodes=nodes,
            navigation=navigation,
            end_ms=document.get("end_ms"),
        )
    except ScenarioError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise ScenarioError(f"not a scenario ({type(error).__name__}: {error})") from None


#: what each section of a scenario must be, if present
_SECTIONS = {
    "levels": dict,
    "faults": dict,
    "mode": dict,
    "attackers": list,
    "navigation": dict,
    "bus": dict,
}
_NAVIGATION = {"params": dict, "summary": dict, "path": list, "minima": list, "triplets": list}


def _check_shape(document: dict) -> None:
    """Sections of the types the checks read, so a hand-edited one is an error here."""
    for sections, where in ((_SECTIONS, document), (_NAVIGATION, document.get("navigation"))):
        if not isinstance(where, dict):
            continue
        for key, kind in sections.items():
            if key in where and not isinstance(where[key], kind):
                raise ScenarioError(f"{key} must be {'an object' if kind is dict else 'a list'}")
    end = document.get("end_ms")
    if end is not None and (isinstance(end, bool) or not isinstance(end, int) or end < 0):
        raise ScenarioError(f"end_ms must be a whole number of ms, got {end!r}")


def _int(value: object, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(f"{what} must be an integer, got {value!r}")
    return value


def _where(document: dict, node: int) -> list[float]:
    for row in document.get("attackers", []):
        if row.get("id") == node:
            return [float(row["x"]), float(row["y"])]
    raise ScenarioError(f"attacker node {node} has no position")


def _attacker(row: dict, field_nodes: int) -> Attacker:
    kind = row["kind"]
    if kind not in KINDS:
        raise ScenarioError(f"unknown attack kind {kind!r}")
    node = row.get("id")
    victim = row.get("victim")
    if (node is None) == (victim is None):
        raise ScenarioError(f"a {kind} attacker needs exactly one of id and victim")
    if node is not None:
        _int(node, "attacker id")
    if victim is not None and not 0 <= _int(victim, "victim") < field_nodes:
        raise ScenarioError(f"victim {victim} is not a node")
    sent = {
        int(sender): {str(name): _int(count, "frame count") for name, count in by_name.items()}
        for sender, by_name in row.get("sent", {}).items()
    }
    return Attacker(kind, node, victim, sent, _frames(row.get("frames"), sent))


def _frames(rows: object, sent: dict[int, dict[str, int]]) -> dict[tuple[int, int, bytes], int]:
    """An attacker's frames, checked against its counts (so none can be left out)."""
    if not isinstance(rows, list):
        raise ScenarioError(
            "an attacker lacks its 'frames' (a scenario made before they were kept)"
        )
    frames: Counter[tuple[int, int, bytes]] = Counter()
    for row in rows:
        if not (isinstance(row, list) and len(row) == 3 and isinstance(row[2], str)):
            raise ScenarioError(f"an attacker's frame must be [ms, id, hex data], got {row!r:.60}")
        try:
            data = bytes.fromhex(row[2])
        except ValueError:
            raise ScenarioError(f"an attacker's frame has bad data {row[2]!r:.40}") from None
        frames[(_int(row[0], "frame time"), _int(row[1], "frame id"), data)] += 1
    total = sum(count for by_name in sent.values() for count in by_name.values())
    if sum(frames.values()) != total:
        raise ScenarioError(f"an attacker lists {sum(frames.values())} frames but counts {total}")
    return dict(frames)


def _mode(document: dict, faults: dict) -> Mode:
    mode = document.get("mode") or {}
    channel = faults.get("channel") or {}
    delay = mode.get("delay_ms")
    late = int(channel.get("jitter_ms", 0))
    if channel.get("reorder", 0):
        late += int(channel.get("reorder_ms", 0))
    if channel.get("duplicate", 0):
        late += 5  # a duplicate follows its original by 1..5 ms
    applied = faults.get("applied") or []
    unknown = [event for event in applied if event.get("kind") not in EVENTS.values()]
    if unknown:
        raise ScenarioError(f"unknown fault kind in {unknown[0]}")
    if (mode.get("runtime") == "sched") != bool(delay):
        raise ScenarioError("the scheduler's runs (and only they) give their delivery delays")
    return Mode(
        bitrates=_bitrates(mode),
        answer_window_ms=_optional_ms(mode, "query_window_ms"),
        hardened=_bool(mode, "hardened"),
        auth=_bool(mode, "auth"),
        delay_ms=_delays(delay) if delay else None,
        lossy=_lost(faults, channel),
        late_ms=late,
        node_faults=bool(applied),
    )


def _delays(delay: object) -> tuple[int, int]:
    """The run's delivery delays (MIN, MAX ms): every window of the checks is cut from
    them, so a scenario that gives none that a run could have had is refused."""
    if not (
        isinstance(delay, list)
        and len(delay) == 2
        and all(type(ms) is int for ms in delay)
        and 1 <= delay[0] <= delay[1]
    ):
        raise ScenarioError(
            f"mode.delay_ms must be [MIN, MAX] ms, 1 <= MIN <= MAX, got {delay!r:.40}"
        )
    return delay[0], delay[1]


def _optional_ms(mode: dict, key: str) -> int | None:
    value = mode.get(key)
    if value is not None and not (type(value) is int and value > 0):
        raise ScenarioError(f"mode.{key} must be a positive number of ms, got {value!r:.40}")
    return value


def _bitrates(mode: dict) -> dict[str, int]:
    rates = mode.get("bitrates", {})
    if not isinstance(rates, dict) or not all(
        rate is None or (type(rate) is int and rate > 0) for rate in rates.values()
    ):
        raise ScenarioError(f"mode.bitrates must map channels to bit/s or null, got {rates!r:.60}")
    return {channel: rate for channel, rate in rates.items() if rate is not None}


def _lost(faults: dict, channel: dict) -> bool:
    """Whether any delivery was lost: a lossy channel that lost nothing (a short run) is
    as good as a perfect one, and losses without a lossy channel are a contradiction."""
    lost = faults.get("deliveries_lost", 0)
    if not isinstance(lost, int) or isinstance(lost, bool) or lost < 0:
        raise ScenarioError(f"faults.deliveries_lost must be a count, got {lost!r}")
    if lost and not (channel.get("loss", 0) or channel.get("burst_enter", 0)):
        raise ScenarioError(f"{lost} deliveries lost on a channel that loses none")
    return lost > 0


def _bool(mode: dict, key: str) -> bool:
    value = mode.get(key)
    if not isinstance(value, bool):
        raise ScenarioError(f"mode.{key} must be true or false, got {value!r}")
    return value
