"""The three programs of a rehearsal, each on its own python-can buses.

- ``run_nodes``: the firmware of a range of nodes (a ``FieldSegment``);
- ``run_plant``: geometry, actuator physics, the listener ADC feed, the drive and the
  UGV's radio (``UgvRadio``);
- ``run_ugv``: the UGV controller alone, the device under test.

Each runs on the wall clock until it is done (the UGV) or told to stop (SIGTERM or
SIGINT), then writes a JSON report. Progress goes to ``status`` one word a line
("ready", "settled"), which is how ``wsan hil`` sequences them.
"""

from __future__ import annotations

import contextlib
import heapq
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict
from pathlib import Path

import numpy as np

from wsan_nav.bus.factory import BusConfig
from wsan_nav.bus.medium import sender_filters
from wsan_nav.bus.runtime import ThreadedHal
from wsan_nav.bus.segment import FieldSegment, UgvRadio
from wsan_nav.dbc import CONTROLLER_ID
from wsan_nav.firmware.frames import Codec
from wsan_nav.firmware.node import NodeFirmware
from wsan_nav.tools.files import write_json
from wsan_nav.tools.mission import Mission
from wsan_nav.tools.navigate import controller_config
from wsan_nav.tools.network import default_node_config
from wsan_nav.tools.processes import Stopped
from wsan_nav.ugv.controller.controller import UgvController
from wsan_nav.ugv.plant.physics import ActuatorPhysics, ListenerArray
from wsan_nav.ugv.plant.world import AdcFrontEnd, Drive, Plant

Status = Callable[[str], None]
IDLE_S = 0.002  # longest nap of a superloop with nothing to do (the plant's and UGV's)
IDLE_MS = 50  # longest nap of the nodes' superloop (stop requests are seen this often)
SETTLE_CHECK_MS = 50  # how often the nodes' superloop asks whether all levels settled


class _Clock:
    """Milliseconds since the program started: the HAL clock."""

    def __init__(self) -> None:
        self._start = time.monotonic()

    def __call__(self) -> int:
        return int((time.monotonic() - self._start) * 1000)


@contextlib.contextmanager
def _stopped_by_signals(stop: threading.Event | None) -> Iterator[threading.Event]:
    """``stop``, or an event that SIGTERM and SIGINT set once the program runs its loop
    (it then ends the loop and writes its report: how ``wsan hil`` releases it). Before
    that (``looping`` not yet set), while it opens its buses, which may block on a
    server that never answers, a signal stops it at once (``Stopped``). The previous
    handlers are back afterwards."""
    if stop is not None or threading.current_thread() is not threading.main_thread():
        yield stop or threading.Event()
        return
    stop = threading.Event()
    stop.looping = False

    def request(number: int, _frame: object) -> None:
        stop.set()
        if not stop.looping:
            raise Stopped(number)

    numbers = (signal.SIGTERM, signal.SIGINT)
    previous = {number: signal.signal(number, request) for number in numbers}
    try:
        yield stop
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


def _write(report: Path | None, document: dict) -> None:
    if report is not None:
        write_json(report, document)


def run_nodes(
    mission: Mission,
    network: BusConfig,
    nodes: Iterable[int],
    report: Path | None = None,
    status: Status = print,
    hold: Callable[[], None] | None = None,
    stop: threading.Event | None = None,
) -> dict:
    """Run the firmware of ``nodes`` until stopped; their levels and counters.

    ``hold`` (e.g. read a line of stdin) is called between "ready" (the socket is
    open) and power-on, so that every program is listening before the first flood.
    """
    with _stopped_by_signals(stop) as stop:
        deployment, clock = mission.deployment, _Clock()
        segment = FieldSegment(network, deployment.neighbours(), nodes, clock)
        try:
            status("ready")
            if hold is not None:
                hold()
            config = default_node_config(deployment, "threads", mission.seed)
            codec, targets = Codec(cache_size=1 << 16), set(deployment.targets)
            firmware = {
                node: NodeFirmware(node, node in targets, segment.hals[node], codec, config)
                for node in segment.local
            }
            for image in firmware.values():
                image.setup()
            stop.looping = True
            _superloop(segment, firmware, clock, stop, lambda: status("settled"))
            document = {
                "program": "nodes",
                "filters": len(segment.filters),
                "segment": dict(segment.counters),
                "nodes": {
                    str(node): {
                        "level": image.level,
                        "advertised": image.advertised,
                        "broadcasts": image.broadcasts,
                        "sent_by_type": dict(image.sent_by_type),
                        "received": image.frames_received,
                        "dropped": dict(image.dropped),
                    }
                    for node, image in firmware.items()
                },
            }
            _write(report, document)
            return document
        finally:
            segment.shutdown()


def _superloop(
    segment: FieldSegment,
    firmware: dict[int, NodeFirmware],
    clock: _Clock,
    stop: threading.Event,
    on_settled: Callable[[], None],
) -> None:
    """Run each node's ``loop()`` when frames reach it or its timer is due (tickless:
    a heap of wake-up times, so an idle node costs nothing); nap on the socket."""
    planned: dict[int, int] = {}  # node -> the wake-up time its heap entry stands for
    timers: list[tuple[int, int]] = []

    def plan(node: int) -> None:
        due = firmware[node].wake_at()
        if due is not None and planned.get(node) != due:
            planned[node] = due
            heapq.heappush(timers, (due, node))

    for node in firmware:
        plan(node)
    settled, settle_check = False, 0
    while not stop.is_set():
        segment.pump()
        now = clock()
        ready = segment.take_ready()
        while timers and timers[0][0] <= now:
            due, node = heapq.heappop(timers)
            if planned.get(node) == due:
                del planned[node]
                ready.add(node)
        for node in sorted(ready):
            firmware[node].loop()
            if segment.hals[node].inbox:  # more frames than one loop() takes
                segment.ready.add(node)
            plan(node)
        if not settled and now >= settle_check:
            settle_check = now + SETTLE_CHECK_MS
            if all(image.settled for image in firmware.values()):
                settled = True
                on_settled()
        if segment.ready:
            continue
        wake = min(timers[0][0] if timers else now + IDLE_MS, now + IDLE_MS)
        if wake > clock():
            segment.wait((wake - clock()) / 1000)


def run_plant(
    mission: Mission,
    network: BusConfig,
    radio: BusConfig,
    internal: BusConfig,
    report: Path | None = None,
    status: Status = print,
    stop: threading.Event | None = None,
) -> dict:
    """Run the world until stopped; the UGV's true path and the plant's counters."""
    with _stopped_by_signals(stop) as stop:
        deployment, params, clock = mission.deployment, mission.params, _Clock()
        buses = []
        try:
            codec = Codec()
            move = CONTROLLER_ID | codec.database.get_message_by_name("MOVE_CMD").frame_id
            for config, filters in (
                (network, None),  # the radio hears the whole field (and SIM_ACTUATOR)
                (radio, None),
                (internal, sender_filters(())),  # the ADC listens to nothing
                (internal, [{"can_id": move, "can_mask": 0x1FFFFFFF, "extended": True}]),  # drive
            ):
                buses.append(config.open(can_filters=filters))
            net_bus, radio_bus, adc_bus, drive_bus = buses
            physics = ActuatorPhysics(params.a, params.m, params.ra or 2.0 * deployment.rc)
            listeners = ListenerArray(params.listeners, params.rho)
            plant: Plant | None = None
            link = UgvRadio(net_bus, radio_bus, lambda node, f: plant.actuator_changed(node, f))
            plant = Plant(
                deployment,
                physics,
                listeners,
                mission.start,
                params.step or params.rho,
                link.set_range,
            )
            rng = np.random.default_rng([mission.seed, 0xADC])
            period = max(params.adc_period_ms, 20)
            adc = AdcFrontEnd(ThreadedHal(adc_bus, clock), codec, plant, params.adc, period, rng)
            drive = Drive(ThreadedHal(drive_bus, clock), codec, plant)
            adc.setup()
            status("ready")
            stop.looping = True
            while not stop.is_set():
                busy = link.pump()
                drive.loop()
                adc.loop()
                if not busy:
                    time.sleep(IDLE_S)
            document = {
                "program": "plant",
                "path": [list(point) for point in plant.path],
                "frequency_conflicts": plant.frequency_conflicts,
                "actuators_on_at_end": len(plant.actuators),
                "adc_sets": adc.sets_published,
                "drive_dropped": dict(drive.dropped),
                "radio": dict(link.counters),
            }
            _write(report, document)
            return document
        finally:
            for bus in buses:
                bus.shutdown()


def run_ugv(
    mission: Mission,
    radio: BusConfig,
    internal: BusConfig,
    report: Path | None = None,
    status: Status = print,
    stop: threading.Event | None = None,
) -> dict:
    """Run the UGV controller to the end of the mission (or until stopped)."""
    with _stopped_by_signals(stop) as stop:
        clock, buses = _Clock(), []
        try:
            for config in (radio, internal):
                buses.append(config.open())
            net_hal, internal_hal = ThreadedHal(buses[0], clock), ThreadedHal(buses[1], clock)
            config = controller_config(mission.params, "threads", mission.seed)
            controller = UgvController(net_hal, internal_hal, Codec(), config)
            status("ready")
            controller.setup()
            stop.looping = True
            while not controller.finished and not stop.is_set():
                controller.loop()
                if net_hal.idle() and internal_hal.idle():
                    net_hal.wait(IDLE_S)
            document = {
                "program": "ugv",
                "outcome": controller.outcome.value if controller.outcome else "unfinished",
                "final_b": controller.final_b,
                "steps": controller.steps,
                "phases": [asdict(record) for record in controller.phases],
                "frames_sent": dict(controller.frames_sent),
                "frames_received": controller.frames_received,
                "dropped": dict(controller.dropped),
            }
            _write(report, document)
            return document
        finally:
            for bus in buses:
                bus.shutdown()
