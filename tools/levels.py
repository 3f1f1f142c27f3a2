"""Algorithm 1 end to end: every node learns its level over CAN frames."""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import networkx as nx

from bus.factory import BusConfig
from bus.trace import TraceRecorder
from firmware.node import INFINITE_LEVEL, NodeConfig
from tools.network import Network, build_network
from ugv.plant.deployment import Deployment


def bfs_levels(deployment: Deployment) -> dict[int, int]:
    """Reference levels: hop distance to the nearest target (networkx BFS)."""
    levels = {}
    for depth, layer in enumerate(nx.bfs_layers(deployment.graph, list(deployment.targets))):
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
    levels: list[int | None] = field(repr=False)
    node_broadcasts: list[int] = field(repr=False)

    def summary(self) -> dict:
        """The JSON object of ``--json`` (without the per-node lists)."""
        data = asdict(self)
        data.pop("levels")
        data.pop("node_broadcasts")
        return data


def assign_levels(network: Network, time_limit_ms: int | None = None) -> tuple[bool, str, float]:
    """Run Algorithm 1 on a built network until it is quiet and every level settled."""
    nodes = list(network.nodes.values())
    if time_limit_ms is None:
        settle = max(node.config.settle_ms for node in nodes)
        time_limit_ms = 100 * settle + 60_000
    start = time.perf_counter()
    outcome = network.runtime.run(None, time_limit_ms)
    wall_s = time.perf_counter() - start
    if outcome.finished and not all(node.settled for node in nodes):
        return False, "quiet, but some levels are not settled", wall_s
    return outcome.finished, outcome.reason, wall_s


def run_levels(
    deployment: Deployment,
    bus_config: BusConfig,
    runtime: str = "sched",
    seed: int = 1,
    node_config: NodeConfig | None = None,
    trace_path: str | Path | None = None,
) -> LevelsResult:
    """Build the network, run Algorithm 1, and check the levels against BFS."""
    trace = TraceRecorder(trace_path) if trace_path else None
    network = build_network(deployment, bus_config, runtime, seed, node_config, trace=trace)
    try:
        finished, reason, wall_s = assign_levels(network)
        return levels_result(network, finished, reason, wall_s, runtime, seed)
    finally:
        network.shutdown()


def levels_result(
    network: Network, finished: bool, reason: str, wall_s: float, runtime: str, seed: int | None
) -> LevelsResult:
    """Collect the figures of a finished Algorithm 1 run."""
    deployment = network.deployment
    reference = bfs_levels(deployment)
    firmware = [network.nodes[i] for i in range(deployment.n)]
    levels = [None if fw.level == INFINITE_LEVEL else fw.level for fw in firmware]
    mismatches = sum(levels[i] != reference.get(i) for i in range(deployment.n))
    broadcasts = [fw.broadcasts for fw in firmware]
    dropped: Counter[str] = Counter()
    for fw in firmware:
        dropped.update(fw.dropped)
    finite = [level for level in levels if level is not None]
    return LevelsResult(
        nodes=deployment.n,
        edges=deployment.graph.number_of_edges(),
        rc=deployment.rc,
        density=deployment.density,
        targets=list(deployment.targets),
        runtime=runtime,
        interface=network.medium.config.interface,
        finished=finished,
        end_reason=reason,
        max_level=max(finite) if finite else None,
        unreachable=len(deployment.unreachable()),
        broadcasts=sum(broadcasts),
        messages_per_node={
            "mean": sum(broadcasts) / deployment.n,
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
        levels=levels,
        node_broadcasts=broadcasts,
    )
