"""On a real Linux kernel's vcan: acceptance filters in the kernel, and a mission.

These tests skip themselves where there is no vcan0-vcan2 (``tools/vcan-vm.sh`` boots
a kernel that has them: ``tools/vcan-vm.sh -- .venv/bin/python -m pytest
tests/test_socketcan.py``); with ``WSAN_REQUIRE_VCAN=1`` they fail instead.
"""

from __future__ import annotations

import json
import time

import can

from tests.conftest import needs_vcan, require_vcan
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.segment import KERNEL_FILTER_LIMIT, FieldSegment
from wsan_nav.dbc import UGV_ID
from wsan_nav.firmware.frames import Codec

require_vcan()
pytestmark = needs_vcan
CODEC = Codec()
VCAN0 = resolve_bus_config("socketcan", "vcan0")


def _send_from(bus: can.BusABC, senders, segment: FieldSegment | None = None) -> None:
    """Send a LEVEL from each sender; in chunks the segment reads in between (a
    socket's receive buffer holds a few hundred frames)."""
    senders = list(senders)
    for first in range(0, len(senders), 50):
        for sender in senders[first : first + 50]:
            frame = CODEC.encode("LEVEL", sender, Level=1)
            bus.send(can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=True))
        if segment is not None:
            time.sleep(0.01)
            segment.pump()


def _settle(segment: FieldSegment, expect: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while segment.counters["received"] < expect and time.monotonic() < deadline:
        segment.wait(0.05)
    segment.wait(0.2)  # and nothing more arrives


def test_a_segment_socket_never_receives_an_out_of_range_sender():
    neighbours = {n: set() for n in range(200)}
    neighbours[10] = {11, 12, 150}  # the local node 10 hears 11, 12 and 150
    segment = FieldSegment(VCAN0, neighbours, [10], lambda: 0)
    field = VCAN0.open()
    try:
        assert segment.bus._is_filtered  # the kernel filters, not python-can
        _send_from(field, range(200))
        _send_from(field, [UGV_ID])
        _settle(segment, 4)
        assert segment.counters["received"] == 4  # 11, 12, 150 and the UGV: nobody else
        assert segment.counters["out_of_range"] == 1  # the UGV is not in range yet
        heard = sorted(CODEC.decode(frame).sender for frame in segment.hals[10].inbox)
        assert heard == [11, 12, 150]
    finally:
        field.shutdown()
        segment.shutdown()


def test_more_senders_than_the_kernel_limit_are_grouped_and_still_filtered_in_the_kernel():
    local = list(range(0, 1200, 2))  # even ids run here and hear their odd neighbour
    neighbours = {n: ({n + 1} if n % 2 == 0 else {n - 1}) for n in range(1201)}
    segment = FieldSegment(VCAN0, neighbours, local, lambda: 0)
    field = VCAN0.open()
    try:
        assert len(segment.filters) <= KERNEL_FILTER_LIMIT and segment.bus._is_filtered
        _send_from(field, range(2048, 2648), segment)  # none of them is heard
        _send_from(field, range(1, 1200, 2), segment)  # 600 heard senders
        _settle(segment, 600)
        assert segment.counters["received"] == 600
        assert segment.counters["delivered"] == 600
    finally:
        field.shutdown()
        segment.shutdown()


def test_a_watched_mission_on_vcan_equals_the_in_process_run_and_is_seen_whole(tmp_path):
    """A rehearsal on vcan0-2 with its live view (``wsan hil --watch``: ``wsan watch`` on
    vcan0 and vcan2, listening before the field powers on) equals the in-process run, so
    the viewer changed nothing; and the view saw every level, phase and step. (One
    rehearsal for both: each costs minutes of the VM's emulated CPU.)"""
    from wsan_nav.tools.hil.launcher import run_hil
    from wsan_nav.tools.hil.mission import compare_in_process
    from wsan_nav.tools.mission import load_mission, make_mission, write_mission
    from wsan_nav.tools.navigate import NavigationParams
    from wsan_nav.ugv.plant.deployment import random_deployment

    deployment = random_deployment(30, 200, 150, density=10, seed=2, resample=True)
    mission_path = write_mission(
        make_mission(deployment, 2, NavigationParams()), tmp_path / "mission.json"
    )
    work = tmp_path / "work"
    summary = run_hil(mission_path, work, "socketcan", node_programs=1, watch="127.0.0.1:0")
    assert summary["reached"] and summary["levels_match_bfs"]
    assert compare_in_process(load_mission(mission_path), summary) == {}
    seen = json.loads((work / "watch.json").read_text())
    assert seen["problems"] == 0 and seen["ended"] == "stopped"
    assert seen["levels"] == summary["final_levels"]
    assert seen["phases"] == summary["phases"]
    assert len(seen["path"]) - 1 == summary["steps"]
