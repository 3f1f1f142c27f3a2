"""python-can's bus contract, checked on ``virtual`` (the reference) and on ``radio``.

Modelled on python-can's back-to-back tests (``test/back2back_test.py`` of python-can
4.6.1, ``Back2BackTestCase``: buses on one channel sending to each other, one test
class per interface by subclassing), and extended to what ``radio`` could get wrong
by routing frames at send time instead of copying each into every bus: every receiver
gets its own ``Message`` with its own data buffer, none shared with the sender;
acceptance filters by id, mask and id kind, also changed at run time for frames
already queued; remote and error frames; ``receive_own_messages``,
``preserve_timestamps``, receive timeouts, full queues, shutdown. The assertions are
the same for both interfaces: ``TestRadioContract`` only names another interface.
"""

from __future__ import annotations

import itertools
import threading
import time

import can
import pytest

_channels = itertools.count()

FRAMES = {
    "standard": can.Message(
        is_extended_id=False, arbitration_id=0x100, data=[1, 2, 3, 4, 5, 6, 7, 8]
    ),
    "extended": can.Message(arbitration_id=0x123456, data=[10, 11, 12, 13, 14, 15, 16, 17]),
    "short": can.Message(is_extended_id=False, arbitration_id=0x300, data=[4, 5, 6]),
    "empty": can.Message(arbitration_id=0x1ABCDEF),
    "remote": can.Message(is_extended_id=False, arbitration_id=0x200, is_remote_frame=True, dlc=4),
    "error": can.Message(arbitration_id=0x20000004, is_error_frame=True, data=[0, 0, 0x10]),
}


def _same_frame(received: can.Message, sent: can.Message) -> bool:
    """Equal in everything a bus carries (not the timestamp, direction or channel)."""
    return received.equals(sent, timestamp_delta=None, check_channel=False, check_direction=False)


class TestVirtualContract:
    """The contract on python-can's stock ``virtual`` interface."""

    INTERFACE = "virtual"
    TIMEOUT = 5.0  # frames are queued at once in process; this only bounds a failure
    SETTLE = 0.02  # a receive timeout that finds a queue empty

    @pytest.fixture(autouse=True)
    def _two_buses(self):
        self.channel = f"contract-{self.INTERFACE}-{next(_channels)}"
        self.opened: list[can.BusABC] = []
        self.bus1, self.bus2 = self.open(), self.open()
        yield
        for bus in self.opened:
            bus.shutdown()

    def open(self, **kwargs) -> can.BusABC:
        bus = can.Bus(interface=self.INTERFACE, channel=self.channel, **kwargs)
        self.opened.append(bus)
        return bus

    def received(self, bus: can.BusABC) -> list[can.Message]:
        """Every frame the bus returns until its queue is empty."""
        frames = []
        while (message := bus.recv(self.SETTLE)) is not None:
            frames.append(message)
        return frames

    def test_no_message_arrives_unsent_and_recv_waits_its_timeout(self):
        start = time.monotonic()
        assert self.bus1.recv(0.05) is None
        assert time.monotonic() - start >= 0.04
        assert self.bus1.recv(0) is None

    def test_recv_returns_a_frame_sent_while_it_waits(self):
        sender = threading.Timer(0.05, self.bus2.send, [can.Message(arbitration_id=7)])
        sender.start()
        try:
            message = self.bus1.recv(self.TIMEOUT)
        finally:
            sender.join()
        assert message is not None and message.arbitration_id == 7

    @pytest.mark.parametrize("kind", FRAMES)
    def test_frames_cross_both_ways_unchanged(self, kind):
        sent = FRAMES[kind]
        self.bus1.send(sent)
        got = self.bus2.recv(self.TIMEOUT)
        assert got is not None and _same_frame(got, sent)
        assert got.is_rx and got.channel == self.channel
        assert self.bus1.recv(0) is None  # not its own frame
        self.bus2.send(sent)
        back = self.bus1.recv(self.TIMEOUT)
        assert back is not None and _same_frame(back, sent)

    def test_frames_keep_their_order(self):
        for can_id in range(50):
            self.bus1.send(can.Message(arbitration_id=can_id))
        assert [m.arbitration_id for m in self.received(self.bus2)] == list(range(50))

    def test_timestamps_are_the_receive_time_unless_preserved(self):
        self.bus2.send(can.Message(arbitration_id=1, timestamp=12.5))
        assert self.bus1.recv(self.TIMEOUT).timestamp == pytest.approx(time.time(), abs=5)
        keeper = self.open(preserve_timestamps=True)
        keeper.send(can.Message(arbitration_id=2, timestamp=12.5))
        assert self.bus1.recv(self.TIMEOUT).timestamp == 12.5
        assert self.bus2.recv(self.TIMEOUT).timestamp == 12.5

    def test_every_receiver_gets_its_own_message_and_buffer(self):
        listeners = [self.open() for _ in range(3)]
        own = self.open(receive_own_messages=True)
        sent = can.Message(is_extended_id=False, arbitration_id=0x300, data=[2, 1, 3])
        own.send(sent)
        receivers = [self.bus1, self.bus2, *listeners, own]
        got = [bus.recv(self.TIMEOUT) for bus in receivers]
        assert all(message is not None and _same_frame(message, sent) for message in got)
        assert [message.is_rx for message in got] == [True] * (len(receivers) - 1) + [False]
        messages = {id(message) for message in got} | {id(sent)}
        buffers = {id(message.data) for message in got} | {id(sent.data)}
        assert len(messages) == len(buffers) == len(receivers) + 1
        assert all(isinstance(message.data, bytearray) for message in got)  # python-can's type
        got[0].data[0] = 4  # as back2back_test's test_unique_message_instances does
        assert [message.data[0] for message in got] == [4] + [2] * (len(receivers) - 1)
        assert sent.data[0] == 2

    def test_changing_the_sent_message_changes_no_received_one(self):
        sent = can.Message(arbitration_id=0x55, data=[1, 2, 3])
        self.bus1.send(sent)
        sent.data[0], sent.arbitration_id = 9, 0x66
        self.bus1.send(sent)
        first, second = self.bus2.recv(self.TIMEOUT), self.bus2.recv(self.TIMEOUT)
        assert (first.arbitration_id, bytes(first.data)) == (0x55, b"\x01\x02\x03")
        assert (second.arbitration_id, bytes(second.data)) == (0x66, b"\x09\x02\x03")

    def test_filters_select_by_id_mask_and_id_kind(self):
        exact = self.open(can_filters=[{"can_id": 0x105, "can_mask": 0x1FFFFFFF, "extended": True}])
        masked = self.open(can_filters=[{"can_id": 0x7, "can_mask": 0xF}])  # both id kinds
        standard = self.open(can_filters=[{"can_id": 0x7, "can_mask": 0xF, "extended": False}])
        either = self.open(
            can_filters=[{"can_id": 0x105, "can_mask": 0x7FF}, {"can_id": 0x17, "can_mask": 0xFF}]
        )
        sent = [(0x105, True), (0x107, True), (0x007, False), (0x105, False), (0x117, True)]
        for can_id, extended in sent:
            self.bus1.send(can.Message(arbitration_id=can_id, is_extended_id=extended))

        def heard(bus):
            return [(m.arbitration_id, m.is_extended_id) for m in self.received(bus)]

        assert heard(exact) == [(0x105, True)]
        assert heard(masked) == [(0x107, True), (0x007, False), (0x117, True)]
        assert heard(standard) == [(0x007, False)]
        assert heard(either) == [(0x105, True), (0x105, False), (0x117, True)]
        assert heard(self.bus2) == sent

    def test_set_filters_at_run_time_applies_to_queued_frames(self):
        receiver = self.open(can_filters=[{"can_id": 1, "can_mask": 0xFF}])
        self.bus1.send(can.Message(arbitration_id=1))
        receiver.set_filters([{"can_id": 2, "can_mask": 0xFF}])
        self.bus1.send(can.Message(arbitration_id=1))
        self.bus1.send(can.Message(arbitration_id=2))
        assert [m.arbitration_id for m in self.received(receiver)] == [2]
        receiver.set_filters(None)
        self.bus1.send(can.Message(arbitration_id=3))
        assert [m.arbitration_id for m in self.received(receiver)] == [3]

    def test_own_messages_only_when_asked_for(self):
        own = self.open(receive_own_messages=True)
        own.send(can.Message(arbitration_id=9, data=b"\x02"))
        mine = own.recv(self.TIMEOUT)
        assert mine is not None and not mine.is_rx and mine.channel == self.channel
        assert self.bus1.recv(self.TIMEOUT).is_rx
        self.bus1.send(can.Message(arbitration_id=10))
        assert [m.arbitration_id for m in self.received(own)] == [10]
        assert self.received(self.bus1) == []

    def test_own_messages_pass_the_senders_own_filters(self):
        own = self.open(
            receive_own_messages=True,
            can_filters=[{"can_id": 1, "can_mask": 0x7FF, "extended": False}],
        )
        for can_id in (2, 1):
            own.send(can.Message(arbitration_id=can_id, is_extended_id=False))
        assert [m.arbitration_id for m in self.received(own)] == [1]

    def test_concurrent_senders_lose_and_share_nothing(self):
        def send_from(start):
            for can_id in range(start, start + 200):
                self.bus1.send(can.Message(arbitration_id=can_id, data=[can_id & 0xFF]))

        threads = [threading.Thread(target=send_from, args=(base,)) for base in (0, 1000, 2000)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        got = self.received(self.bus2)
        assert sorted(m.arbitration_id for m in got) == [
            can_id for base in (0, 1000, 2000) for can_id in range(base, base + 200)
        ]
        assert all(m.data[0] == m.arbitration_id & 0xFF for m in got)
        assert len({id(m.data) for m in got}) == len(got)

    def test_a_full_receiver_fails_a_send_with_a_zero_timeout(self):
        self.open(rx_queue_size=1)
        self.bus1.send(can.Message(arbitration_id=1))
        with pytest.raises(can.CanOperationError):
            self.bus1.send(can.Message(arbitration_id=2), timeout=0)

    def test_fileno_is_valid_or_not_implemented(self):
        try:
            fileno = self.bus1.fileno()
        except NotImplementedError:
            return
        assert fileno == -1 or fileno > 0

    def test_shutdown_is_idempotent_and_final(self):
        self.bus2.shutdown()
        self.bus2.shutdown()
        self.bus1.send(can.Message(arbitration_id=5))  # nobody left to hear it: fine
        with pytest.raises(can.CanOperationError):
            self.bus2.send(can.Message(arbitration_id=5))
        with pytest.raises(can.CanOperationError):
            self.bus2.recv(0)
        later = self.open()
        self.bus1.send(can.Message(arbitration_id=6))
        assert [m.arbitration_id for m in self.received(later)] == [6]


class TestRadioContract(TestVirtualContract):
    """The same contract on this project's ``radio`` interface."""

    INTERFACE = "radio"
