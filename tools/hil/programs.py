"""The programs of a rehearsal, each on its own python-can buses: the
program-per-segment runtime.

- ``run_master``: the time master (SYNC/FUP) and the node-fault injector;
- ``run_nodes``: the firmware of a range of nodes (a ``FieldSegment``);
- ``run_attackers``: the mission's attackers, on radios of their own;
- ``run_plant``: geometry, actuator physics, the listener ADC feed, the drive and the
  UGV's radio (``UgvRadio``);
- ``run_ugv``: the UGV controller alone, the device under test.

All of them read one mission file (``tools/mission.py``) and run its mode.

Each runs on the wall clock until it is done (the UGV) or told to stop (SIGTERM or
SIGINT), then writes a JSON report. Progress goes to ``status`` one word a line
("ready", "settled"), which is how ``wsan hil`` sequences them.

Every bus a program opens retries a full transmit queue (``bus/txretry.py``); each
report counts the retries (``tx_full_retries``) and the frames given up
(``tx_dropped``), and a program that gave frames up says so on stderr.
"""

from __future__ import annotations

import contextlib
import heapq
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict
from pathlib import Path

import can
import numpy as np

from wsan_nav.bus.factory import BusConfig
from wsan_nav.bus.faults import LinkFaults
from wsan_nav.bus.frames import to_frame, to_message
from wsan_nav.bus.medium import drain, sender_filters
from wsan_nav.bus.runtime import ThreadedHal
from wsan_nav.bus.segment import SIM_EVENT_ID, FieldSegment, RadioHal, UgvRadio, type_filter
from wsan_nav.bus.timesync import FUP_ID, SYNC_ID, TimeMaster, TimeSlave
from wsan_nav.bus.txretry import TxStats, retry_sends
from wsan_nav.dbc import CONTROLLER_ID, NONE_ID, TYPE_MASK, load_database
from wsan_nav.dbc.protocol import plain_of, secured_forms
from wsan_nav.firmware.attacks import Sinkhole
from wsan_nav.firmware.frames import Codec
from wsan_nav.firmware.hal import Frame
from wsan_nav.firmware.node import NodeFirmware
from wsan_nav.tools.faults import EVENT_KINDS, FAULT_KINDS, FaultInjector, sim_event
from wsan_nav.tools.files import write_json
from wsan_nav.tools.levels import attacker_row
from wsan_nav.tools.mission import Mission, field_of, node_config, ugv_config
from wsan_nav.tools.processes import Stopped
from wsan_nav.tools.security import NEXT_TO_VICTIM, attacker_name, heard_by_attacker
from wsan_nav.tools.timing import TIMING, WALL_CLOCK
from wsan_nav.ugv.controller.controller import UgvController
from wsan_nav.ugv.plant.deployment import Deployment
from wsan_nav.ugv.plant.physics import ActuatorPhysics, ListenerArray
from wsan_nav.ugv.plant.world import Actuators, AdcFrontEnd, Drive, Plant

Status = Callable[[str], None]
_DB = load_database()
MOVE_CMD_ID = _DB.get_message_by_name("MOVE_CMD").frame_id
NB_IDS_IDS = tuple(
    _DB.get_message_by_name(name).frame_id for name in ("NB_IDS", secured_forms()["NB_IDS"].name)
)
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


def _write(report: Path | None, document: dict, tx: TxStats) -> None:
    """The program's report, with what full transmit queues did to its sends; frames
    it gave up are a loss the rehearsal must not hide: it says so on stderr too."""
    document.update(tx.to_json())
    if tx.dropped:
        print(
            f"wsan {document['program']}: {tx.dropped} frame(s) given up on a full transmit "
            f"queue ({tx.full_retries} retries): they never reached the bus",
            file=sys.stderr,
            flush=True,
        )
    if report is not None:
        write_json(report, document)


def _open(config: BusConfig, tx: TxStats, **overrides) -> can.BusABC:
    """A bus of the program: its sends retry a full transmit queue, counted in ``tx``."""
    return retry_sends(config.open(**overrides), tx)


class _Images:
    """The node images of one program and what faults do to them, as ``Network`` does
    in one process: a crash powers the node off (its actuator too), a reboot flashes a
    fresh image with empty RAM, a removal is a crash the master never reverses."""

    def __init__(self, segment: FieldSegment, targets: set[int], config, codec: Codec) -> None:
        self.segment, self.targets, self.config, self.codec = segment, targets, config, codec
        self.firmware = {node: self._image(node) for node in segment.local}
        self.retired: dict[int, list[NodeFirmware]] = {}
        self.down: set[int] = set()
        self.changed: set[int] = set()  # nodes a fault hit since the superloop looked

    def _image(self, node: int) -> NodeFirmware:
        hal = self.segment.hals[node]
        return NodeFirmware(node, node in self.targets, hal, self.codec, self.config)

    def apply(self, signals: dict[str, int]) -> None:
        """A ``SIM_EVENT`` from the master: the fault it names, on one of our nodes."""
        kind, node = EVENT_KINDS.get(signals["Event"]), signals["Node"]
        if kind is None:
            return
        hal = self.segment.hals[node]
        if node not in self.down:
            self.down.add(node)
            hal.power(False)
        if kind == "reboot":
            self.retired.setdefault(node, []).append(self.firmware[node])
            self.firmware[node] = self._image(node)
            self.down.discard(node)
            hal.power(True)
            self.firmware[node].setup()
        self.changed.add(node)

    def images(self, node: int) -> list[NodeFirmware]:
        return [*self.retired.get(node, ()), self.firmware[node]]

    def row(self, node: int, settled_level: int | None) -> dict:
        """The node's report: levels, and its frames over all its images."""
        images = self.images(node)
        sent: Counter[str] = Counter()
        for image in images:
            sent.update(image.sent_by_type)
        advertised = [i.advertised for i in images if i.advertised is not None]
        return {
            "level": settled_level,
            "final_level": self.firmware[node].level,
            "advertised": advertised[-1] if advertised else None,
            "broadcasts": sum(image.broadcasts for image in images),
            "sent_by_type": dict(sent),
            "received": sum(image.frames_received for image in images),
            "dropped": dict(sum((Counter(image.dropped) for image in images), Counter())),
            "down": node in self.down,
        }


def _link_counters(hals: Iterable) -> dict[str, int]:
    """What the channel faults did to the deliveries of some HALs."""
    links = [hal.link for hal in hals if hal.link is not None]
    return {
        "deliveries_lost": sum(link.lost for link in links),
        "deliveries_duplicated": sum(link.duplicated for link in links),
        "deliveries_reordered": sum(link.reordered for link in links),
        "frames_missed_while_down": sum(getattr(hal, "frames_missed", 0) for hal in hals),
    }


def _wait_for_time(slave_synced: Callable[[], bool], pump: Callable[[], None], stop) -> None:
    """Until the first SYNC/FUP pair arrived (every clock of a rehearsal is the
    master's), or a stop request."""
    while not slave_synced() and not stop.is_set():
        pump()


def run_nodes(
    mission: Mission,
    network: BusConfig,
    nodes: Iterable[int],
    report: Path | None = None,
    status: Status = print,
    hold: Callable[[], None] | None = None,
    stop: threading.Event | None = None,
) -> dict:
    """Run the firmware of ``nodes`` in the mission's mode until stopped; their levels
    and counters. The program's clock is the master's time (it waits for it); channel
    faults act on every delivery to a local node; node faults come from the master.

    ``hold`` (e.g. read a line of stdin) is called between "ready" (the socket is
    open) and power-on, so that every program is listening before the first flood.
    """
    with _stopped_by_signals(stop) as stop:
        field, _ = field_of(mission)
        images: _Images | None = None
        segment = FieldSegment(
            network,
            field.neighbours(),
            nodes,
            faults=mission.channel,
            seed=mission.seed,
            on_event=lambda signals: images.apply(signals) if images else None,
            tx=TxStats(),
        )
        try:
            _wait_for_time(lambda: segment.time.synced, lambda: segment.wait(0.05), stop)
            status("ready")
            if hold is not None:
                hold()
            config = node_config(mission, WALL_CLOCK)
            images = _Images(segment, set(field.targets), config, Codec(cache_size=1 << 16))
            for image in images.firmware.values():
                image.setup()
            stop.looping = True
            settled: dict[int, int] = {}

            def on_settled() -> None:
                settled.update({n: image.level for n, image in images.firmware.items()})
                status("settled")

            _superloop(segment, images, stop, on_settled)
            document = {
                "program": "nodes",
                "filters": len(segment.filters),
                "segment": dict(segment.counters),
                "time_pairs": segment.time.pairs,
                **_link_counters(segment.hals.values()),
                "nodes": {str(n): images.row(n, settled.get(n)) for n in images.firmware},
            }
            _write(report, document, segment.tx)
            return document
        finally:
            segment.shutdown()


def _superloop(
    segment: FieldSegment,
    images: _Images,
    stop: threading.Event,
    on_settled: Callable[[], None],
) -> None:
    """Run each node's ``loop()`` when frames reach it or its timer is due (tickless:
    a heap of wake-up times, so an idle node costs nothing); nap on the socket."""
    planned: dict[int, int] = {}  # node -> the wake-up time its heap entry stands for
    timers: list[tuple[int, int]] = []
    clock, hals = segment.time.millis, segment.hals

    def plan(node: int) -> None:
        if node in images.down:
            planned.pop(node, None)
            return
        times = [t for t in (images.firmware[node].wake_at(), hals[node].next_due()) if t]
        due = min(times) if times else None
        if due is not None and planned.get(node) != due:
            planned[node] = due
            heapq.heappush(timers, (due, node))

    for node in images.firmware:
        plan(node)
    settled, settle_check = False, 0
    while not stop.is_set():
        segment.pump()
        now = clock()
        ready = segment.take_ready() | images.changed
        images.changed = set()
        while timers and timers[0][0] <= now:
            due, node = heapq.heappop(timers)
            if planned.get(node) == due:
                del planned[node]
                ready.add(node)
        for node in sorted(ready):
            if node not in images.down:
                images.firmware[node].loop()
                if hals[node].has_frames():  # more frames than one loop() takes
                    segment.ready.add(node)
            plan(node)
        if not settled and now >= settle_check:
            settle_check = now + SETTLE_CHECK_MS
            if all(image.settled for image in images.firmware.values()):
                settled = True
                on_settled()
        if segment.ready:
            continue
        nap_ms = min(timers[0][0] if timers else now + IDLE_MS, now + IDLE_MS) - clock()
        if nap_ms > 0:
            segment.wait(nap_ms / 1000)


class _StepFaults:
    """The plant's part of the node faults: those at a UGV step. It is the drive's HAL:
    a ``MOVE_CMD`` counts a step, the faults due then are published (``SIM_EVENT``) and
    the move waits until every node they hit has switched its actuator off, so that,
    as in one process, no reading after the step still sees it (at most ``HOLD_MS``)."""

    HOLD_MS = 2000

    def __init__(self, mission: Mission, bus: can.BusABC) -> None:
        self.time = TimeSlave()  # faults are stamped with the rehearsal's time
        self.clock, self.roles, self.codec = self.time.millis, _Roles(), Codec()
        self.field = _MasterField(field_of(mission)[0])
        at_steps = [fault for fault in mission.faults if fault.at_step is not None]

        def publish(kind: str, node: int, now: int, step: int) -> None:
            bus.send(to_message(sim_event(self.codec, kind, node, step)))

        self.injector = FaultInjector(self.field, at_steps, mission.seed, self.clock, publish)
        self.injector.steps = lambda: self.roles.steps
        self.injector.triplet = lambda: self.roles.triplet
        self.hal: ThreadedHal | None = None
        self.plant: Plant | None = None
        self.held = 0
        self._move: Frame | None = None
        self._hit: set[int] = set()
        self._until = 0

    def heard(self, message: can.Message) -> None:
        """A frame the UGV gets (its triplet), the time, or a fault the master applied."""
        if self.time.consume(message):
            return
        if message.arbitration_id & TYPE_MASK != SIM_EVENT_ID:
            self.roles.heard_radio(message)
            return
        try:
            signals = self.codec.decode(to_frame(message)).signals
        except ValueError:
            return
        kind = EVENT_KINDS.get(signals["Event"])
        if kind is not None:  # the master's (or, echoed, our own): the field as it is
            FAULT_KINDS[kind](self.field, signals["Node"])

    # the drive's HAL
    def recv(self) -> Frame | None:
        if self._move is None:
            frame = self.hal.recv()
            if frame is None or frame.can_id & TYPE_MASK != MOVE_CMD_ID:
                return frame
            self.roles.steps += 1
            applied = len(self.injector.applied)
            self.injector()
            self._hit = {entry["node"] for entry in self.injector.applied[applied:]}
            self._move, self._until = frame, self.clock() + self.HOLD_MS
        if self._hit & set(self.plant.actuators) and self.clock() < self._until:
            return None
        if self._hit:
            self.held += 1
        frame, self._move, self._hit = self._move, None, set()
        return frame

    def millis(self) -> int:
        return self.hal.millis()

    def send(self, frame: Frame) -> None:
        self.hal.send(frame)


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
        (deployment, _), params, clock = field_of(mission), mission.params, _Clock()
        buses, tx = [], TxStats()
        try:
            codec = Codec()
            move = CONTROLLER_ID | MOVE_CMD_ID
            for config, filters in (
                (network, None),  # the radio hears the whole field (and SIM_ACTUATOR)
                (radio, None),
                (internal, sender_filters(())),  # the ADC listens to nothing
                (internal, [{"can_id": move, "can_mask": 0x1FFFFFFF, "extended": True}]),  # drive
            ):
                buses.append(_open(config, tx, can_filters=filters))
            net_bus, radio_bus, adc_bus, drive_bus = buses
            physics = ActuatorPhysics(params.a, params.m, params.ra or 2.0 * deployment.rc)
            listeners = ListenerArray(params.listeners, params.rho)
            plant: Plant | None = None
            steps = _StepFaults(mission, net_bus)
            link = UgvRadio(
                net_bus, radio_bus, lambda node, f: plant.actuator_changed(node, f), steps.heard
            )
            plant = Plant(
                deployment,
                physics,
                listeners,
                mission.start,
                params.drive_step,
                link.set_ugv_in_range,
                Actuators(steps.time.millis),  # switches logged on the rehearsal's time
            )
            rng = np.random.default_rng([mission.seed, 0xADC])
            period = max(params.adc_period_ms, TIMING[WALL_CLOCK].adc_period_floor_ms)
            adc = AdcFrontEnd(ThreadedHal(adc_bus, clock), codec, plant, params.adc, period, rng)
            steps.hal, steps.plant = ThreadedHal(drive_bus, clock), plant
            drive = Drive(steps, codec, plant)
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
                "actuator_log": [list(entry) for entry in plant.field.log],
                "adc_sets": adc.sets_published,
                "drive_dropped": dict(drive.dropped),
                "radio": dict(link.counters),
                "moves_held_for_faults": steps.held,
                **steps.injector.to_json(),
            }
            _write(report, document, tx)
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
    """Run the UGV controller in the mission's mode to the end of the mission (or until
    stopped), on the master's time, its receptions through the channel faults."""
    with _stopped_by_signals(stop) as stop:
        buses, tx = [], TxStats()
        try:
            for config in (radio, internal):
                buses.append(_open(config, tx))
            time_base = TimeSlave()
            link = None
            if mission.channel.active:
                link = LinkFaults(mission.channel, mission.seed, "ugv")
            net_hal = RadioHal(buses[0], time_base, link)
            internal_hal = ThreadedHal(buses[1], time_base.millis)
            # the UGV's radio was off until now: it hears nothing but the time
            _wait_for_time(lambda: time_base.synced, lambda: net_hal.wait_for_time(0.05), stop)
            controller = UgvController(
                net_hal, internal_hal, Codec(), ugv_config(mission, WALL_CLOCK)
            )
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
                **_link_counters([net_hal]),
            }
            _write(report, document, tx)
            return document
        finally:
            for bus in buses:
                bus.shutdown()


class _MasterField:
    """The master's view of the field for the fault injector: which nodes are down;
    the node programs apply each fault when its ``SIM_EVENT`` arrives. Its nodes are
    every node of the field, sinkholes too, as the in-process network's are."""

    def __init__(self, deployment: Deployment) -> None:
        self.deployment, self.nodes = deployment, range(deployment.n)
        self.down: set[int] = set()
        self.removed: set[int] = set()

    def crash(self, node: int) -> None:
        self.down.add(node)

    def reboot(self, node: int) -> None:
        self.down.discard(node)


class _Roles:
    """The UGV's steps (its ``MOVE_CMD`` frames) and its current triplet (the last
    ``NB_IDS`` it heard, plain or secured): what faults at a step and on a role need."""

    def __init__(self) -> None:
        self.codec = Codec()
        self.steps = 0
        self.triplet: dict[str, int | None] = {}
        self._phase = -1

    def heard_internal(self, message: can.Message) -> None:
        if message.arbitration_id & TYPE_MASK == MOVE_CMD_ID:
            self.steps += 1

    def heard_radio(self, message: can.Message) -> None:
        try:
            decoded = self.codec.decode(to_frame(message))
        except ValueError:
            return
        if plain_of().get(decoded.name, decoded.name) != "NB_IDS":
            return
        signals = decoded.signals
        if signals["Phase"] >= self._phase:
            self._phase = signals["Phase"]
            named = {"A": signals["NodeA"], "B": decoded.sender, "C": signals["NodeC"]}
            self.triplet = {role: None if n == NONE_ID else n for role, n in named.items()}


def _injector(
    mission: Mission, master: TimeMaster, bus: can.BusABC, roles: _Roles
) -> FaultInjector:
    """The mission's node faults on the master's time, each published on ``bus``."""
    codec, (field, _) = Codec(), field_of(mission)

    def publish(kind: str, node: int, now: int, step: int) -> None:
        bus.send(to_message(sim_event(codec, kind, node, step)))

    plan = [fault for fault in mission.faults if fault.at_ms is not None]  # at a step: the plant's
    injector = FaultInjector(_MasterField(field), plan, mission.seed, master.millis, publish)
    injector.steps, injector.triplet = lambda: roles.steps, lambda: roles.triplet
    return injector


def _powered(hold: Callable[[], None] | None) -> threading.Event:
    """Set once ``hold`` returns (at once without one): the field's power-on. The
    master's time runs meanwhile, in its loop."""
    powered = threading.Event()
    if hold is None:
        powered.set()
    else:
        threading.Thread(target=lambda: (hold(), powered.set()), daemon=True).start()
    return powered


def run_master(
    mission: Mission,
    network: BusConfig,
    radio: BusConfig,
    internal: BusConfig,
    report: Path | None = None,
    status: Status = print,
    hold: Callable[[], None] | None = None,
    stop: threading.Event | None = None,
) -> dict:
    """The rehearsal's time master (SYNC/FUP on the network and radio channels) and
    the injector of the node faults at a time, counted from power-on (after ``hold``);
    each applied fault is a ``SIM_EVENT`` on the network channel, which the node
    programs obey (faults at a UGV step are the plant's, which holds the move)."""
    with _stopped_by_signals(stop) as stop:
        buses, tx = [], TxStats()
        try:
            listen = (
                (network, sender_filters(())),  # it only sends there
                (radio, [type_filter(frame_id) for frame_id in NB_IDS_IDS]),
                (internal, [type_filter(MOVE_CMD_ID)]),
            )
            for config, filters in listen:
                buses.append(_open(config, tx, can_filters=filters))
            net_bus, radio_bus, internal_bus = buses
            master, roles = TimeMaster([net_bus, radio_bus]), _Roles()
            injector = _injector(mission, master, net_bus, roles)
            powered = _powered(hold)
            status("ready")
            stop.looping, on = True, False
            while not stop.is_set():
                master.poll()
                for message in drain(internal_bus):
                    roles.heard_internal(message)
                for message in drain(radio_bus):
                    roles.heard_radio(message)
                if powered.is_set():
                    if not on:
                        on, injector.origin_ms = True, master.millis()
                    injector()
                time.sleep(IDLE_S / 2)
            document = {
                "program": "master",
                "time_pairs": master.pairs_sent,
                "steps": roles.steps,
                **injector.to_json(),
            }
            _write(report, document, tx)
            return document
        finally:
            for bus in buses:
                bus.shutdown()


def _attacker_radio(
    mission: Mission, network: BusConfig, attack, neighbours, time_base: TimeSlave, tx: TxStats
) -> tuple[can.BusABC, RadioHal]:
    """An attacker's own radio next to its victim: it hears what the in-process one
    hears, and the time; its receptions pass the channel faults of its name."""
    filters = [*sender_filters(heard_by_attacker(attack, neighbours))]
    filters += [type_filter(SYNC_ID), type_filter(FUP_ID)]
    bus = _open(network, tx, can_filters=filters)
    link = None
    if mission.channel.active:
        link = LinkFaults(mission.channel, mission.seed, attacker_name(attack))
    return bus, RadioHal(bus, time_base, link)


def run_attackers(
    mission: Mission,
    network: BusConfig,
    report: Path | None = None,
    status: Status = print,
    hold: Callable[[], None] | None = None,
    stop: threading.Event | None = None,
) -> dict:
    """The mission's attackers, as in one process: each sinkhole a node of its own (a
    segment of their own), each other attacker a radio next to its victim that hears
    what the victim hears; all on the master's time, through the channel faults."""
    with _stopped_by_signals(stop) as stop:
        field, sinkholes = field_of(mission)
        neighbours, codec, tx = field.neighbours(), Codec(), TxStats()
        segment = None
        if sinkholes:
            segment = FieldSegment(
                network, neighbours, sinkholes, faults=mission.channel, seed=mission.seed, tx=tx
            )
        radios, buses = [], []
        try:
            time_base = segment.time if segment else TimeSlave()
            for attack in (a for a in mission.attacks if a.kind != "sinkhole"):
                bus, hal = _attacker_radio(mission, network, attack, neighbours, time_base, tx)
                buses.append(bus)
                device = NEXT_TO_VICTIM[attack.kind].make(attack, hal, codec, neighbours)
                radios.append((attack, device, hal))
            sync_source = (
                (lambda: segment.wait(0.05))
                if segment
                else (lambda: radios[0][2].wait_for_time(0.05))
            )
            _wait_for_time(lambda: time_base.synced, sync_source, stop)
            status("ready")
            if hold is not None:
                hold()
            holes = [a for a in mission.attacks if a.kind == "sinkhole"]  # in their order
            devices = [
                *(
                    (attack, Sinkhole(node, segment.hals[node], codec), node)
                    for attack, node in zip(holes, sinkholes, strict=True)
                ),
                *((attack, device, None) for attack, device, _ in radios),
            ]
            for _, device, _ in devices:
                device.setup()
            stop.looping = True
            while not stop.is_set():
                if segment is not None:
                    segment.pump()
                for _, device, _ in devices:
                    device.loop()
                time.sleep(IDLE_S)
            hals = [hal for *_, hal in radios] + list(segment.hals.values() if segment else [])
            document = {
                "program": "attackers",
                "attackers": _attacker_rows(mission, devices),
                **_link_counters(hals),
            }
            _write(report, document, tx)
            return document
        finally:
            for bus in buses:
                bus.shutdown()
            if segment is not None:
                segment.shutdown()


def _attacker_rows(mission: Mission, devices: list) -> list[dict]:
    """The scenario's rows of the attackers, in the order ``arm`` lists them."""
    positions = field_of(mission)[0].positions
    return [attacker_row(attack, device, node, positions) for attack, device, node in devices]
