"""The radio medium: range in the filters, nothing left behind in a queue."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from wsan_nav.bus.medium import RadioMedium, drain, sender_filters
from wsan_nav.dbc import SENDER_MASK, UGV_ID
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.levels import assign_levels
from wsan_nav.tools.network import build_network
from wsan_nav.ugv.plant.deployment import random_deployment

CODEC = Codec()


def _message(name, sender, **signals):
    frame = CODEC.encode(name, sender, **signals)
    return can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=True)


def test_drain_reads_past_a_rejected_frame(bus_config):
    sender = bus_config.open()
    receiver = bus_config.open(can_filters=sender_filters({7}))
    try:
        for source in (3, 7, 7):
            sender.send(_message("LEVEL", source, Level=1))
        # python-can's own recv(timeout=0) stops at the rejected frame (PR #1686) ...
        assert receiver.recv(timeout=0) is None
        # ... drain() does not: both frames from sender 7 come out
        assert [m.arbitration_id & SENDER_MASK for m in drain(receiver)] == [7, 7]
    finally:
        sender.shutdown()
        receiver.shutdown()


def test_a_node_without_neighbours_hears_nothing(bus_config):
    sender = bus_config.open()
    lonely = bus_config.open(can_filters=sender_filters(()))
    try:
        sender.send(_message("LEVEL", 5, Level=1))
        assert list(drain(lonely)) == []
    finally:
        sender.shutdown()
        lonely.shutdown()


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_every_frame_acted_on_came_from_within_rc_and_none_was_missed(bus_config, seed):
    deployment = random_deployment(60, 300, 200, density=9, seed=seed)
    network = build_network(deployment, bus_config, "sched", seed)
    heard: list[tuple[int, int]] = []
    for node_id, hal in network.hals.items():
        original = hal.recv

        def spy(original=original, node_id=node_id):
            frame = original()
            if frame is not None:
                heard.append((node_id, frame.can_id & SENDER_MASK))
            return frame

        hal.recv = spy
    try:
        finished, _, _ = assign_levels(network)
    finally:
        network.shutdown()
    assert finished
    positions = deployment.positions
    for receiver, sender in heard:
        assert math.dist(positions[receiver], positions[sender]) <= deployment.rc + 1e-9
    # completeness: each broadcast reached every node within r_c of its sender, once
    distances = np.linalg.norm(positions[:, None] - positions[None, :], axis=2)
    in_range = (distances <= deployment.rc) & ~np.eye(deployment.n, dtype=bool)
    expected = sum(
        network.nodes[s].broadcasts * int(in_range[s].sum()) for s in range(deployment.n)
    )
    assert len(heard) == expected


def test_ugv_range_follows_set_ugv_in_range(bus_config):
    medium = RadioMedium(bus_config, {0: {1}, 1: {0}, 2: set()}, ugvs=(UGV_ID,))
    try:
        ugv = medium.ugv_bus
        medium.set_ugv_in_range({0, 2})
        ugv.send(_message("UGV_REQUEST", UGV_ID, Phase=1))
        got = {node: len(list(drain(bus))) for node, bus in medium.buses.items()}
        assert got == {0: 1, 1: 0, 2: 1}
        for node, bus in medium.buses.items():
            bus.send(_message("LEVEL_REPLY", node, Dest=UGV_ID, Phase=1, Level=3, IsTarget=0))
        assert sorted(m.arbitration_id & SENDER_MASK for m in drain(ugv)) == [0, 2]
        assert medium.neighbours(0) == {1, UGV_ID} and medium.neighbours(1) == {0}
        medium.set_ugv_in_range({1})
        for bus in medium.buses.values():
            list(drain(bus))
        ugv.send(_message("UGV_REQUEST", UGV_ID, Phase=2))
        got = {node: len(list(drain(bus))) for node, bus in medium.buses.items()}
        assert got == {0: 0, 1: 1, 2: 0}
        assert medium.neighbours(0) == {1}
    finally:
        medium.shutdown()
