"""The firmware's PRNG streams: one per purpose, reproducible, independent."""

from __future__ import annotations

from tests.conftest import ListHal
from wsan_nav.firmware.frames import Codec
from wsan_nav.firmware.node import NodeConfig, NodeFirmware
from wsan_nav.firmware.prng import JITTER, TIES, XorShift32, mix_seed


def test_streams_differ_by_seed_device_and_purpose():
    seeds = {mix_seed(s, d, p) for s in range(4) for d in range(4) for p in (TIES, JITTER)}
    assert len(seeds) == 32
    assert mix_seed(7, 3) == mix_seed(7, 3, TIES)  # the tie-breaks as before streams


def test_xorshift_matches_marsaglias_recurrence():
    rng = XorShift32(1)
    x = rng.state
    x ^= (x << 13) & 0xFFFFFFFF
    x ^= x >> 17
    x ^= (x << 5) & 0xFFFFFFFF
    assert rng.next() == x
    assert XorShift32(0).state != 0  # never the zero state


def test_hardened_refresh_jitter_leaves_the_tie_breaks_alone():
    codec = Codec()
    draws = []
    for hardened in (False, True):
        node = NodeFirmware(4, False, ListHal([]), codec, NodeConfig(hardened=hardened))
        node.setup()  # hardened: draws the first refresh's jitter
        if hardened:  # soft state's refreshes, 50 of them (the paper's nodes have none)
            for _ in range(50):
                node._upkeep._jitter()
        draws.append(
            [node._lowest([1, 2, 3, 4, 5], dict.fromkeys(range(1, 6), 2)) for _ in range(20)]
        )
    assert draws[0] == draws[1]
