"""Algorithm 2 end to end: levels, then each UGV from its start to a target."""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import can
import numpy as np

from wsan_nav.bus.factory import BusConfig
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.bus.medium import drain
from wsan_nav.bus.trace import INTERNAL
from wsan_nav.bus.wire import UNTIMED, Bitrates
from wsan_nav.dbc.protocol import ugv_ids
from wsan_nav.tools.faults import FaultInjector, NodeFault, delivery_counters
from wsan_nav.tools.levels import (
    LevelsResult,
    assign_levels,
    field_network,
    levels_result,
    levels_stage,
)
from wsan_nav.tools.metrics import Field, path_metrics, triplet_rows
from wsan_nav.tools.network import Network, wire_reports
from wsan_nav.tools.params import NavigationParams
from wsan_nav.tools.progress import NO_PROGRESS, Probe, Progress
from wsan_nav.tools.security import Attack
from wsan_nav.tools.timing import TIMING
from wsan_nav.ugv.adc import ParamError, frames_per_set
from wsan_nav.ugv.controller.controller import ControllerConfig, Outcome, UgvController
from wsan_nav.ugv.controller.recovery import ids_wait_ms
from wsan_nav.ugv.plant.deployment import Deployment
from wsan_nav.ugv.plant.physics import ActuatorPhysics, ListenerArray
from wsan_nav.ugv.plant.world import Actuators, AdcFrontEnd, Drive, Plant

if TYPE_CHECKING:
    from wsan_nav.tools.view.live import LiveView


@dataclass
class NavigationResult:
    """What ``wsan navigate`` reports (see ``summary`` for the JSON keys)."""

    reached: bool
    outcome: str
    phases: int
    steps: int
    distance: float
    shortest: float
    R: float | None
    straight: float
    lemma1_violations: int
    lemma1_checked: int
    lemma1_field_violations: int  # at the continuous minimum of the actuators really on
    lemma1_field_checked: int  # minima whose triplet was exactly on
    phases_not_fully_on: int  # minima with a member off or another actuator on
    frames: int
    deliveries: int
    frames_by_type: dict[str, int]
    alg2_messages_per_node: dict[str, float]
    frequency_conflicts: int
    actuators_on_at_end: int
    hijacked: bool
    zero_readings: int
    saturated_readings: int
    start: tuple[float, float]
    end: tuple[float, float]
    target: int | None
    wall_s: float
    mission_ms: int  # emulated time from the UGV's first request to its last decision
    levels: LevelsResult = field(repr=False)
    path: list[tuple[float, float]] = field(repr=False)
    minima: list[dict] = field(repr=False)
    triplets: list[dict] = field(repr=False)
    params: dict = field(repr=False)
    faults: dict = field(default_factory=dict, repr=False)
    final_levels: LevelsResult | None = field(default=None, repr=False)  # after navigation
    ugv_sent: dict[str, int] = field(default_factory=dict, repr=False)  # the controller's
    adc_frames: int = 0  # ADC_SAMPLE frames the listener ADC published
    end_ms: int = 0  # the emulated (or wall) clock when the run ended
    never_applied: list[str] = field(default_factory=list)  # planned faults: after the end
    ugvs: list[dict] = field(default_factory=list, repr=False)  # every UGV: ugv_row + path
    bus: dict[str, dict] = field(default_factory=dict)  # bit-timed channels: load, queueing

    def summary(self) -> dict:
        """The JSON object of ``--json``."""
        keys = (
            "reached outcome phases steps distance shortest R straight lemma1_violations "
            "deliveries lemma1_checked lemma1_field_violations lemma1_field_checked "
            "phases_not_fully_on frames frames_by_type alg2_messages_per_node "
            "frequency_conflicts "
            "actuators_on_at_end hijacked "
            "zero_readings saturated_readings start end target wall_s mission_ms never_applied bus"
        ).split()
        data = {key: getattr(self, key) for key in keys}
        data["levels_match_bfs"] = self.levels.levels_match_bfs
        data["levels_wall_s"] = self.levels.wall_s
        data["nodes"] = self.levels.nodes
        data["density"] = self.levels.density
        data["ugvs"] = [  # every UGV, the first one too (whose path the keys above are)
            {key: value for key, value in row.items() if key not in ("path", "triplets")}
            for row in self.ugvs
        ]
        return data


def default_start(
    deployment: Deployment,
    levels: list[int | None],
    away_from: Sequence[tuple[float, float]] = (),
) -> tuple[float, float]:
    """A point near the outer boundary, within r_c of a node that can reach a target:
    the boundary node farthest from the targets (and from the points ``away_from``:
    the starts of the UGVs before), moved toward its nearest edge."""
    positions, rc = deployment.positions, deployment.rc
    width, height = deployment.width, deployment.height
    edge_gap = np.minimum.reduce(
        [positions[:, 0], width - positions[:, 0], positions[:, 1], height - positions[:, 1]]
    )
    far = [positions[list(deployment.targets)], *(np.array([p]) for p in away_from)]
    to_nearest = np.min(
        np.linalg.norm(positions[:, None] - np.concatenate(far)[None], axis=2), axis=1
    )
    reachable = np.array([level is not None for level in levels])
    if not reachable.any():
        reachable[:] = True
    near_edge = reachable & (edge_gap <= rc)
    candidates = near_edge if near_edge.any() else reachable
    node = int(np.flatnonzero(candidates)[np.argmax(to_nearest[candidates])])
    x, y = positions[node]
    gaps = {(0.0, y): x, (width, y): width - x, (x, 0.0): y, (x, height): height - y}
    edge_point, gap = min(gaps.items(), key=lambda item: item[1])
    if gap == 0:
        return float(x), float(y)
    fraction = min(1.0, 0.9 * rc / gap)
    return (
        float(x + (edge_point[0] - x) * fraction),
        float(y + (edge_point[1] - y) * fraction),
    )


def starts_of(
    params: NavigationParams, deployment: Deployment, levels: list[int | None]
) -> list[tuple[float, float]]:
    """Every UGV's start: the given ones, the rest chosen by ``default_start`` away
    from the starts before them."""
    starts = [params.start or default_start(deployment, levels)]
    starts += [tuple(point) for point in params.other_starts]
    while len(starts) < params.ugvs:
        starts.append(default_start(deployment, levels, starts))
    return starts


@dataclass
class UgvRun:
    """One UGV of a mission: its id, plant, devices and start."""

    ugv_id: int
    plant: Plant
    controller: UgvController
    adc: AdcFrontEnd
    start: tuple[float, float]


def controller_config(
    params: NavigationParams, runtime: str, seed: int, hardened: bool = False, late_ms: int = 0
) -> ControllerConfig:
    """Controller timing for a runtime (its ``TIMING``);
    ``late_ms``: how late the channel may deliver beyond that, which every wait for an
    answer allows for (a request and its reply: twice; B's query on top: three times)."""
    timing = TIMING[runtime]
    return ControllerConfig(
        listeners=params.listeners,
        adc=params.adc,
        beacon=params.beacon,
        stepping=params.stepping,
        rho=params.rho,
        step=params.drive_step,
        tolerance=params.tolerance or params.rho / 100,
        ugvs=params.ugvs,
        seed=seed,
        hardened=hardened,
        reply_window_ms=timing.reply_window_ms + 2 * late_ms,
        ids_timeout_ms=timing.ids_timeout_ms + 3 * late_ms,
        actuation_settle_ms=timing.actuation_settle_ms + late_ms,
        stale_ms=timing.lease_ms + timing.hop_ms + 2 * late_ms,
    )


def run_navigation(
    deployment: Deployment,
    bus_config: BusConfig,
    runtime: str = "sched",
    seed: int = 1,
    params: NavigationParams | None = None,
    trace_path: str | Path | None = None,
    faults: ChannelFaults | None = None,
    node_faults: list[NodeFault] | None = None,
    hardened: bool = False,
    attacks: list[Attack] | None = None,
    auth: bool = False,
    bitrates: Bitrates = UNTIMED,
    view: LiveView | None = None,
    progress: Progress = NO_PROGRESS,
) -> NavigationResult:
    """Algorithm 1, then Algorithm 2 until B is a target (or the UGV is stuck), for
    every UGV of ``params`` at once (``progress`` is told the stages).

    With ``trace_path``, every frame of both channels is recorded there (and ``view``
    sees them as they come: ``wsan navigate --watch``); ``faults``
    and ``node_faults`` inject channel and node faults (``hardened``: the protocol
    hardening of the nodes). Faults at a step count the first UGV's steps. With
    ``bitrates``, those channels are bit-timed (``bus/wire.py``) and ``result.bus``
    reports their load and queueing delays.
    """
    params = params or NavigationParams()
    if trace_path is not None and params.ugvs > 1:
        raise ParamError("ugvs", "a trace holds one UGV's internal channel: trace one UGV")
    faults = faults or ChannelFaults()
    late_ms = faults.extra_delay_ms
    node_faults = list(node_faults or [])
    progress.stage(f"building the field ({len(deployment.positions)} nodes)")
    network, injector = field_network(
        deployment,
        bus_config,
        runtime,
        seed,
        faults,
        [f for f in node_faults if f.at_step is None]
        + [f for f in node_faults if f.at_step is not None],
        list(attacks or []),
        hardened=hardened,
        auth=auth,
        trace_path=trace_path,
        ugvs=ugv_ids()[: params.ugvs],
        bitrates=bitrates,
        view=view,
    )
    internal = []
    try:
        progress.stage(*levels_stage(network))
        finished, reason, levels_wall = assign_levels(network)
        progress.stage("checking the levels against BFS")
        levels = levels_result(network, finished, reason, levels_wall, runtime, seed)
        actuators = _wire_actuators(network)
        runs = [
            _attach_ugv(network, params, runtime, seed, start, internal, late_ms, ugv, actuators)
            for ugv, start in zip(
                ugv_ids()[: params.ugvs], starts_of(params, deployment, levels.levels), strict=True
            )
        ]
        if view is not None:
            view.start_at(runs[0].start)
        _faults_follow(injector, runs[0].controller)
        progress.stage("Algorithm 2: steps", _steps_probe(network, runs))
        began, mission_start = time.perf_counter(), network.runtime.clock()
        network.runtime.run(
            lambda: all(run.controller.finished for run in runs),
            time_limit_ms=network.runtime.clock() + 86_400_000,
        )
        wall_s = levels_wall + time.perf_counter() - began
        mission_ms = network.runtime.clock() - mission_start
        _deliver_in_flight(network, runs, TIMING[runtime].hop_ms + late_ms)
        network.runtime.stop()
        result = _result(network, levels, runs, params, wall_s, mission_ms)
        result.final_levels = levels_result(network, True, "end", 0.0, runtime, seed)
        result.faults = {
            "channel": faults.to_json(),
            **injector.to_json(),
            **delivery_counters(network),
        }
        result.levels.faults = result.faults
        result.never_applied = [str(fault) for fault in injector.never_applied()]
        result.bus = wire_reports(network.runtime, network.runtime.clock())
        network.finish()
        return result
    finally:
        network.shutdown()
        for bus in internal:
            bus.shutdown()


def _steps_probe(network: Network, runs: list[UgvRun]) -> Probe:
    """How far Algorithm 2 has got, for ``Progress``: the UGVs' steps and phases, and
    the emulated clock; read only."""

    def probe() -> tuple[int, str]:
        phases = sum(len(run.controller.phases) for run in runs)
        return sum(run.controller.steps for run in runs), (
            f"phase {phases}, {network.runtime.clock()} ms emulated"
        )

    return probe


def _deliver_in_flight(network: Network, runs: list[UgvRun], hop_ms: int) -> None:
    """After the last decision, the field hears what is still on its way (a jammed or
    blind end's UGV_OFF) and B relays it: two hops; a member that missed the relay goes
    off when B's lease on it runs out. The ADCs sample no more."""
    for run in runs:
        run.adc.halt()
    lease_ms = max(node.config.lease_ms for node in network.nodes.values())
    network.runtime.run(
        lambda: False, time_limit_ms=network.runtime.clock() + 2 * hop_ms + lease_ms
    )


def _faults_follow(injector: FaultInjector, controller: UgvController) -> None:
    """Faults at a step, or naming a triplet's role, follow this UGV (the first)."""
    injector.steps = lambda: controller.steps

    def triplet() -> dict[str, int | None]:
        if not controller.phases:
            return {}
        phase = controller.phases[-1]
        return {"A": phase.a, "B": phase.b, "C": phase.c}

    injector.triplet = triplet


def _wire_actuators(network: Network) -> Actuators:
    """The field's actuators, kept up to date by every node's HAL."""
    actuators = Actuators(network.runtime.clock)
    for node_id, hal in network.hals.items():
        hal.on_actuator = lambda frequency, node_id=node_id: actuators.changed(node_id, frequency)
        if hal.actuator is not None:
            actuators.changed(node_id, hal.actuator)
    return actuators


def _attach_ugv(
    network: Network,
    params: NavigationParams,
    runtime: str,
    seed: int,
    start: tuple[float, float],
    buses: list[can.BusABC],
    late_ms: int,
    ugv: int,
    actuators: Actuators,
) -> UgvRun:
    """Build one UGV: its plant, its internal channel (the buses go in ``buses``) and
    its three devices: controller, ADC front end, drive."""
    deployment, medium, rt = network.deployment, network.medium, network.runtime
    physics = ActuatorPhysics(params.a, params.m, params.ra or 2.0 * deployment.rc)
    listeners = ListenerArray(params.listeners, params.rho)
    radio = medium.ugv_buses[ugv]
    for _ in drain(radio):
        pass  # the UGV's radio was off during Algorithm 1: it heard nothing

    def set_radio_range(nodes) -> None:
        rt.flush()  # frames sent before the move are heard with the old range
        medium.set_ugv_in_range(nodes, ugv)

    step = params.drive_step
    plant = Plant(deployment, physics, listeners, start, step, set_radio_range, actuators, ugv)
    index = ugv_ids().index(ugv)
    suffix = f"{index + 1}" if index else ""  # the first UGV's devices: as with one UGV
    channel = (params.ugv_channel or f"{medium.config.channel}-ugv") + suffix
    internal = medium.config.with_channel(channel)
    opened = [internal.open() for _ in range(3)]
    buses.extend(opened)
    controller_bus, adc_bus, drive_bus = opened
    for recorder in network.recorders:
        recorder.tap(internal.open(), INTERNAL)
    codec = network.codec
    net_hal = rt.hal(radio, f"ugv{suffix}", "network")
    group = f"internal{suffix}"  # a UGV's own channel: its own wire when bit-timed
    controller_hal = rt.hal(controller_bus, f"ugv{suffix}-internal", group)
    legit = [network.nodes[n] for n in network.nodes if n not in network.hostile]
    hardened = any(n.config.hardened for n in legit)
    config = controller_config(params, runtime, seed, hardened, late_ms)
    config = replace(config, auth_key=legit[0].config.auth_key, ugv_id=ugv)
    controller = UgvController(net_hal, controller_hal, codec, config)
    rng = np.random.default_rng([seed, 0xADC] + ([index] if index else []))
    adc_hal = rt.hal(adc_bus, f"adc{suffix}", group)
    period = max(params.adc_period_ms, TIMING[runtime].adc_period_floor_ms)
    adc = AdcFrontEnd(adc_hal, codec, plant, params.adc, period, rng)
    drive_hal = rt.hal(drive_bus, f"drive{suffix}", group)
    drive = Drive(drive_hal, codec, plant)
    rt.add(controller, net_hal, controller_hal)
    rt.add(adc, adc_hal)
    rt.add(drive, drive_hal)
    network.extra_hals.extend((net_hal, controller_hal, adc_hal, drive_hal))
    return UgvRun(ugv, plant, controller, adc, start)


def ugv_row(network: Network, run: UgvRun) -> dict:
    """One UGV's part of the result: how it ended, its path metrics, its target."""
    deployment, controller = network.deployment, run.controller
    physics = run.plant.physics
    field = Field(run.plant.field.log, run.plant.frequencies, physics.m, controller.config.beacon)
    metrics = path_metrics(run.start, run.plant.path, controller.phases, deployment, field)
    target = controller.final_b
    outcome = mission_outcome(controller, run.plant, network)
    ends = [target] if target is not None else deployment.targets
    return {
        "ugv_id": run.ugv_id,
        "reached": outcome == Outcome.REACHED.value,
        "outcome": outcome,
        "phases": len(controller.phases),
        "steps": controller.steps,
        "distance": metrics.distance,
        "shortest": metrics.shortest,
        "R": metrics.R,
        "straight": min(math.dist(run.start, deployment.positions[t]) for t in ends),
        "lemma1_violations": metrics.lemma1_violations,
        "lemma1_checked": len(metrics.minima),
        "lemma1_field_violations": metrics.field_violations,
        "lemma1_field_checked": metrics.field_checked,
        "phases_not_fully_on": metrics.not_fully_on,
        "start": (float(run.start[0]), float(run.start[1])),
        "end": run.plant.path[-1],
        "target": target,
        "hijacked": target in network.hostile,
        "minima": metrics.minima,
    }


def _result(
    network: Network,
    levels: LevelsResult,
    runs: list[UgvRun],
    params: NavigationParams,
    wall_s: float,
    mission_ms: int,
) -> NavigationResult:
    """The mission's result: the first UGV's path and metrics, every UGV's row, and
    the frames of all of them."""
    deployment, first = network.deployment, runs[0]
    rows = [ugv_row(network, run) for run in runs]
    by_type: Counter[str] = Counter()
    for node in range(network.field_nodes):
        by_type.update(network.sent_by_type(node))
    ugv_sent: Counter[str] = Counter()
    for run in runs:
        ugv_sent.update(run.controller.frames_sent)
    by_type.update(ugv_sent)
    adc_frames = sum(run.adc.sets_published for run in runs) * frames_per_set(params.listeners)
    by_type["ADC_SAMPLE"] += adc_frames
    alg2 = [
        sum(image.algorithm2_frames for image in network.images(node))
        for node in range(network.field_nodes)
    ]
    row = rows[0]
    return NavigationResult(
        reached=all(r["reached"] for r in rows),
        outcome=next((r["outcome"] for r in rows if not r["reached"]), row["outcome"]),
        phases=row["phases"],
        steps=row["steps"],
        distance=row["distance"],
        shortest=row["shortest"],
        R=row["R"],
        straight=row["straight"],
        lemma1_violations=row["lemma1_violations"],
        lemma1_checked=row["lemma1_checked"],
        lemma1_field_violations=row["lemma1_field_violations"],
        lemma1_field_checked=row["lemma1_field_checked"],
        phases_not_fully_on=row["phases_not_fully_on"],
        frames=sum(by_type.values()),
        deliveries=sum(h.frames_delivered for h in [*network.hals.values(), *network.extra_hals]),
        frames_by_type=dict(sorted(by_type.items())),
        alg2_messages_per_node={"mean": sum(alg2) / len(alg2), "max": float(max(alg2))},
        frequency_conflicts=first.plant.frequency_conflicts,
        actuators_on_at_end=len(first.plant.actuators),
        hijacked=any(r["hijacked"] for r in rows),
        zero_readings=sum(run.controller.zero_readings for run in runs),
        saturated_readings=sum(run.controller.saturated_readings for run in runs),
        start=row["start"],
        end=row["end"],
        target=row["target"],
        wall_s=wall_s,
        mission_ms=mission_ms,
        levels=levels,
        ugv_sent=dict(sorted(ugv_sent.items())),
        adc_frames=adc_frames,
        end_ms=network.runtime.clock(),
        path=first.plant.path,
        minima=row["minima"],
        triplets=triplet_rows(first.controller.phases),
        ugvs=[
            {key: value for key, value in r.items() if key != "minima"}
            | {"path": run.plant.path, "triplets": triplet_rows(run.controller.phases)}
            for r, run in zip(rows, runs, strict=True)
        ],
        params=_params_row(params, deployment, levels, first),
    )


def _params_row(
    params: NavigationParams, deployment: Deployment, levels: LevelsResult, first: UgvRun
) -> dict:
    """The parameters the mission ran with, defaults resolved (the scenario's)."""
    return {
        "listeners": params.listeners,
        "rho": params.rho,
        "step": params.drive_step,
        "m": params.m,
        "a": params.a,
        "ra": params.ra or 2.0 * deployment.rc,
        "adc": vars(params.adc),
        "adc_period_ms": params.adc_period_ms,
        "runtime": levels.runtime,
        "seed": levels.seed,
        "ugv_id": first.ugv_id,
        "ugvs": params.ugvs,
        "beacon": params.beacon,
        "stepping": params.stepping,
        "tolerance": params.tolerance or params.rho / 100,
        "controller": controller_limits(first.controller.config),
    }


def controller_limits(config: ControllerConfig) -> dict:
    """The controller's retry and phase limits and its wait for B: what decides when a
    phase or a mission ends."""
    keys = (
        "retries",
        "max_phases",
        "max_steps_per_phase",
        "max_stuck_phases",
        "repeats",
        "max_step",
        "refinements",
    )
    return {**{key: getattr(config, key) for key in keys}, "ids_wait_ms": ids_wait_ms(config)}


#: Outcomes only the mission can tell, beside the controller's own (``Outcome``).
HIJACKED = "hijacked"  # the controller "reached" a B that is an attacker, not a target
NO_NODES = "no_nodes_in_range"  # nobody replied because no node is within r_c of the UGV
UNFINISHED = "unfinished"  # the run ended (time limit) before the controller decided


def mission_outcome(controller: UgvController, plant: Plant, network: Network) -> str:
    """The controller's outcome, told apart with what the world knows: a "target"
    that is an attacker, and whether an unanswered request had anyone to answer it."""
    if controller.outcome is None:
        return UNFINISHED
    if controller.outcome is Outcome.REACHED and controller.final_b in network.hostile:
        return HIJACKED
    if controller.outcome is Outcome.NO_REPLY:
        gone = network.down | network.hostile
        if not [node for node in plant.nodes_in_range() if node not in gone]:
            return NO_NODES
    return controller.outcome.value
