"""Malformed frames on the bus are dropped and counted; the levels stay right."""

from __future__ import annotations

import random

import can
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tests.conftest import ListHal, reference_levels
from wsan_nav.dbc import MAX_NODE_ID, SENDER_BITS, SENDER_MASK
from wsan_nav.firmware.frames import Codec, DropReason
from wsan_nav.firmware.hal import Frame
from wsan_nav.firmware.node import INFINITE_LEVEL, NodeConfig, NodeFirmware
from wsan_nav.tools.levels import assign_levels, levels_result
from wsan_nav.tools.network import build_network
from wsan_nav.ugv.plant.deployment import random_deployment

CODEC = Codec()
LEVEL_ID = CODEC.frame_id("LEVEL", 0)


def _bad_frames(sender: int, rng: random.Random) -> list[can.Message]:
    """One of each kind of bad frame, all with a sender id the victims accept."""
    unknown = (0xABC << SENDER_BITS) | sender  # no message type
    frames = [
        can.Message(arbitration_id=unknown, data=b"\x01\x02", is_extended_id=True),  # unknown id
        can.Message(arbitration_id=LEVEL_ID | sender, data=b"\x00", is_extended_id=True),  # short
        can.Message(
            arbitration_id=LEVEL_ID | sender, data=b"\x00" * 8, is_extended_id=True
        ),  # long
        can.Message(
            arbitration_id=LEVEL_ID | sender, data=b"\xff\xff", is_extended_id=True
        ),  # range
        can.Message(
            arbitration_id=CODEC.frame_id("NB_ACTUATE", sender),
            data=b"\x01\x00\x0c\x00",
            is_extended_id=True,
        ),  # frequency 6: out of range (F1-F6 are 0-5)
        can.Message(
            arbitration_id=LEVEL_ID | sender, is_extended_id=True, is_remote_frame=True, dlc=2
        ),
        can.Message(arbitration_id=sender, data=b"\x00\x00", is_extended_id=False),  # standard id
    ]
    for _ in range(5):  # random bytes under a random unused type, same sender
        can_id = (rng.randrange(0x200, 1 << (29 - SENDER_BITS)) << SENDER_BITS) | sender
        frames.append(
            can.Message(
                arbitration_id=can_id,
                is_extended_id=True,
                data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))),
            )
        )
    return frames


def test_injected_garbage_is_dropped_counted_and_harmless(bus_config):
    deployment = random_deployment(50, 300, 200, density=10, seed=21)
    network = build_network(deployment, bus_config, "sched", 21)
    rogue = bus_config.open()
    sent_by: dict[int, int] = {}
    try:
        for sender in range(0, deployment.n, 7):
            frames = _bad_frames(sender, random.Random(sender))
            for message in frames:
                rogue.send(message)
            sent_by[sender] = len(frames)
        finished, reason, wall = assign_levels(network)
        result = levels_result(network, finished, reason, wall, "sched", 21)
    finally:
        rogue.shutdown()
        network.shutdown()
    reference = reference_levels(deployment.positions, deployment.rc, deployment.targets)
    assert result.levels == [reference.get(i) for i in range(deployment.n)]
    graph = deployment.graph
    frames_of = {sender: _bad_frames(sender, random.Random(sender)) for sender in sent_by}
    for node, firmware in network.nodes.items():
        heard = [
            m for sender, frames in frames_of.items() if sender in graph.adj[node] for m in frames
        ]
        data_frames = [m for m in heard if m.is_extended_id and not m.is_remote_frame]
        remote = [m for m in heard if m.is_remote_frame]
        # every frame that passed the filters is accounted for, by reason
        assert sum(firmware.dropped.values()) == len(data_frames)
        assert network.hals[node].non_data_frames == len(remote)
    assert {"unknown_id", "wrong_length", "out_of_range"} <= set(result.dropped)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, (1 << 29) - 1), st.binary(max_size=8), st.booleans()), max_size=40
    )
)
@example(
    raw=[(CODEC.frame_id("UGV_REQUEST", 0), b"\x00", True)]
)  # a valid UGV_REQUEST from node 0: bad sender
def test_firmware_survives_any_frames_and_accounts_for_each(raw):
    frames = [Frame(can_id, data, extended) for can_id, data, extended in raw]
    hal = ListHal(frames)
    firmware = NodeFirmware(3, False, hal, CODEC, NodeConfig(frames_per_loop=4))
    firmware.setup()
    while hal.inbox:
        firmware.loop()
    assert firmware.frames_received == len(frames)
    valid_levels = [
        CODEC.decode(f).signals["Level"]
        for f in frames
        if f.extended
        and f.can_id & ~SENDER_MASK == LEVEL_ID
        and len(f.data) == 2
        and CODEC.decode(f).signals["Level"] <= 65534
        and f.can_id & SENDER_MASK <= MAX_NODE_ID  # the UGV's and reserved ids send no levels
    ]
    # every frame that does not decode is dropped for that reason; every frame is counted
    decode_drops = sum(firmware.dropped[reason.value] for reason in DropReason)
    assert decode_drops == _undecodable(frames)
    counted = firmware.frames_handled + firmware.frames_ignored + sum(firmware.dropped.values())
    assert counted == len(frames)
    expected = min(valid_levels) + 1 if valid_levels else INFINITE_LEVEL
    assert firmware.level == min(expected, INFINITE_LEVEL)


def _undecodable(frames):
    """Frames the DBC codec refuses (unknown id, wrong length, out of range, standard id)."""
    count = 0
    for frame in frames:
        try:
            CODEC.decode(frame)
        except ValueError:
            count += 1
    return count
