"""Assemble a network: deployment -> radio medium -> runtime -> node firmware."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

from wsan_nav.bus.delays import DEFAULT_DELAYS, delays_text
from wsan_nav.bus.factory import BusConfig
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.bus.medium import RadioMedium
from wsan_nav.bus.runtime import BusHal, CooperativeScheduler, Runtime, ThreadedRuntime
from wsan_nav.bus.trace import INTERNAL, NETWORK, TraceRecorder
from wsan_nav.bus.wire import UNTIMED, Bitrates, Wire
from wsan_nav.dbc import SENDER_MASK, TYPE_MASK, load_database
from wsan_nav.firmware.frames import Codec
from wsan_nav.firmware.node import NodeConfig, NodeFirmware
from wsan_nav.tools.timing import RUNTIMES, TIMING
from wsan_nav.tools.trace.busload import frame_bits
from wsan_nav.ugv.plant.deployment import Deployment

if TYPE_CHECKING:
    from wsan_nav.tools.view.live import LiveView


@dataclass
class Network:
    """Everything one emulated mission runs on."""

    deployment: Deployment
    medium: RadioMedium
    runtime: Runtime
    nodes: dict[int, NodeFirmware]
    hals: dict[int, BusHal]
    codec: Codec
    trace: TraceRecorder | None = None
    view: LiveView | None = None  # a live view tapping the channels as the trace does
    extra_hals: list[BusHal] = field(default_factory=list)  # the UGV's, once attached
    entries: dict[int, int] = field(default_factory=dict)  # node id -> runtime entry
    down: set[int] = field(default_factory=set)  # crashed or removed nodes
    removed: set[int] = field(default_factory=set)  # ... of which removed: never back
    hostile: set[int] = field(default_factory=set)  # attackers' nodes, not of the network
    extra_buses: list = field(default_factory=list)  # attackers' own radios
    last_fault_ms: int = 0  # when the last node fault planned at a time is due
    attackers: list[tuple] = field(default_factory=list)  # (attack, device, its node or None)
    bitrates: Bitrates = UNTIMED  # the bit-timed channels (``bus/wire.py``)
    retired: dict[int, list[NodeFirmware]] = field(default_factory=dict)  # images a
    # reboot replaced, oldest first: what a node sent is what all its images sent

    @property
    def recorders(self) -> list:
        """What taps every channel: the trace and the live view, those there are."""
        return [recorder for recorder in (self.trace, self.view) if recorder is not None]

    @property
    def field_nodes(self) -> int:
        """Nodes of the deployment proper (ids from here up are attackers' nodes)."""
        return self.deployment.n - len(self.hostile)

    def images(self, node: int) -> list[NodeFirmware]:
        """Every firmware image node ``node`` ran, oldest first (more after reboots)."""
        return [*self.retired.get(node, ()), self.nodes[node]]

    def sent_by_type(self, node: int) -> Counter[str]:
        """Frames node ``node`` sent, by message name, over all its images."""
        return sum((image.sent_by_type for image in self.images(node)), Counter())

    def advertised(self, node: int) -> int | None:
        """The level of the last LEVEL frame node ``node`` sent (by any image)."""
        levels = [image.advertised for image in self.images(node) if image.advertised is not None]
        return levels[-1] if levels else None

    def crash(self, node: int) -> None:
        """The node stops (power loss): no loop, no radio, actuator off."""
        if node in self.down:
            return
        self.down.add(node)
        self.hals[node].actuator_off()
        self.runtime.power_off(self.entries[node])

    def reboot(self, node: int) -> None:
        """The node comes back with empty RAM: a fresh firmware image, set up again."""
        old = self.nodes[node]
        self.retired.setdefault(node, []).append(old)
        fresh = NodeFirmware(node, old.is_target, self.hals[node], self.codec, old.config)
        self.nodes[node] = fresh
        self.down.discard(node)
        self.runtime.power_on(self.entries[node], fresh)

    def surviving_graph(self):
        """The unit-disk graph without the nodes that are down (or the attackers'):
        the deployment's own graph when there are none, which callers do not change."""
        gone = self.down | self.hostile
        if not gone:
            return self.deployment.graph
        graph = self.deployment.graph.copy()
        graph.remove_nodes_from(gone)
        return graph

    def finish(self) -> None:
        """The run completed: complete its trace (end record, then into place)."""
        if self.trace is not None:
            self.trace.close()

    def shutdown(self) -> None:
        """Stop the runtime and close every bus; a trace the run did not ``finish()``
        (an error, an interruption) is left as its partial file."""
        self.runtime.stop()
        if self.trace is not None:
            self.trace.abort()
        if self.view is not None:
            self.view.close()
        for bus in self.extra_buses:
            bus.shutdown()
        self.medium.shutdown()

    def frames_sent(self) -> int:
        """Frames put on the network channel by the nodes."""
        return sum(hal.frames_sent for hal in self.hals.values())


def make_runtime(
    kind: str,
    seed: int,
    delay_ms: tuple[int, int] = DEFAULT_DELAYS,
    faults: ChannelFaults | None = None,
    bitrates: Bitrates = UNTIMED,
) -> Runtime:
    """The runtime named ``kind`` ("sched" or "threads"); ``delay_ms`` (MIN, MAX) and
    ``bitrates`` (the channels that are bit-timed, ``bus/wire.py``) model delivery on
    the cooperative scheduler's clock only: the threaded runtime's is the wall clock's."""
    if kind == "sched":
        wires = partial(_wire, bitrates) if bitrates.timed else None
        return CooperativeScheduler(seed, delay_ms, faults, wires)
    if kind == "threads":
        if bitrates.timed:
            raise ValueError("bitrate: a bit-timed bus needs the emulated clock of --runtime sched")
        if delay_ms != DEFAULT_DELAYS:
            raise ValueError(
                f"--delays {delays_text(delay_ms)}: --runtime threads delivers on the wall "
                "clock, with no delay model; delays are --runtime sched's"
            )
        return ThreadedRuntime(seed=seed, faults=faults)
    raise ValueError(f"unknown runtime {kind!r}; choose from {', '.join(RUNTIMES)}")


def _wire(bitrates: Bitrates, group: str) -> Wire | None:
    bitrate = bitrates.of_group(group)
    return None if bitrate is None else Wire(bitrate, frame_bits, lambda can_id: can_id & TYPE_MASK)


def bitrates_row(network: Network) -> dict:
    """``{"bitrates": {"net": ..., "ugv": ...}}`` for a run on a bit-timed bus, else ``{}``
    (a scenario's mode: the verifier then knows frames waited for the bus)."""
    return {"bitrates": network.bitrates.to_json()} if network.bitrates.timed else {}


def wire_reports(runtime: Runtime, end_ms: int) -> dict[str, dict]:
    """Each bit-timed channel's load, queueing delays by message type and the frames it
    never sent (by sender and message: they waited when their sender lost power), by the
    trace's channel names (``net``, ``ugv``; ``ugv2`` for a second UGV)."""
    database = load_database()
    names = {"network": NETWORK, "internal": INTERNAL}

    def name(can_id: int) -> str:
        return database.get_message_by_frame_id(can_id).name

    reports = {}
    for group, wire in sorted(runtime.wires.items()):
        report = wire.report(end_ms, name)
        unsent: dict[str, dict[str, int]] = {}
        for can_id, count in report["unsent"]:
            unsent.setdefault(str(can_id & SENDER_MASK), {})[name(can_id)] = count
        reports[names.get(group, group.replace("internal", INTERNAL))] = report | {"unsent": unsent}
    return reports


def late_ms(faults: ChannelFaults, delays: tuple[int, int] = DEFAULT_DELAYS) -> int:
    """How much later than the clock's ``TIMING`` allows for (a hop of the default
    delays) a delivery may come: the channel's jitter, reordering and duplicates, and
    delivery delays longer than the default ones."""
    return faults.extra_delay_ms + max(0, delays[1] - DEFAULT_DELAYS[1])


def default_node_config(
    deployment: Deployment,
    runtime: str,
    seed: int = 1,
    hardened: bool = False,
    auth_key: bytes | None = None,
    late_ms: int = 0,
    ugvs: int = 1,
) -> NodeConfig:
    """Node tunables for a runtime (its ``TIMING``) and mode;
    ``late_ms``: how late the channel may deliver beyond that (jitter, reordering), so
    that a hop and B's query (a frame there, its answer back) wait for it; ``ugvs``:
    how many UGVs the field serves."""
    timing = TIMING[runtime]
    return NodeConfig(
        d_estimate=deployment.d_estimate(),
        hop_ms=timing.hop_ms + late_ms,
        query_window_ms=timing.query_window_ms + 2 * late_ms,
        lease_ms=timing.lease_ms + late_ms,
        seed=seed,
        hardened=hardened,
        auth_key=auth_key,
        ugvs=ugvs,
    )


def build_network(
    deployment: Deployment,
    bus_config: BusConfig,
    runtime_kind: str = "sched",
    seed: int = 1,
    node_config: NodeConfig | None = None,
    ugvs: tuple[int, ...] = (),
    trace_path: str | Path | None = None,
    faults: ChannelFaults | None = None,
    bitrates: Bitrates = UNTIMED,
    delays: tuple[int, int] = DEFAULT_DELAYS,
    view: LiveView | None = None,
) -> Network:
    """Open one bus per node with range filters and flash every node's firmware.

    With ``trace_path``, an unfiltered tap on the channel records every frame there
    (complete once ``Network.finish()`` is called), and ``view`` sees them too;
    ``delays``: the scheduler's delivery delays (``make_runtime``).
    """
    runtime = make_runtime(runtime_kind, seed, delays, faults, bitrates)
    node_config = node_config or default_node_config(deployment, runtime_kind, seed)
    medium = RadioMedium(bus_config, deployment.neighbours(), ugvs)
    network = Network(deployment, medium, runtime, {}, {}, Codec(cache_size=1 << 16), None)
    network.bitrates = bitrates
    try:
        if trace_path is not None:
            network.trace = TraceRecorder(trace_path)
        network.view = view
        for recorder in network.recorders:
            recorder.tap(bus_config.open(), NETWORK)
            runtime.observers.append(recorder.poll)
        targets = set(deployment.targets)
        for node_id, bus in medium.buses.items():
            hal = runtime.hal(bus, node_id)
            firmware = NodeFirmware(node_id, node_id in targets, hal, network.codec, node_config)
            network.entries[node_id] = runtime.add(firmware, hal)
            network.nodes[node_id], network.hals[node_id] = firmware, hal
    except BaseException:  # a signal while flashing 10,000 nodes: close what is open
        network.shutdown()
        raise
    return network
