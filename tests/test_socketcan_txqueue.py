"""A full transmit queue on a real Linux kernel: what really returns ENOBUFS, and that
the programs' retry (``bus/txretry.py``) gets every frame out of a queue that drains.

What the kernel does (measured in ``tools/vcan-vm.sh``'s Debian 6.1 kernel): vcan has
no transmit queue at all. Its qdisc is ``noqueue`` whatever ``txqueuelen`` says (1000
by default; ``ip link set vcan0 txqueuelen 1``, even with the link taken down and up
again, leaves ``noqueue``), and its driver hands every frame back at once, so a
burst of 20 000 frames from one socket, or from two at once, never gets ENOBUFS;
neither does a socket whose ``SO_SNDBUF`` is set to its minimum (4608 bytes: the send
waits for room, it does not fail), nor a ``pfifo limit 1`` qdisc (an empty fifo is
bypassed). What does return ENOBUFS is a qdisc that is full: ``pfifo`` with limit 0
drops every frame it is given, and the kernel's ``can_send`` turns that drop into
ENOBUFS, the error a real controller's queue gives when the bus does not drain. So
these tests make the queue full with a ``pfifo limit 0`` root qdisc on vcan0 and let
it drain by changing the limit (over rtnetlink: a ``tc`` process takes longer than
the retry's bound in the emulated VM), and put vcan0 back as it was afterwards.

They skip themselves where there is no vcan0-vcan2, as ``tests/test_socketcan.py``
does; with ``WSAN_REQUIRE_VCAN=1`` they fail instead. They need CAP_NET_ADMIN (root
in the VM).
"""

from __future__ import annotations

import errno
import os
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from tests.conftest import needs_vcan, require_vcan
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.medium import drain
from wsan_nav.bus.txretry import GIVE_UP_S, TxStats, retry_sends, send_with_retry
from wsan_nav.firmware.frames import Codec

require_vcan()
pytestmark = needs_vcan
CODEC = Codec()
DEVICE = "vcan0"
VCAN0 = resolve_bus_config("socketcan", DEVICE)
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)

# rtnetlink, just enough to set a root qdisc (linux/rtnetlink.h, linux/pkt_sched.h)
RTM_NEWQDISC, RTM_DELQDISC, NLMSG_ERROR = 36, 37, 2
NLM_F_REQUEST, NLM_F_ACK, NLM_F_REPLACE, NLM_F_CREATE = 0x1, 0x4, 0x100, 0x400
TC_H_ROOT, TCA_KIND, TCA_OPTIONS = 0xFFFFFFFF, 1, 2


class _Qdisc:
    """The root qdisc of one interface, set over rtnetlink (microseconds, unlike a
    ``tc`` process)."""

    def __init__(self, device: str) -> None:
        self.ifindex = socket.if_nametoindex(device)
        self.sock = socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, socket.NETLINK_ROUTE)
        self.sock.bind((0, 0))
        self.seq = 0

    def pfifo(self, limit: int) -> None:
        """A ``pfifo`` of ``limit`` frames (created, or changed if there is one)."""
        kind = _attribute(TCA_KIND, b"pfifo\0") + _attribute(TCA_OPTIONS, struct.pack("I", limit))
        self._request(RTM_NEWQDISC, NLM_F_CREATE | NLM_F_REPLACE, kind)

    def delete(self) -> None:
        """Back to the interface's default qdisc (vcan's: ``noqueue``)."""
        try:
            self._request(RTM_DELQDISC, 0, b"")
        except OSError as error:
            if error.errno not in (errno.ENOENT, errno.EINVAL):  # there was none of ours
                raise

    def _request(self, kind: int, flags: int, attributes: bytes) -> None:
        self.seq += 1
        tcmsg = struct.pack("BBHiIII", socket.AF_UNSPEC, 0, 0, self.ifindex, 0, TC_H_ROOT, 0)
        body = tcmsg + attributes
        flags |= NLM_F_REQUEST | NLM_F_ACK
        header = struct.pack("IHHII", 16 + len(body), kind, flags, self.seq, 0)
        self.sock.send(header + body)
        while True:
            reply = self.sock.recv(65536)
            _, reply_kind, _, seq, _ = struct.unpack_from("IHHII", reply)
            if reply_kind == NLMSG_ERROR and seq == self.seq:
                (code,) = struct.unpack_from("i", reply, 16)
                if code:
                    raise OSError(-code, os.strerror(-code))
                return

    def close(self) -> None:
        self.sock.close()


def _attribute(kind: int, payload: bytes) -> bytes:
    data = struct.pack("HH", 4 + len(payload), kind) + payload
    return data + b"\0" * (-len(data) % 4)


def _qdisc_shown() -> str:
    shown = subprocess.run(
        ["tc", "qdisc", "show", "dev", DEVICE], capture_output=True, text=True, check=True
    )
    return shown.stdout.strip()


@pytest.fixture
def vcan0() -> Iterator[_Qdisc]:
    """vcan0 with ``txqueuelen`` 1 and a qdisc the test may set; as it was afterwards."""
    length = Path(f"/sys/class/net/{DEVICE}/tx_queue_len")
    before = length.read_text().strip()
    subprocess.run(["ip", "link", "set", DEVICE, "txqueuelen", "1"], check=True)
    qdisc = _Qdisc(DEVICE)
    try:
        yield qdisc
    finally:
        qdisc.delete()
        qdisc.close()
        subprocess.run(["ip", "link", "set", DEVICE, "up"], check=True)
        subprocess.run(["ip", "link", "set", DEVICE, "txqueuelen", before], check=True)


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """A sender and a listener on vcan0 (the listener's buffer holds a whole burst)."""
    tx, rx = VCAN0.open(), VCAN0.open()
    rx.socket.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 16 << 20)
    try:
        yield tx, rx
    finally:
        tx.shutdown()
        rx.shutdown()


def _message(index: int) -> can.Message:
    frame = CODEC.encode("LEVEL", index % 1000, Level=index // 1000)
    return can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=True)


def _received(rx: can.BusABC, expect: int, timeout_s: float = 10.0) -> list[can.Message]:
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < expect and time.monotonic() < deadline:
        got += drain(rx)
        time.sleep(0.01)
    time.sleep(0.1)
    return got + list(drain(rx))  # and nothing more arrives


def test_vcan_has_no_queue_to_fill_whatever_its_txqueuelen(vcan0, buses):
    tx, rx = buses
    assert Path(f"/sys/class/net/{DEVICE}/tx_queue_len").read_text().strip() == "1"
    assert _qdisc_shown().startswith("qdisc noqueue")
    stats = TxStats()
    retry_sends(tx, stats)
    burst = [_message(i) for i in range(5000)]
    for message in burst:
        tx.send(message)
    got = _received(rx, len(burst))
    assert [m.arbitration_id for m in got] == [m.arbitration_id for m in burst]
    print(f"vcan0, txqueuelen 1, a burst of {len(burst)}: {stats}")
    assert stats.dropped == 0


def test_a_full_queue_is_enobufs_and_kills_a_plain_send(vcan0, buses):
    tx, rx = buses
    vcan0.pfifo(0)
    with pytest.raises(can.CanOperationError) as caught:
        tx.send(_message(1))  # python-can alone: the error reaches the caller
    assert caught.value.error_code == errno.ENOBUFS
    assert "No buffer space available" in str(caught.value)
    assert _received(rx, 0, 0.2) == []


def test_a_queue_that_stays_full_costs_the_bound_and_one_counted_frame(vcan0, buses):
    tx, rx = buses
    vcan0.pfifo(0)
    stats = TxStats()
    retry_sends(tx, stats)
    started = time.monotonic()
    tx.send(_message(1))  # no exception
    elapsed = time.monotonic() - started
    assert GIVE_UP_S * 0.9 <= elapsed < GIVE_UP_S + 1.0
    assert stats.dropped == 1 and stats.full_retries > 0
    assert _received(rx, 0, 0.2) == []  # the kernel sent nothing: a real loss


def test_a_queue_that_drains_gets_the_frame_out_once(vcan0, buses):
    tx, rx = buses
    vcan0.pfifo(0)
    waits = []

    def sleep(seconds: float) -> None:  # the bus drains during the third wait
        waits.append(seconds)
        if len(waits) == 3:
            vcan0.pfifo(100)
        time.sleep(seconds)

    stats = TxStats()
    assert send_with_retry(tx.send, _message(7), stats, sleep=sleep)
    assert stats == TxStats(full_retries=3, dropped=0)
    got = _received(rx, 1)
    assert [m.arbitration_id for m in got] == [_message(7).arbitration_id]


def test_a_burst_through_a_queue_that_fills_and_drains_arrives_whole(vcan0, buses):
    """The queue is full for every 50th frame of a burst and drains during the
    sender's second wait: retries happen, and every frame arrives, in order, once."""
    tx, rx = buses
    stats, waits = TxStats(), []

    def sleep(seconds: float) -> None:
        waits.append(seconds)
        if len(waits) % 2 == 0:
            vcan0.pfifo(100)
        time.sleep(seconds)

    burst = [_message(i) for i in range(3000)]
    vcan0.pfifo(100)
    for index, message in enumerate(burst):
        if index % 50 == 0:
            vcan0.pfifo(0)
        assert send_with_retry(tx.send, message, stats, sleep=sleep)
    got = _received(rx, len(burst))
    assert stats == TxStats(full_retries=2 * len(burst) // 50, dropped=0)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in burst
    ]


def test_a_queue_filled_by_another_thread_loses_only_the_frames_it_counts(vcan0, buses):
    """A thread keeps the queue full 1 ms of every 4 ms while a burst goes through the
    retrying bus: retries happen, and every frame arrives in order except the ones the
    retry gave up and counted (none, unless the thread was kept off the CPU for longer
    than the bound: an emulated VM on a busy host does that now and then)."""
    tx, rx = buses
    stats, stop = TxStats(), threading.Event()
    retry_sends(tx, stats)
    spells = 0

    def fill_and_drain() -> None:
        nonlocal spells
        while not stop.is_set():
            vcan0.pfifo(0)
            time.sleep(0.001)
            vcan0.pfifo(100)
            spells += 1
            time.sleep(0.003)

    filler = threading.Thread(target=fill_and_drain, daemon=True)
    burst = [(m.arbitration_id, bytes(m.data)) for m in map(_message, range(3000))]
    filler.start()
    try:
        for can_id, data in burst:
            tx.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=True))
    finally:
        stop.set()
        filler.join()
    got = [(m.arbitration_id, bytes(m.data)) for m in _received(rx, len(burst))]
    print(f"a burst of {len(burst)} through {spells} full spells: {stats}")
    assert stats.full_retries > 0
    assert len(got) == len(burst) - stats.dropped
    sent = iter(burst)
    assert all(frame in sent for frame in got)  # in order, each once: a subsequence


def test_a_link_that_is_down_is_not_a_full_queue(vcan0, buses):
    tx, _ = buses
    stats = TxStats()
    retry_sends(tx, stats)
    subprocess.run(["ip", "link", "set", DEVICE, "down"], check=True)
    with pytest.raises(can.CanOperationError) as caught:
        tx.send(_message(1))
    assert caught.value.error_code == errno.ENETDOWN and stats == TxStats()
