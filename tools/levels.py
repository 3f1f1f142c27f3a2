"""Algorithm 1 end to end: every node learns its level over CAN frames."""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import networkx as nx

from wsan_nav.bus.delays import DEFAULT_DELAYS
from wsan_nav.bus.factory import BusConfig
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.bus.wire import UNTIMED, Bitrates
from wsan_nav.firmware.node import ALGORITHM_1, INFINITE_LEVEL, NodeConfig
from wsan_nav.tools.faults import FaultInjector, NodeFault, attach, delivery_counters
from wsan_nav.tools.network import (
    Network,
    bitrates_row,
    build_network,
    default_node_config,
    late_ms,
    wire_reports,
)
from wsan_nav.tools.progress import NO_PROGRESS, Probe, Progress
from wsan_nav.tools.security import Attack, deployment_key, install, with_sinkholes
from wsan_nav.ugv.plant.deployment import Deployment, density_of

if TYPE_CHECKING:
    from wsan_nav.tools.view.live import LiveView


def bfs_levels(deployment: Deployment, graph: nx.Graph | None = None) -> dict[int, int]:
    """Reference levels: hop distance to the nearest target (networkx BFS), on the
    deployment's graph or on ``graph`` (e.g. the one that survived failures)."""
    graph = deployment.graph if graph is None else graph
    targets = [t for t in deployment.targets if t in graph]
    levels = {}
    if targets:
        for depth, layer in enumerate(nx.bfs_layers(graph, targets)):
            levels.update((node, depth) for node in layer)
    return levels


@dataclass
class LevelsResult:
    """What ``wsan levels`` reports."""

    nodes: int
    edges: int
    rc: float
    density: float
    targets: list[int]
    runtime: str
    interface: str
    finished: bool
    end_reason: str
    max_level: int | None
    unreachable: int
    broadcasts: int
    messages_per_node: dict[str, float]
    frames: int
    deliveries: int
    dropped: dict[str, int]
    levels_match_bfs: bool
    mismatches: int
    clock_ms: int
    wall_s: float
    seed: int | None
    mode: dict  # hardened, auth, and the scheduler's delivery delays (None: wall clock)
    levels: list[int | None] = field(repr=False)
    node_broadcasts: list[int] = field(repr=False)
    node_sent: list[dict[str, int]] = field(repr=False)  # frames by name, per node
    node_advertised: list[int | None] = field(repr=False)  # the last LEVEL each sent
    attackers: list[dict] = field(default_factory=list)  # kind, where, frames sent
    faults: dict = field(default_factory=dict)
    bus: dict[str, dict] = field(default_factory=dict)  # bit-timed channels: load, queueing

    PER_NODE = ("levels", "node_broadcasts", "node_sent", "node_advertised")

    def summary(self) -> dict:
        """The JSON object of ``--json`` (without the per-node lists)."""
        data = asdict(self)
        for key in self.PER_NODE:
            data.pop(key)
        return data


def assign_levels(network: Network, time_limit_ms: int | None = None) -> tuple[bool, str, float]:
    """Run Algorithm 1 until every level is settled: in the paper's mode until the
    network is quiet; in hardened mode (which never goes quiet: soft state) until no
    level of a running node has changed for the settle time."""
    nodes = list(network.nodes.values())
    settle = max(node.config.settle_ms for node in nodes)
    runtime = network.runtime
    if time_limit_ms is None:
        # long enough to settle, and to settle again after the last planned fault
        time_limit_ms = 100 * settle + 60_000 + max(0, network.last_fault_ms - runtime.clock())
    deadline = runtime.clock() + time_limit_ms
    until = None
    # soft state never goes quiet, nor does an attacker: wait for settled levels instead
    if network.hostile or network.extra_buses or any(node.config.hardened for node in nodes):
        checked = [-1]
        not_before = runtime.clock() + settle  # a fault just now shows up only later

        def settled() -> bool:  # checked once per emulated ms, not per step
            if runtime.clock() == checked[0] or runtime.clock() < not_before:
                return False
            checked[0] = runtime.clock()
            gone = network.down | network.hostile
            return all(network.nodes[n].settled for n in network.nodes if n not in gone)

        until = settled
    start = time.perf_counter()
    outcome = runtime.run(until, deadline)
    wall_s = time.perf_counter() - start
    live = [network.nodes[n] for n in network.nodes if n not in network.down | network.hostile]
    if outcome.finished and not all(node.settled for node in live):
        return False, "quiet, but some levels are not settled", wall_s
    return outcome.finished, outcome.reason, wall_s


def levels_stage(network: Network) -> tuple[str, Probe, int]:
    """Algorithm 1's stage for ``Progress``: how many of the field's nodes have a level
    (a settled count would count the nodes the flood has not reached yet), and the
    emulated clock; read only."""
    hostile = set(network.hostile)
    field = [node for index, node in network.nodes.items() if index not in hostile]

    def probe() -> tuple[int, str]:
        leveled = sum(node.level != INFINITE_LEVEL for node in field)
        return leveled, f"{network.runtime.clock()} ms emulated"

    return "Algorithm 1: nodes with a level", probe, len(field)


def field_network(
    deployment: Deployment,
    bus_config: BusConfig,
    runtime: str,
    seed: int,
    faults: ChannelFaults,
    node_faults: list[NodeFault],
    attacks: list[Attack],
    hardened: bool = False,
    auth: bool = False,
    trace_path: str | Path | None = None,
    node_config: NodeConfig | None = None,
    ugvs: tuple[int, ...] = (),
    bitrates: Bitrates = UNTIMED,
    delays: tuple[int, int] = DEFAULT_DELAYS,
    view: LiveView | None = None,
) -> tuple[Network, FaultInjector]:
    """A mission's field on ``runtime``: a node per sinkhole added, every node flashed
    with the mode's configuration (unless ``node_config`` is given; its waits cover the
    channel's and the delays' lateness), the attackers armed and the node faults
    planned. The caller shuts the network down."""
    deployment, sinkholes = with_sinkholes(deployment, attacks)
    key = deployment_key(seed) if auth else None
    node_config = node_config or default_node_config(
        deployment, runtime, seed, hardened, key, late_ms(faults, delays), max(1, len(ugvs))
    )
    network = build_network(
        deployment,
        bus_config,
        runtime,
        seed,
        node_config,
        ugvs=ugvs,
        trace_path=trace_path,
        faults=faults,
        bitrates=bitrates,
        delays=delays,
        view=view,
    )
    try:
        arm(network, attacks, sinkholes)
        return network, attach(network, node_faults, seed)
    except BaseException:
        network.shutdown()
        raise


def run_levels(
    deployment: Deployment,
    bus_config: BusConfig,
    runtime: str = "sched",
    seed: int = 1,
    node_config: NodeConfig | None = None,
    trace_path: str | Path | None = None,
    faults: ChannelFaults | None = None,
    node_faults: list[NodeFault] | None = None,
    hardened: bool = False,
    attacks: list[Attack] | None = None,
    auth: bool = False,
    bitrates: Bitrates = UNTIMED,
    delays: tuple[int, int] = DEFAULT_DELAYS,
    progress: Progress = NO_PROGRESS,
) -> LevelsResult:
    """Build the network, run Algorithm 1, and check the levels against BFS (of the
    graph that survived, when nodes fail; attackers' nodes are not part of it);
    ``delays``: the scheduler's delivery delays (MIN, MAX ms); ``progress`` is told
    the stages."""
    faults = faults or ChannelFaults()
    progress.stage(f"building the field ({len(deployment.positions)} nodes)")
    network, injector = field_network(
        deployment,
        bus_config,
        runtime,
        seed,
        faults,
        list(node_faults or []),
        list(attacks or []),
        hardened=hardened,
        auth=auth,
        trace_path=trace_path,
        node_config=node_config,
        bitrates=bitrates,
        delays=delays,
    )
    try:
        progress.stage(*levels_stage(network))
        finished, reason, wall_s = assign_levels(network)
        seen = 0
        # faults still to come, or applied while levels were settling: settle again
        while finished and (injector.wake_at() is not None or len(injector.applied) > seen):
            seen = len(injector.applied)
            more = assign_levels(network)
            finished, reason, wall_s = more[0], more[1], wall_s + more[2]
        progress.stage("checking the levels against BFS")
        result = levels_result(network, finished, reason, wall_s, runtime, seed)
        result.faults = {
            "channel": faults.to_json(),
            **injector.to_json(),
            **delivery_counters(network),
        }
        network.finish()
        return result
    finally:
        network.shutdown()


def levels_result(
    network: Network, finished: bool, reason: str, wall_s: float, runtime: str, seed: int | None
) -> LevelsResult:
    """Collect the figures of a finished Algorithm 1 run, over the field's own nodes
    (attackers' nodes are reported apart, in ``attackers``)."""
    deployment = network.deployment
    field_nodes = range(network.field_nodes)
    surviving = network.surviving_graph()
    reference = bfs_levels(deployment, surviving)
    # the field's own graph: a view only when attackers' nodes are to be left out
    field_graph = deployment.graph
    if network.hostile:
        field_graph = field_graph.subgraph(field_nodes)
    firmware = [network.nodes[i] for i in field_nodes]
    levels = [None if fw.level == INFINITE_LEVEL else fw.level for fw in firmware]
    alive = [i for i in field_nodes if i not in network.down]
    mismatches = sum(levels[i] != reference.get(i) for i in alive)
    sent = [network.sent_by_type(i) for i in field_nodes]
    broadcasts = [sum(by_type[name] for name in ALGORITHM_1) for by_type in sent]
    dropped: Counter[str] = Counter()
    for node in field_nodes:
        for image in network.images(node):
            dropped.update(image.dropped)
    finite = [level for level in levels if level is not None]
    legit = firmware[0].config
    return LevelsResult(
        nodes=network.field_nodes,
        edges=field_graph.number_of_edges(),
        rc=deployment.rc,
        density=density_of(network.field_nodes, deployment.width, deployment.height, deployment.rc),
        targets=list(deployment.targets),
        runtime=runtime,
        interface=network.medium.config.interface,
        finished=finished,
        end_reason=reason,
        max_level=max(finite) if finite else None,
        unreachable=network.field_nodes
        - len(reference if surviving is field_graph else bfs_levels(deployment, field_graph)),
        broadcasts=sum(broadcasts),
        messages_per_node={
            "mean": sum(broadcasts) / network.field_nodes,
            "max": float(max(broadcasts)),
        },
        frames=network.frames_sent(),
        deliveries=sum(hal.frames_delivered for hal in network.hals.values()),
        dropped=dict(dropped),
        levels_match_bfs=finished and mismatches == 0,
        mismatches=mismatches,
        clock_ms=network.runtime.clock(),
        wall_s=wall_s,
        seed=seed,
        mode={
            "hardened": legit.hardened,
            "auth": legit.auth_key is not None,
            "delay_ms": list(getattr(network.runtime, "delay_ms", ())) or None,
            "query_window_ms": legit.query_window_ms,  # how long B waits for answers
            **bitrates_row(network),
        },
        levels=levels,
        node_broadcasts=broadcasts,
        node_sent=[dict(sorted(by_type.items())) for by_type in sent],
        node_advertised=[network.advertised(i) for i in field_nodes],
        attackers=attacker_rows(network),
        bus=wire_reports(network.runtime, network.runtime.clock()),
    )


def arm(network: Network, attacks: list[Attack], sinkholes: list[int]) -> None:
    """Install the attackers and remember which attack each device is (sinkholes come
    first, in the order of ``sinkholes``, then the other attacks in order)."""
    devices = install(network, attacks, sinkholes)
    ordered = [a for a in attacks if a.kind == "sinkhole"] + [
        a for a in attacks if a.kind != "sinkhole"
    ]
    nodes = [*sinkholes, *[None] * (len(attacks) - len(sinkholes))]
    network.attackers = list(zip(ordered, devices, nodes, strict=True))


def attacker_rows(network: Network) -> list[dict]:
    """Each attacker for the scenario (``attacker_row``)."""
    positions = network.deployment.positions
    return [attacker_row(a, device, node, positions) for a, device, node in network.attackers]


def attacker_row(attack: Attack, device, node: int | None, positions) -> dict:
    """One attacker for the scenario: its kind, where it is (its own node, or the
    victim it sits next to) and what it sent, by claimed sender and message name."""
    row: dict = {"kind": attack.kind}
    if node is None:
        row["victim"] = attack.victim
    else:
        x, y = positions[node]
        row.update(id=node, x=float(x), y=float(y))
    sent: dict[str, dict[str, int]] = {}
    for (sender, name), count in sorted(device.sent.items()):
        sent.setdefault(str(sender), {})[name] = count
    row["sent"] = sent
    row["frames"] = [[ms, frame.can_id, frame.data.hex()] for ms, frame in device.log]
    return row
