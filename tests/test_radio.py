"""The ``radio`` interface: same semantics as ``virtual``, same runs, routed at send."""

from __future__ import annotations

import subprocess
import sys

import can
import pytest

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.medium import drain
from wsan_nav.bus.radio import RadioBus
from wsan_nav.tools.levels import run_levels
from wsan_nav.tools.navigate import run_navigation
from wsan_nav.ugv.plant.deployment import random_deployment

INTERFACES = ["virtual", "radio"]


@pytest.fixture(params=INTERFACES)
def config(request):
    return resolve_bus_config(request.param)


def _send(bus, can_id, extended=True, data=b"\x01"):
    bus.send(can.Message(arbitration_id=can_id, is_extended_id=extended, data=data))


def _ids(bus):
    return [m.arbitration_id for m in drain(bus)]


def test_entry_point_opens_a_radio_bus():
    bus = can.Bus(interface="radio", channel="entry-point-test")
    try:
        assert isinstance(bus, RadioBus) and isinstance(bus, can.interfaces.virtual.VirtualBus)
    finally:
        bus.shutdown()


def test_exact_masked_and_kind_filters(config):
    sender = config.open()
    exact = config.open(can_filters=[{"can_id": 0x105, "can_mask": 0x1FFFFFFF, "extended": True}])
    masked = config.open(can_filters=[{"can_id": 0x7, "can_mask": 0xF}])  # both id kinds
    standard = config.open(can_filters=[{"can_id": 0x7, "can_mask": 0xF, "extended": False}])
    everything = config.open()
    odd = config.open(can_filters=[{"can_id": 0x7, "can_mask": 0xF, "note": "not indexable"}])
    try:
        _send(sender, 0x105)
        _send(sender, 0x107)
        _send(sender, 0x007, extended=False)
        assert _ids(exact) == [0x105]
        assert _ids(masked) == [0x107, 0x007]
        assert _ids(standard) == [0x007]
        assert _ids(everything) == [0x105, 0x107, 0x007]
        assert _ids(odd) == [0x107, 0x007]
        assert _ids(sender) == []
    finally:
        for bus in (sender, exact, masked, standard, everything, odd):
            bus.shutdown()


def test_runtime_set_filters_applies_to_queued_frames(config):
    sender = config.open()
    receiver = config.open(can_filters=[{"can_id": 1, "can_mask": 0xFF}])
    try:
        _send(sender, 1)
        receiver.set_filters([{"can_id": 2, "can_mask": 0xFF}])
        _send(sender, 1)
        _send(sender, 2)
        assert _ids(receiver) == [2]
        receiver.set_filters(None)
        _send(sender, 3)
        assert _ids(receiver) == [3]
    finally:
        sender.shutdown()
        receiver.shutdown()


def test_own_messages_timestamps_and_shutdown(config):
    own = config.open(receive_own_messages=True)
    other = config.open(preserve_timestamps=False)
    try:
        own.send(can.Message(arbitration_id=9, data=b"\x02", timestamp=12.5))
        mine, theirs = own.recv(0), other.recv(0)
        assert mine.arbitration_id == theirs.arbitration_id == 9
        assert not mine.is_rx and theirs.is_rx
        assert mine.timestamp == theirs.timestamp == 12.5  # preserve_timestamps is the sender's
        assert mine is not theirs and mine.channel == config.channel
        other.send(can.Message(arbitration_id=4, timestamp=1.0))
        assert own.recv(0).timestamp != 1.0
    finally:
        other.shutdown()
    _send(own, 5)  # nobody else left: fine
    own.shutdown()
    with pytest.raises(can.CanOperationError):
        _send(own, 5)


def test_full_receiver_raises_with_a_zero_timeout(config):
    sender = config.open()
    small = config.open(rx_queue_size=1)
    try:
        _send(sender, 1)
        with pytest.raises(can.CanOperationError):
            sender.send(can.Message(arbitration_id=2), timeout=0)
    finally:
        sender.shutdown()
        small.shutdown()


@pytest.mark.parametrize("seed", range(4))
def test_a_run_gives_the_same_trace_on_both(tmp_path, seed):
    deployment = random_deployment(70, 400, 300, density=10, seed=seed, resample=True)
    traces = {}
    for interface in INTERFACES:
        path = tmp_path / f"{interface}.log"
        run_navigation(deployment, resolve_bus_config(interface), "sched", seed, trace_path=path)
        traces[interface] = path.read_bytes()
    assert traces["virtual"] == traces["radio"] and len(traces["radio"]) > 1000


def test_levels_are_the_same_on_both():
    deployment = random_deployment(150, 500, 400, density=12, seed=5)
    results = [run_levels(deployment, resolve_bus_config(i), "sched", 5) for i in INTERFACES]
    assert results[0].node_broadcasts == results[1].node_broadcasts
    assert results[0].deliveries == results[1].deliveries and results[1].levels_match_bfs


def test_python_can_cli_opens_the_radio_interface(tmp_path):
    log = tmp_path / "one.log"
    log.write_text("(0.000000) net 00120005#0100 R\n")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "can.player",
            "-i",
            "radio",
            "-c",
            "cli-test",
            "--ignore-timestamps",
            str(log),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
