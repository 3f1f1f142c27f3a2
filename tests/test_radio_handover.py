"""``radio``'s hand-over (an RX interrupt that takes each frame as it is sent), and the
scheduler's HALs over it: they take in what python-can's ``recv`` would give them on
stock ``virtual``, where every frame is queued and filtered at ``recv``."""

from __future__ import annotations

import can
import pytest

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.medium import drain
from wsan_nav.bus.runtime import CooperativeScheduler
from wsan_nav.firmware.hal import Frame

INTERFACES = ["virtual", "radio"]
EXACT = 0x1FFFFFFF


def _only(can_id: int, **extra) -> list[dict]:
    return [{"can_id": can_id, "can_mask": EXACT, "extended": True, **extra}]


class _Device:
    """Runs ``work`` at setup; keeps every frame it hears."""

    def __init__(self, hal, work=lambda: None):
        self.hal, self.work, self.heard = hal, work, []

    def setup(self):
        self.work()

    def loop(self):
        while (frame := self.hal.recv()) is not None:
            self.heard.append(frame.can_id)

    def wake_at(self):
        return None


@pytest.mark.parametrize("interface", INTERFACES)
@pytest.mark.parametrize("software", [False, True], ids=["indexed", "software-filtered"])
def test_the_delay_line_takes_what_recv_would(interface, software):
    """Filters changed between a send and the HAL's reading, a remote frame, a device
    off while frames came: the same on radio's hand-over as on virtual's queues."""
    config = resolve_bus_config(interface)
    extra = {"note": "not indexable"} if software else {}
    runtime = CooperativeScheduler(7)
    sender, receiver, late = config.open(), config.open(can_filters=_only(1, **extra)), None
    try:
        out = runtime.hal(sender, "sender")

        def work():
            out.send(Frame(1, b"\x01"))  # routed to the receiver, then refused at reading
            receiver.set_filters(_only(2, **extra))
            out.send(Frame(1, b"\x02"))
            out.send(Frame(2, b"\x03"))
            out.transmit(can.Message(arbitration_id=2, is_remote_frame=True, dlc=1))
            out.send(Frame(3, b"\x04"))

        hal = runtime.hal(receiver, "receiver")
        device = _Device(hal)
        runtime.add(_Device(out, work), out)
        runtime.add(device, hal)
        assert runtime.run(None, 1_000).finished
        assert device.heard == [2]
        assert (hal.frames_delivered, hal.non_data_frames, hal.frames_missed) == (1, 1, 0)

        # frames that reach a device that is off are missed, whenever it is read
        late = config.open(can_filters=_only(4))
        off = runtime.hal(late, "off")
        index = runtime.add(_Device(off), off)
        runtime.power_off(index)
        for data in (b"\x05", b"\x06"):
            out.send(Frame(4, data))
        runtime.flush()
        assert (off.frames_delivered, off.frames_missed) == (0, 2)
    finally:
        for bus in (sender, receiver, late):
            if bus is not None:
                bus.shutdown()


def test_a_bus_hands_over_accepted_frames_and_queues_nothing_for_it():
    config = resolve_bus_config("radio")
    sender = config.open()
    taker, queued = config.open(can_filters=_only(5)), config.open(can_filters=_only(5))
    try:
        handed: list[can.Message] = []
        assert taker.hand_over(handed.append)
        message = can.Message(arbitration_id=5, data=b"\x07")
        sender.send(message)
        sender.send(can.Message(arbitration_id=6, data=b"\x08"))  # refused by the filters
        assert handed == [message] and handed[0] is message, "the sender's own message"
        assert list(drain(taker)) == [] and taker.recv(timeout=0) is None
        copy = queued.recv(timeout=0)
        assert copy is not message and copy.data == message.data, "others still get copies"
        assert taker.hand_over(None)
        sender.send(message)
        assert len(handed) == 1 and [m.data for m in drain(taker)] == [bytearray(b"\x07")]
    finally:
        for bus in (sender, taker, queued):
            bus.shutdown()


def test_a_bounded_rx_queue_is_not_handed_over():
    bus = resolve_bus_config("radio").open(rx_queue_size=4)
    try:
        assert not bus.hand_over(lambda message: None) and bus.rx_handler is None
    finally:
        bus.shutdown()


def test_routing_generation_and_accepts_follow_the_filters():
    config = resolve_bus_config("radio")
    reference = resolve_bus_config("virtual")  # python-can's own filtering, at recv
    bus, sender = config.open(can_filters=_only(9)), reference.open()
    check = reference.open(can_filters=_only(9), receive_own_messages=False)
    try:
        first = bus.routing_generation()
        assert first is not None
        filters = [
            {"can_id": 0x100, "can_mask": 0x700, "extended": False},
            {"can_id": 0x15, "can_mask": 0xFF},
        ]
        bus.set_filters(filters)
        check.set_filters(filters)
        assert bus.routing_generation() not in (None, first)
        ids = [(0x123, False), (0x123, True), (0x215, False), (0x1015, True), (0x9, True)]
        for can_id, extended in ids:
            sender.send(can.Message(arbitration_id=can_id, is_extended_id=extended))
        passed = {(m.arbitration_id, m.is_extended_id) for m in drain(check)}
        assert (
            {i for i in ids if bus.accepts(*i)}
            == passed
            == {(0x123, False), (0x215, False), (0x1015, True)}
        )
        bus.set_filters(_only(9, note="not indexable"))
        assert bus.routing_generation() is None and bus.accepts(9, True)
        assert not bus.accepts(9, False)
    finally:
        for each in (bus, sender, check):
            each.shutdown()
