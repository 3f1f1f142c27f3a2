"""Assemble a network: deployment -> radio medium -> runtime -> node firmware."""

from __future__ import annotations

from dataclasses import dataclass, field

from bus.factory import BusConfig
from bus.medium import RadioMedium
from bus.runtime import BusHal, CooperativeScheduler, ThreadedRuntime
from bus.trace import NETWORK, TraceRecorder
from firmware.frames import Codec
from firmware.node import NodeConfig, NodeFirmware
from ugv.plant.deployment import Deployment

RUNTIMES = ("sched", "threads")


@dataclass
class Network:
    """Everything one emulated mission runs on."""

    deployment: Deployment
    medium: RadioMedium
    runtime: CooperativeScheduler | ThreadedRuntime
    nodes: dict[int, NodeFirmware]
    hals: dict[int, BusHal]
    codec: Codec
    trace: TraceRecorder | None = None
    extra_hals: list[BusHal] = field(default_factory=list)  # the UGV's, once attached

    def shutdown(self) -> None:
        """Stop the runtime, finish the trace and close every bus."""
        self.runtime.stop()
        if self.trace is not None:
            self.trace.close()
        self.medium.shutdown()

    def frames_sent(self) -> int:
        """Frames put on the network channel by the nodes."""
        return sum(hal.frames_sent for hal in self.hals.values())


def make_runtime(kind: str, seed: int, delay_ms: tuple[int, int] = (1, 10)):
    """The runtime named ``kind`` ("sched" or "threads")."""
    if kind == "sched":
        return CooperativeScheduler(seed, delay_ms)
    if kind == "threads":
        return ThreadedRuntime()
    raise ValueError(f"unknown runtime {kind!r}; choose from {', '.join(RUNTIMES)}")


def default_node_config(deployment: Deployment, runtime: str, seed: int = 1) -> NodeConfig:
    """Node tunables for a runtime: on the wall clock a hop takes longer."""
    if runtime == "sched":
        return NodeConfig(d_estimate=deployment.d_estimate(), hop_ms=10, seed=seed)
    return NodeConfig(d_estimate=deployment.d_estimate(), hop_ms=40, query_window_ms=250, seed=seed)


def build_network(
    deployment: Deployment,
    bus_config: BusConfig,
    runtime_kind: str = "sched",
    seed: int = 1,
    node_config: NodeConfig | None = None,
    with_ugv: bool = False,
    trace: TraceRecorder | None = None,
) -> Network:
    """Open one bus per node with range filters and flash every node's firmware.

    With ``trace``, an unfiltered tap on the channel records every frame.
    """
    runtime = make_runtime(runtime_kind, seed)
    node_config = node_config or default_node_config(deployment, runtime_kind, seed)
    medium = RadioMedium(bus_config, deployment.neighbours(), with_ugv=with_ugv)
    codec = Codec(cache_size=1 << 16)
    if trace is not None:
        trace.tap(bus_config.open(), NETWORK)
        runtime.observers.append(trace.poll)
    targets = set(deployment.targets)
    nodes, hals = {}, {}
    for node_id, bus in medium.buses.items():
        hal = runtime.hal(bus, node_id)
        firmware = NodeFirmware(node_id, node_id in targets, hal, codec, node_config)
        runtime.add(firmware, hal)
        nodes[node_id], hals[node_id] = firmware, hal
    return Network(deployment, medium, runtime, nodes, hals, codec, trace)
