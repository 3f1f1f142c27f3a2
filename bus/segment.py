"""The radio medium split over programs that share one real (or remote) CAN bus.

When the field runs as several programs, each program's medium layer owns one
socket per channel and sets its acceptance filters itself:

``FieldSegment``: the nodes of one program. Its socket on the network channel passes
the senders some local node can hear (grouped into masks where a kernel's filter
limit would be exceeded), the UGV and the plant's ``SIM_RANGE``; inside the program
each frame goes to the local nodes that hear its sender, the UGV's frames to the
local nodes within its range, and local frames go to the bus and to local hearers.

``UgvRadio``: the plant's radio link between the network channel and the UGV's radio
channel. It forwards the frames of the nodes within r_c of the UGV to the UGV and the
UGV's frames to the field, and publishes every change of range as ``SIM_RANGE``
before it forwards anything sent after the change, on the same socket: each segment
hears the new range before the UGV frame that depends on it.

Firmware never sees a ``SIM_*`` frame: medium layers and the plant consume them.
"""

from __future__ import annotations

import heapq
from collections import Counter, deque
from collections.abc import Callable, Collection, Iterable, Mapping

import can

from wsan_nav.bus.factory import BusConfig
from wsan_nav.bus.faults import ChannelFaults, LinkFaults
from wsan_nav.bus.frames import to_frame, to_message
from wsan_nav.bus.medium import drain
from wsan_nav.bus.runtime import ThreadedHal
from wsan_nav.bus.timesync import FUP_ID, SYNC_ID, TimeSlave
from wsan_nav.bus.txretry import TxStats, retry_sends
from wsan_nav.dbc import SENDER_MASK, SIM_SENDER, TYPE_MASK, UGV_ID, load_database
from wsan_nav.firmware.frames import Codec
from wsan_nav.firmware.hal import Frame

#: Linux's CAN_RAW_FILTER_MAX: acceptance filters one SocketCAN socket may carry.
KERNEL_FILTER_LIMIT = 512
_DB = load_database()
SIM_RANGE_ID = _DB.get_message_by_name("SIM_RANGE").frame_id
SIM_ACTUATOR_ID = _DB.get_message_by_name("SIM_ACTUATOR").frame_id
SIM_EVENT_ID = _DB.get_message_by_name("SIM_EVENT").frame_id
FIRST_SIMULATION_TYPE = _DB.get_message_by_name("SIM_EVENT").frame_id


def cover_filters(senders: Collection[int], limit: int = KERNEL_FILTER_LIMIT) -> list[dict]:
    """At most ``limit`` sender-id filters that pass every sender in ``senders``.

    Exact-match filters when they fit; otherwise aligned blocks of 2, 4, 8, ... ids
    (the smallest block size that fits), so some other senders pass too and the
    medium layer must still check senders in software.
    """
    if limit < 1:
        raise ValueError(f"the filter limit must be at least 1, got {limit}")
    ids = sorted(set(senders))
    shift = 0
    while len({sender >> shift for sender in ids}) > limit:
        shift += 1
    mask = SENDER_MASK & ~((1 << shift) - 1)
    blocks = sorted({(sender >> shift) << shift for sender in ids})
    return [{"can_id": block, "can_mask": mask, "extended": True} for block in blocks]


def type_filter(frame_id: int) -> dict:
    """A filter that passes one message type from any sender."""
    return {"can_id": frame_id, "can_mask": TYPE_MASK, "extended": True}


class SegmentHal:
    """The firmware HAL of one node of a ``FieldSegment``.

    With channel faults (``link``), what reaches the node waits in a delay line for
    the time the faults give it (or never arrives); a node switched off (``power``)
    hears nothing, and what was on its way is lost.
    """

    def __init__(
        self,
        segment: FieldSegment,
        node: int,
        clock: Callable[[], int],
        link: LinkFaults | None = None,
    ) -> None:
        self.segment, self.node, self._clock, self.link = segment, node, clock, link
        self.inbox: deque[Frame] = deque()
        self.actuator: int | None = None
        self.powered = True
        self.frames_delivered = 0
        self.frames_missed = 0
        self._pending: list[tuple[int, int, Frame]] = []
        self._arrivals = 0

    def millis(self) -> int:
        return self._clock()

    def arrive(self, frame: Frame) -> None:
        """A frame reaches the node's radio."""
        if not self.powered:
            self.frames_missed += 1
        elif self.link is None:
            self.inbox.append(frame)
        else:
            for due in self.link.deliveries(self._clock(), frame.can_id):
                self._arrivals += 1
                heapq.heappush(self._pending, (due, self._arrivals, frame))

    def next_due(self) -> int | None:
        """When the next frame of the delay line is due, if any."""
        return self._pending[0][0] if self._pending else None

    def has_frames(self) -> bool:
        """True if a frame can be read now."""
        self._release()
        return bool(self.inbox)

    def recv(self) -> Frame | None:
        self._release()
        if self.inbox:
            self.frames_delivered += 1
            return self.inbox.popleft()
        return None

    def _release(self) -> None:
        pending, now = self._pending, self._clock()
        while pending and pending[0][0] <= now:
            self.inbox.append(heapq.heappop(pending)[2])

    def power(self, on: bool) -> None:
        """Switch the node's radio on or off; switching off loses what was on its way
        and switches the actuator off (a crash)."""
        self.powered = on
        if not on:
            self.frames_missed += len(self.inbox) + len(self._pending)
            self.inbox.clear()
            self._pending.clear()
            self.actuator_off()

    def send(self, frame: Frame) -> None:
        self.segment.transmit(self.node, frame)

    def actuator_on(self, frequency: int) -> None:
        self._set(frequency)

    def actuator_off(self) -> None:
        self._set(None)

    def _set(self, frequency: int | None) -> None:
        if frequency != self.actuator:
            self.actuator = frequency
            self.segment.report_actuator(self.node, frequency)


class FieldSegment:
    """The medium layer of a program that runs the nodes ``local`` of a field.

    Its clock is the rehearsal's time base (``time``: a slave of the SYNC/FUP pairs on
    the channel) unless ``clock`` is given; ``faults`` (seeded by ``seed``) are applied
    per receiver, as the in-process medium applies them; ``on_event`` gets the
    ``SIM_EVENT`` node faults the rehearsal's master sends (kind code, node, step).
    Its socket retries a full transmit queue (``bus/txretry.py``), counted in ``tx``
    (the program's, or the segment's own).
    """

    def __init__(
        self,
        config: BusConfig,
        neighbours: Mapping[int, Collection[int]],
        local: Iterable[int],
        clock: Callable[[], int] | None = None,
        filter_limit: int = KERNEL_FILTER_LIMIT,
        faults: ChannelFaults | None = None,
        seed: int = 0,
        on_event: Callable[[dict[str, int]], None] | None = None,
        tx: TxStats | None = None,
    ) -> None:
        self.local = sorted(set(local))
        if not self.local:
            raise ValueError("a segment needs at least one node")
        unknown = [node for node in self.local if node not in neighbours]
        if unknown:
            raise ValueError(f"node {unknown[0]} is not in the deployment")
        local_set = set(self.local)
        self._hearers: dict[int, tuple[int, ...]] = {}  # sender -> local nodes hearing it
        for node in self.local:
            for sender in neighbours[node]:
                self._hearers[sender] = (*self._hearers.get(sender, ()), node)
        external = {sender for sender in self._hearers if sender not in local_set}
        medium_types = (SIM_RANGE_ID, SIM_EVENT_ID, SYNC_ID, FUP_ID)
        self.filters = [
            *cover_filters(external | {UGV_ID}, filter_limit - len(medium_types)),
            *(type_filter(frame_id) for frame_id in medium_types),
        ]
        self.codec = Codec()
        self.time = TimeSlave()
        self.on_event = on_event
        clock = clock or self.time.millis
        faulty = faults is not None and faults.active
        self.hals = {
            node: SegmentHal(self, node, clock, LinkFaults(faults, seed, node) if faulty else None)
            for node in self.local
        }
        self.in_range: set[int] = set()  # local nodes within the UGV's range
        self.ready: set[int] = set()  # local nodes frames reached since ``take_ready``
        self.counters: Counter[str] = Counter()
        self.tx = TxStats() if tx is None else tx
        self.bus = retry_sends(config.open(can_filters=self.filters), self.tx)

    def pump(self) -> int:
        """Hand every frame the socket holds now to the local nodes; how many there were."""
        count = 0
        for message in drain(self.bus):
            self.dispatch(message)
            count += 1
        return count

    def wait(self, timeout_s: float) -> None:
        """Block until the socket has a frame (then dispatch it) or the timeout passes."""
        message = self.bus.recv(timeout=timeout_s)
        if message is not None:
            self.dispatch(message)

    def dispatch(self, message: can.Message) -> None:
        """Deliver one frame from the bus (or count why not)."""
        self.counters["received"] += 1
        if message.is_error_frame or message.is_remote_frame or not message.is_extended_id:
            self.counters["not_a_data_frame"] += 1
            return
        can_id = message.arbitration_id
        if self.time.consume(message):
            self.counters["time_sync"] += 1
            return
        if can_id & TYPE_MASK == SIM_RANGE_ID:
            self._on_range(message)
            return
        if can_id & TYPE_MASK == SIM_EVENT_ID:
            self._on_event(message)
            return
        if can_id & TYPE_MASK >= FIRST_SIMULATION_TYPE:
            self.counters["simulation"] += 1
            return
        sender = can_id & SENDER_MASK
        hearers = self.in_range if sender == UGV_ID else self._hearers.get(sender, ())
        if not hearers:
            self.counters["out_of_range"] += 1  # passed a grouped filter, heard by nobody
            return
        self._deliver(to_frame(message), hearers)

    def transmit(self, node: int, frame: Frame) -> None:
        """A local node sends: to the bus, and to the local nodes in its range (a frame
        the full transmit queue made the segment give up still reaches them: the
        loss is on the wire, counted in ``tx``)."""
        self.bus.send(to_message(frame))
        self.counters["sent"] += 1
        self._deliver(frame, self._hearers.get(node, ()))

    def take_ready(self) -> set[int]:
        """The local nodes that frames reached since the last call."""
        ready, self.ready = self.ready, set()
        return ready

    def _deliver(self, frame: Frame, hearers: Collection[int]) -> None:
        for node in hearers:
            self.hals[node].arrive(frame)
        self.ready.update(hearers)
        self.counters["delivered"] += len(hearers)

    def report_actuator(self, node: int, frequency: int | None) -> None:
        """Tell the plant (``SIM_ACTUATOR``) that a node's actuator switched."""
        frame = self.codec.encode(
            "SIM_ACTUATOR",
            SIM_SENDER,
            Node=node,
            Frequency=frequency or 0,
            On=int(frequency is not None),
        )
        self.bus.send(to_message(frame))

    def _on_event(self, message: can.Message) -> None:
        try:
            signals = self.codec.decode(to_frame(message)).signals
        except ValueError:
            self.counters["bad_simulation_frame"] += 1
            return
        self.counters["node_faults"] += 1
        if self.on_event is not None and signals["Node"] in self.hals:
            self.on_event(signals)

    def _on_range(self, message: can.Message) -> None:
        try:
            decoded = self.codec.decode(to_frame(message))
        except ValueError:
            self.counters["bad_simulation_frame"] += 1
            return
        node = decoded.signals["Node"]
        if decoded.signals["InRange"]:
            if node in self.hals:
                self.in_range.add(node)
        else:
            self.in_range.discard(node)
        self.counters["range_updates"] += 1

    def shutdown(self) -> None:
        """Close the socket."""
        self.bus.shutdown()


class UgvRadio:
    """The plant's radio between the field (network channel) and the UGV (radio channel)."""

    def __init__(
        self,
        network: can.BusABC,
        radio: can.BusABC,
        on_actuator: Callable[[int, int | None], None],
        on_frame: Callable[[can.Message], None] | None = None,
    ) -> None:
        """``on_frame`` sees every frame the UGV gets and every simulation frame but
        ``SIM_ACTUATOR`` (the time, faults: the plant's part of node faults needs them)."""
        self.network, self.radio, self._on_actuator = network, radio, on_actuator
        self._on_frame = on_frame or (lambda message: None)
        self.codec = Codec()
        self.in_range: frozenset[int] = frozenset()
        self.counters: Counter[str] = Counter()

    def set_ugv_in_range(self, nodes: Collection[int]) -> None:
        """The UGV now hears ``nodes``: tell every segment what changed."""
        new = frozenset(nodes)
        for node in sorted(new ^ self.in_range):
            frame = self.codec.encode("SIM_RANGE", SIM_SENDER, Node=node, InRange=int(node in new))
            self.network.send(to_message(frame))
            self.counters["range_updates"] += 1
        self.in_range = new

    def pump(self) -> int:
        """Forward what both sides hold now; how many frames were read."""
        count = 0
        for message in drain(self.network):
            count += 1
            self._from_field(message)
        for message in drain(self.radio):
            count += 1
            if message.arbitration_id & SENDER_MASK == UGV_ID and message.is_extended_id:
                self.network.send(message)
                self.counters["to_field"] += 1
            else:
                self.counters["not_from_ugv"] += 1
        return count

    def _from_field(self, message: can.Message) -> None:
        can_id = message.arbitration_id
        if message.is_error_frame or message.is_remote_frame or not message.is_extended_id:
            self.counters["not_a_data_frame"] += 1
        elif can_id & TYPE_MASK == SIM_ACTUATOR_ID:
            try:
                signals = self.codec.decode(to_frame(message)).signals
            except ValueError:
                self.counters["bad_simulation_frame"] += 1
                return
            frequency = signals["Frequency"] if signals["On"] else None
            self._on_actuator(signals["Node"], frequency)
            self.counters["actuator_updates"] += 1
        elif can_id & TYPE_MASK >= FIRST_SIMULATION_TYPE or can_id & SENDER_MASK == UGV_ID:
            if can_id & TYPE_MASK >= FIRST_SIMULATION_TYPE:
                self._on_frame(message)
            self.counters["ignored"] += 1  # our own range updates and forwards
        elif can_id & SENDER_MASK in self.in_range:
            self.radio.send(message)
            self._on_frame(message)
            self.counters["to_ugv"] += 1
        else:
            self.counters["out_of_range"] += 1


class RadioHal(ThreadedHal):
    """The HAL of a device with a radio of its own in a rehearsal (the UGV, an attacker
    next to its victim): its clock is the rehearsal's time base (``time``, fed by the
    SYNC/FUP frames this HAL takes off the bus before the firmware could see them), and
    what it receives passes its receiver's channel faults (``link``)."""

    def __init__(self, bus: can.BusABC, time: TimeSlave, link: LinkFaults | None = None) -> None:
        super().__init__(bus, time.millis, link)
        self.time = time

    def wait_for_time(self, timeout_s: float) -> None:
        """Listen (and hear nothing but the time) until the first SYNC/FUP pair."""
        self.wait(timeout_s)
        self.discard()

    def _consumed(self, message: can.Message) -> bool:
        return self.time.consume(message)
