"""A full transmit queue (ENOBUFS) is retried with a bounded backoff, counted, and
reported; every other send error still propagates. No SocketCAN needed (the kernel's
side is ``tests/test_socketcan_txqueue.py``)."""

from __future__ import annotations

import errno
import time

import can
import pytest

from wsan_nav.bus import txretry
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.medium import drain
from wsan_nav.bus.segment import FieldSegment
from wsan_nav.bus.txretry import GIVE_UP_S, TxStats, is_tx_full, retry_sends, send_with_retry
from wsan_nav.dbc import SENDER_MASK
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.cli import main
from wsan_nav.tools.hil import launcher
from wsan_nav.tools.hil.launcher import _tx_counters
from wsan_nav.tools.mission import load_mission, make_mission, write_mission
from wsan_nav.tools.navigate import NavigationParams, run_navigation
from wsan_nav.ugv.plant.deployment import random_deployment

CODEC = Codec()


def _full() -> can.CanOperationError:
    """What python-can's socketcan ``send`` raises when the kernel says ENOBUFS."""
    return can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)


class _FakeBus:
    """A bus whose ``send`` raises ``errors`` one by one, then sends."""

    def __init__(self, errors: list[Exception] | None = None, forever: Exception | None = None):
        self.errors, self.forever = list(errors or []), forever
        self.sent: list[can.Message] = []
        self.calls = 0

    def send(self, message: can.Message, timeout: float | None = None) -> None:
        self.calls += 1
        if self.forever is not None:
            raise self.forever
        if self.errors:
            raise self.errors.pop(0)
        self.sent.append(message)


def _message(sender: int = 5) -> can.Message:
    frame = CODEC.encode("LEVEL", sender, Level=1)
    return can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=True)


def test_python_can_socketcan_reports_enobufs_as_what_is_retried():
    # python-can's own code turns the kernel's OSError into the exception we look for
    socketcan = pytest.importorskip("can.interfaces.socketcan.socketcan")

    class _Socket:
        def send(self, data):
            raise OSError(errno.ENOBUFS, "No buffer space available")

    class _Bus:
        channel, socket = "vcan0", _Socket()

    with pytest.raises(can.CanOperationError) as caught:
        socketcan.SocketcanBus._send_once(_Bus(), b"\0" * 16)
    assert caught.value.error_code == errno.ENOBUFS and is_tx_full(caught.value)
    assert "No buffer space available" in str(caught.value)
    assert not is_tx_full(can.CanOperationError("Transmit buffer full"))  # no errno
    assert not is_tx_full(can.CanOperationError("down", errno.ENETDOWN))
    assert not is_tx_full(OSError(errno.ENOBUFS, "not python-can's"))


def test_a_full_queue_that_drains_sends_the_frame_once_and_counts_the_retries():
    bus, stats = _FakeBus([_full(), _full(), _full()]), TxStats()
    assert retry_sends(bus, stats) is bus
    message = _message()
    bus.send(message)  # no exception: the firmware never sees a full queue
    assert bus.sent == [message] and bus.calls == 4
    assert stats == TxStats(full_retries=3, dropped=0)
    bus.send(_message(6))  # the queue has room: no retry
    assert len(bus.sent) == 2 and stats.full_retries == 3
    assert stats.to_json() == {"tx_full_retries": 3, "tx_dropped": 0}


def test_a_queue_that_stays_full_gives_the_frame_up_in_bounded_time_and_counts_it():
    bus, stats = _FakeBus(forever=_full()), TxStats()
    retry_sends(bus, stats)
    started = time.monotonic()
    bus.send(_message())  # no exception
    elapsed = time.monotonic() - started
    assert GIVE_UP_S * 0.9 <= elapsed < GIVE_UP_S + 0.5  # waited the bound, then gave up
    assert bus.sent == [] and stats.dropped == 1
    assert 1 < bus.calls <= 1 + stats.full_retries and stats.full_retries < 20
    bus.send(_message())  # each frame has its own bound
    assert stats.dropped == 2


def test_the_backoff_doubles_from_the_first_wait_to_the_cap_within_the_bound():
    now = [0.0]
    waits: list[float] = []

    def sleep(seconds: float) -> None:
        waits.append(seconds)
        now[0] += seconds

    bus, stats = _FakeBus(forever=_full()), TxStats()
    assert not send_with_retry(bus.send, _message(), stats, sleep=sleep, clock=lambda: now[0])
    assert waits[:6] == pytest.approx([0.0002, 0.0004, 0.0008, 0.0016, 0.0032, 0.0032])
    assert max(waits) == txretry.MAX_WAIT_S and sum(waits) == pytest.approx(GIVE_UP_S)
    assert stats == TxStats(full_retries=len(waits), dropped=1)


@pytest.mark.parametrize(
    "error",
    [
        can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN),
        can.CanOperationError("Transmit buffer full"),  # python-can's timeout: no errno
        can.CanError("some other error"),
        OSError(errno.ENOBUFS, "not a python-can error"),
    ],
    ids=["ENETDOWN", "no-error-code", "CanError", "bare-OSError"],
)
def test_any_other_send_error_propagates_at_once(error):
    bus, stats = _FakeBus([error]), TxStats()
    retry_sends(bus, stats)
    with pytest.raises(type(error)) as caught:
        bus.send(_message())
    assert caught.value is error and bus.calls == 1
    assert stats == TxStats()


def test_an_error_after_some_retries_still_propagates():
    down = can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
    bus, stats = _FakeBus([_full(), down]), TxStats()
    retry_sends(bus, stats)
    with pytest.raises(can.CanOperationError, match="Network is down"):
        bus.send(_message())
    assert stats == TxStats(full_retries=1, dropped=0)


def test_a_real_bus_keeps_its_type_and_its_reads(monkeypatch):
    config = resolve_bus_config("virtual")
    tx_bus, rx_bus = config.open(), config.open()
    try:
        kind = type(tx_bus)
        errors = [_full(), _full()]
        real_send = kind.send

        def full_then_real(self, message, timeout=None):
            if errors:
                raise errors.pop(0)
            real_send(self, message, timeout)

        monkeypatch.setattr(kind, "send", full_then_real)
        stats = TxStats()
        retry_sends(tx_bus, stats)
        assert type(tx_bus) is kind  # bus/medium.py's drain looks at the type
        assert retry_sends(tx_bus, TxStats()) is tx_bus and tx_bus.send.tx_stats is stats
        tx_bus.send(_message(7))
        received = list(drain(rx_bus))
        assert [m.arbitration_id for m in received] == [_message(7).arbitration_id]
        assert stats.full_retries == 2
    finally:
        tx_bus.shutdown()
        rx_bus.shutdown()


def test_a_segment_retries_its_nodes_frames_and_counts_them(monkeypatch):
    config = resolve_bus_config("virtual")
    listener = config.open()
    kind, errors = type(listener), [_full()] * 4
    real_send = kind.send

    def full_then_real(self, message, timeout=None):
        if errors:
            raise errors.pop()
        real_send(self, message, timeout)

    monkeypatch.setattr(kind, "send", full_then_real)  # the queue is full 4 times
    segment = FieldSegment(config, {1: {2}, 2: {1}}, [1, 2], lambda: 0)
    try:
        segment.hals[1].send(CODEC.encode("LEVEL", 1, Level=0))
        assert [m.arbitration_id & SENDER_MASK for m in drain(listener)] == [1]  # out once
        assert segment.tx == TxStats(full_retries=4, dropped=0)
        assert list(segment.hals[2].inbox)  # and node 2 heard it, as before
    finally:
        segment.shutdown()
        listener.shutdown()


def test_the_launcher_sums_the_programs_and_names_those_that_gave_frames_up():
    reports = {
        "master": {"tx_full_retries": 1, "tx_dropped": 0},
        "nodes 0-9": {"tx_full_retries": 40, "tx_dropped": 2},
        "plant": {"tx_full_retries": 5, "tx_dropped": 1},
        "old": {},  # a report without the keys counts nothing
    }
    assert _tx_counters(reports) == {
        "tx_full_retries": 46,
        "tx_dropped": 3,
        "tx_dropped_by_program": {"nodes 0-9": 2, "plant": 1},
    }


def test_a_rehearsal_that_gave_frames_up_fails_its_check_and_says_so(tmp_path, monkeypatch, capsys):
    deployment = random_deployment(40, 400, 300, density=10, seed=4, resample=True)
    mission_path = write_mission(
        make_mission(deployment, 4, NavigationParams()), tmp_path / "m.json"
    )
    mission = load_mission(mission_path)
    result = run_navigation(
        mission.deployment, resolve_bus_config(), "sched", mission.seed, mission.params
    )
    summary = {  # what a rehearsal equal to the in-process run reports
        "reached": result.reached,
        "outcome": result.outcome,
        "levels": list(result.levels.levels),
        "triplets": result.triplets,
        "path": [list(point) for point in result.path],
    }
    clean = dict(summary, tx_full_retries=12, tx_dropped=0, tx_dropped_by_program={})
    lossy = dict(summary, tx_full_retries=90, tx_dropped=2)
    lossy["tx_dropped_by_program"] = {"nodes 0-19": 2}
    message = "2 frame(s) given up on a full transmit queue (nodes 0-19: 2)"
    for rehearsed, check, status in (
        (clean, True, 0),
        (lossy, True, 1),
        (lossy, False, 0),  # without --check only reaching the target decides; it is said
    ):
        monkeypatch.setattr(launcher, "run_hil", lambda *args, s=rehearsed, **kw: dict(s))
        argv = ["hil", "--mission", str(mission_path), "--json", *(["--check"] if check else [])]
        assert main(argv) == status
        captured = capsys.readouterr()
        assert (message in captured.err) == (rehearsed is lossy)
        assert f'"tx_dropped": {rehearsed["tx_dropped"]}' in captured.out
