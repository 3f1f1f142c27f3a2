"""The ``radio`` interface: same frames as ``virtual`` through ``drain``, same traces in
every mode of a mission. python-can's own bus contract is in test_radio_contract.py."""

from __future__ import annotations

import subprocess
import sys

import can
import pytest

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.medium import drain
from wsan_nav.bus.radio import RadioBus
from wsan_nav.bus.runtime import CooperativeScheduler
from wsan_nav.firmware.hal import Frame
from wsan_nav.tools.cli import main
from wsan_nav.tools.levels import run_levels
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


def test_widened_filters_do_not_bring_back_frames_rejected_at_send():
    """radio's one documented difference from virtual (see bus.radio): filters act when
    a frame is sent, as a controller's do, and are checked again at recv."""
    config = resolve_bus_config("radio")
    sender = config.open()
    receiver = config.open(can_filters=[{"can_id": 1, "can_mask": 0xFF}])
    try:
        _send(sender, 3)
        receiver.set_filters([{"can_id": 3, "can_mask": 0xFF}])
        _send(sender, 3)
        assert len(_ids(receiver)) == 1
    finally:
        sender.shutdown()
        receiver.shutdown()


class _Burst:
    """A device that sends ``payloads`` under one id at setup, and one that keeps all it hears."""

    def __init__(self, hal, payloads=()):
        self.hal, self.payloads, self.heard = hal, payloads, []

    def setup(self):
        for data in self.payloads:
            self.hal.send(Frame(0x120005, data))

    def loop(self):
        while (frame := self.hal.recv()) is not None:
            self.heard.append(frame)

    def wake_at(self):
        return None


def test_each_receiver_hears_each_frames_own_data(config):
    scheduler = CooperativeScheduler(seed=3)
    buses = [config.open() for _ in range(3)]
    payloads = [b"\x01", b"\x02\x00", b"\x01"]
    try:
        sender, *receivers = (
            _Burst(scheduler.hal(bus, name), payloads if name == 0 else ())
            for name, bus in enumerate(buses)
        )
        for device in (sender, *receivers):
            scheduler.add(device, device.hal)
        assert scheduler.run(None, 1000).reason == "quiescent"
        for receiver in receivers:
            assert sorted(frame.data for frame in receiver.heard) == sorted(payloads)
    finally:
        for bus in buses:
            bus.shutdown()


#: Every mode of a mission, with the seeds it is compared on: the paper's protocol, the
#: hardened one under loss, crashes, reboots and removals, authenticated levels, each
#: attack, and each channel fault.
MODES = {
    "paper": ((), (0, 1)),
    "hardened-crash": (
        ("--hardened", "--loss", "0.1", "--fail", "crash:B@step20")
        + ("--fail", "crash:random5%@step20"),
        (2, 5),
    ),
    "hardened-reboot": (
        ("--hardened", "--fail", "reboot:random10%@step10", "--fail", "crash:5@300ms")
        + ("--fail", "remove:A@step15"),
        (3,),
    ),
    "auth": (("--auth",), (1,)),
    "sinkhole": (("--attack", "sinkhole@200,150"), (2,)),
    "replay": (("--attack", "replay:5"), (3,)),
    "babble": (("--attack", "babble:5"), (1,)),
    "spoof": (("--attack", "spoof:5"), (2,)),
    "jitter": (("--jitter", "5"), (3,)),
    "duplicate": (("--duplicate", "0.2"), (4,)),
    "reorder": (("--reorder", "0.2"), (5,)),
}


@pytest.mark.parametrize(
    ("mode", "seed"), [(mode, seed) for mode, (_, seeds) in MODES.items() for seed in seeds]
)
def test_a_mission_gives_the_same_trace_on_both(tmp_path, capsys, mode, seed):
    options, _ = MODES[mode]
    traces, statuses = {}, {}
    for interface in INTERFACES:
        path = tmp_path / f"{interface}.log"
        statuses[interface] = main(
            ["navigate", "--nodes", "60", "--area", "320x240", "--seed", str(seed), *options]
            + ["--interface", interface, "--trace", str(path)]
        )
        assert statuses[interface] in (0, 1), capsys.readouterr().err  # 1: led astray
        traces[interface] = path.read_bytes()
    assert statuses["virtual"] == statuses["radio"]
    assert traces["virtual"] == traces["radio"] and len(traces["radio"]) > 1000


def test_levels_are_the_same_on_both():
    deployment = random_deployment(150, 500, 400, density=12, seed=5)
    results = [run_levels(deployment, resolve_bus_config(i), "sched", 5) for i in INTERFACES]
    assert results[0].node_broadcasts == results[1].node_broadcasts
    assert results[0].deliveries == results[1].deliveries and results[1].levels_match_bfs


def test_python_can_cli_opens_the_radio_interface(tmp_path):
    log = tmp_path / "one.log"
    log.write_text("(0.000000) net 00480005#0100 R\n")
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
