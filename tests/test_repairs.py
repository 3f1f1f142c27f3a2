"""The node's Algorithm 2 repairs (``firmware/repairs.py``), each against the paper's
behaviour on the same frames: the paper takes every request as it comes, the hardened
node makes good a lost ``UGV_OFF``, ``NB_IDS``, ``NB_REPLY`` and ``NB_ACTUATE``."""

from __future__ import annotations

import pytest

from tests.conftest import ListHal
from wsan_nav.dbc import NONE_ID, UGV_ID
from wsan_nav.dbc.protocol import frequency_set
from wsan_nav.firmware.frames import Codec
from wsan_nav.firmware.node import NodeConfig, NodeFirmware
from wsan_nav.tools.network import default_node_config
from wsan_nav.tools.timing import TIMING
from wsan_nav.ugv.plant.deployment import random_deployment

F1, F2, F3 = frequency_set(UGV_ID)  # the first UGV's A, B and C

CODEC = Codec()
B = 5  # the node under test, level 3 (its neighbour 1 has level 2)


def _node(hardened: bool) -> tuple[NodeFirmware, ListHal]:
    hal = ListHal()
    node = NodeFirmware(B, False, hal, CODEC, NodeConfig(hardened=hardened))
    node.setup()
    _hear(node, hal, ("LEVEL", 1, {"Level": 2}))
    hal.sent.clear()
    return node, hal


def _hear(node: NodeFirmware, hal: ListHal, *frames, until_ms: int | None = None) -> None:
    hal.inbox += [CODEC.encode(name, sender, **signals) for name, sender, signals in frames]
    while hal.inbox:
        node.loop()
    if until_ms is not None:
        hal.now = until_ms
        node.loop()


def _sent(hal: ListHal) -> list[tuple[str, dict]]:
    decoded = [CODEC.decode(frame) for frame in hal.sent]
    hal.sent.clear()
    return [(name, signals) for name, _, signals in decoded]


def _names(sent) -> list[str]:
    return [name for name, _ in sent]


NB_ON = ("UGV_NB_ON", UGV_ID, {"Dest": B, "Phase": 4, "Beacon": 0})


def _serve(node, hal) -> None:
    """Phase 4: the UGV asks B; neighbours 1 (lower) and 9 answer; B forms the triplet."""
    _hear(node, hal, NB_ON)
    replies = [("NB_REPLY", n, {"Dest": B, "Phase": 4, "Level": lv}) for n, lv in ((1, 2), (9, 3))]
    _hear(node, hal, *replies, until_ms=hal.now + node.config.query_window_ms)


@pytest.mark.parametrize("hardened", [False, True])
def test_nb_actuate_goes_out_once_in_the_paper_and_repeated_when_hardened(hardened):
    node, hal = _node(hardened)
    _serve(node, hal)
    sent = _sent(hal)
    actuate = [s for name, s in sent if name == "NB_ACTUATE"]
    copies = node.config.repeats if hardened else 1
    assert sorted((s["Dest"], s["Frequency"]) for s in actuate) == sorted(
        [(9, F1), (1, F3)] * copies
    )
    assert _names(sent)[-1] == "NB_IDS" and node.actuating == F2


@pytest.mark.parametrize("hardened", [False, True])
def test_a_repeated_nb_on_is_answered_with_the_same_triplet(hardened):
    """The paper's B would start afresh and might pick another C while the first is on."""
    node, hal = _node(hardened)
    _serve(node, hal)
    first = [s for name, s in _sent(hal) if name == "NB_IDS"]
    _hear(node, hal, NB_ON)  # our NB_IDS was lost: the UGV asks again
    again = _sent(hal)
    assert [s for name, s in again if name == "NB_IDS"] == first
    assert "NB_QUERY" not in _names(again)


@pytest.mark.parametrize("hardened", [False, True])
def test_a_repeated_nb_on_while_b_asks_is_ignored_when_hardened(hardened):
    node, hal = _node(hardened)
    _hear(node, hal, NB_ON)
    assert _names(_sent(hal)) == ["NB_QUERY"]
    _hear(node, hal, NB_ON)
    assert _names(_sent(hal)) == ([] if hardened else ["NB_QUERY"])


@pytest.mark.parametrize("hardened", [False, True])
def test_b_asks_again_while_no_lower_neighbour_answered_when_hardened(hardened):
    node, hal = _node(hardened)
    _hear(node, hal, NB_ON)
    for _ in range(5):  # nobody answers
        _hear(node, hal, until_ms=hal.now + node.config.query_window_ms)
    sent = _names(_sent(hal))
    rounds = node.config.query_rounds if hardened else 1
    assert sent.count("NB_QUERY") == rounds
    assert sent[-1] == "NB_IDS"  # then B gives what it has: no A, no C


@pytest.mark.parametrize("hardened", [False, True])
def test_a_new_phase_switches_off_an_actuator_whose_ugv_off_was_lost(hardened):
    """In both modes since issue 14 (the paper's own left it on for good)."""
    node, hal = _node(hardened)
    _hear(node, hal, ("NB_ACTUATE", 2, {"Dest": B, "Frequency": F1, "Phase": 4}))
    assert node.actuating == F1
    _hear(node, hal, ("UGV_REQUEST", UGV_ID, {"Phase": 4}))  # the same phase: stays on
    assert node.actuating == F1
    _hear(node, hal, ("UGV_REQUEST", UGV_ID, {"Phase": 5}))
    assert node.actuating is None


@pytest.mark.parametrize("hardened", [False, True])
def test_a_frame_claiming_to_be_the_nodes_own_is_dropped_when_hardened(hardened):
    node, hal = _node(hardened)
    _hear(node, hal, ("NB_QUERY", B, {"Phase": 4, "Level": 1}))
    assert node.dropped["spoofed_self"] == int(hardened)
    assert _names(_sent(hal)) == ([] if hardened else ["NB_REPLY"])


def test_b_whose_level_expired_while_it_asked_switches_nobody_on_and_does_not_crash():
    """Soft state may expire B's level during its query window (a bit-timed bus held
    the refreshes back): B then knows no lower neighbour; it must not ask again with
    no level (``NB_QUERY.Level`` cannot carry one) but tell the UGV it has no triplet."""
    from wsan_nav.firmware.upkeep import INFINITE_LEVEL

    node, hal = _node(hardened=True)
    _hear(node, hal, NB_ON)
    hal.sent.clear()
    node.level = INFINITE_LEVEL  # as the upkeep's expiry leaves it
    _hear(node, hal, until_ms=hal.now + node.config.query_window_ms)
    ((name, signals),) = _sent(hal)
    assert name == "NB_IDS" and signals["NodeA"] == signals["NodeC"] == NONE_ID
    assert node.act_phase is None  # nobody actuates, B neither


def _member(hardened: bool) -> tuple[NodeFirmware, ListHal]:
    """Node B (5) switched on as A by node 2 for phase 4."""
    node, hal = _node(hardened)
    _hear(node, hal, ("NB_ACTUATE", 2, {"Dest": B, "Frequency": F1, "Phase": 4}))
    assert node.actuating == F1
    return node, hal


@pytest.mark.parametrize("hardened", [False, True])
def test_a_member_goes_off_when_its_b_stops_renewing_the_lease(hardened):
    """Its B crashed (`crash:B@step20`) out of the UGV's range: nobody else can tell it."""
    node, hal = _member(hardened)
    lease = node.config.lease_ms
    for _ in range(5):  # B renews: it stays on, lease after lease
        _hear(node, hal, until_ms=hal.now + lease - 1)
        _hear(node, hal, ("NB_ACTUATE", 2, {"Dest": B, "Frequency": F1, "Phase": 4}))
    assert node.actuating == F1
    assert node.wake_at() <= hal.now + lease  # a tickless superloop wakes for the lease
    _hear(node, hal, until_ms=hal.now + lease)
    assert node.actuating is None
    _hear(node, hal, ("NB_ACTUATE", 2, {"Dest": B, "Frequency": F1, "Phase": 4}))
    assert node.actuating == F1  # B was only silent for a while (lost renewals)


@pytest.mark.parametrize("hardened", [False, True])
def test_a_member_whose_lease_ran_out_still_takes_the_end_of_its_phase(hardened):
    """Off by its lease (B's renewals late), then B's relay of the end: a renewal that
    was on its way must not switch it on again for a phase that is over."""
    node, hal = _member(hardened)
    _hear(node, hal, until_ms=hal.now + node.config.lease_ms)
    assert node.actuating is None
    _hear(node, hal, ("NB_OFF", 2, {"Phase": 4}))
    _hear(node, hal, ("NB_ACTUATE", 2, {"Dest": B, "Frequency": F1, "Phase": 4}))
    assert node.actuating is None


def test_b_s_renewals_stay_within_a_hardened_receiver_s_rate_limit():
    """Every neighbour of B hears the renewals to both members, and B sends more."""
    for runtime in TIMING:
        config = default_node_config(random_deployment(20, 100, 100, seed=1), runtime)
        assert config.lease_ms >= 4 * config.renew_ms  # four renewals lost in a row
        assert 2 * 1000 / config.renew_ms < 0.5 * config.rate_per_s, runtime


@pytest.mark.parametrize("hardened", [False, True])
def test_b_renews_its_members_while_the_phase_lasts_and_not_after(hardened):
    node, hal = _node(hardened)
    _serve(node, hal)
    _sent(hal)
    _hear(node, hal, until_ms=hal.now + node.config.renew_ms)
    renewals = _sent(hal)
    assert sorted(s["Dest"] for name, s in renewals if name == "NB_ACTUATE") == [1, 9]
    off = {"Phase": 4, "NodeA": 9, "NodeB": B, "NodeC": 1, "Reason": 0}
    _hear(node, hal, ("UGV_OFF", UGV_ID, off))
    assert node.actuating is None
    _sent(hal)
    _hear(node, hal, until_ms=hal.now + 10 * node.config.renew_ms)
    assert "NB_ACTUATE" not in _names(_sent(hal))


def test_a_member_that_heard_the_end_tells_its_b_which_goes_off_and_relays():
    """B lost the UGV_OFF (both copies) and every later UGV frame while in range; its
    member heard it. A renewal B sent before it heard the end (within two hops) is
    ignored; a later one is answered with NB_OFF: B goes off and relays."""
    member, member_hal = _member(hardened=True)
    off = {"Phase": 4, "NodeA": B, "NodeB": 2, "NodeC": 1, "Reason": 0}
    _hear(member, member_hal, ("UGV_OFF", UGV_ID, off))
    _sent(member_hal)
    renewal = ("NB_ACTUATE", 2, {"Dest": B, "Frequency": F1, "Phase": 4})
    _hear(member, member_hal, renewal)  # in flight as B heard the end too
    assert member.actuating is None and _sent(member_hal) == []
    _hear(member, member_hal, until_ms=member_hal.now + 2 * member.config.hop_ms + 1)
    _hear(member, member_hal, renewal)
    assert member.actuating is None  # the renewal does not switch it on again
    assert _sent(member_hal) == [("NB_OFF", {"Phase": 4})]
    b, hal = _node(hardened=True)
    _serve(b, hal)  # B (5) with members 1 and 9
    _sent(hal)
    _hear(b, hal, ("NB_OFF", 7, {"Phase": 4}))  # not a member: nothing
    assert b.actuating == F2
    _hear(b, hal, ("NB_OFF", 9, {"Phase": 4}))
    assert b.actuating is None
    assert _sent(hal) == [("NB_OFF", {"Phase": 4})] * b.config.repeats
