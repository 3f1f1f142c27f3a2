"""Issue 14's goal under loss: a lost ``UGV_OFF`` must not leave a stale actuator.

The cases are runs that did: a B that lost both copies of ``UGV_OFF`` and the next
request (it stayed on for ten phases), and a B whose ``NB_IDS`` never reached the UGV
(it had switched a triplet on that the UGV never learned of). Each run's trace must
still verify, and the UGV's switch-off of a silent B must be told from any other."""

from __future__ import annotations

import pytest

from tests.conftest import ListHal
from tests.test_verify import _DB, _frame, _lines, _type_name, _with, _write, failures, record_run
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.dbc import NONE_ID, UGV_ID
from wsan_nav.dbc.protocol import choices
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.faults import NodeFault
from wsan_nav.tools.navigate import NavigationParams
from wsan_nav.ugv.controller.controller import ControllerConfig, UgvController

RECOVERY = choices("UGV_OFF", "Reason")["RECOVERY"]
UGV_OFF = _DB.get_message_by_name("UGV_OFF")
CODEC = Codec()


def _lossy_run(tmp_path, seed: int, loss: float, **mode):
    """`wsan navigate --nodes 400 --area 800x600 --density 10 --seed SEED --resample
    --hardened --loss LOSS`."""
    return record_run(
        tmp_path,
        seed,
        nodes=400,
        params=NavigationParams(),
        hardened=True,
        faults=ChannelFaults(loss=loss),
        **mode,
    )


def _offs(trace) -> list[tuple[int, dict]]:
    lines = _lines(trace)
    return [
        (index, UGV_OFF.decode(_frame(line)[1], decode_choices=False))
        for index, line in enumerate(lines)
        if _type_name(line) == "UGV_OFF"
    ]


@pytest.fixture(scope="module")
def silent_b(tmp_path_factory):
    return _lossy_run(tmp_path_factory.mktemp("silent"), 2, 0.2)


def test_a_b_that_lost_the_off_and_the_next_request_goes_off_at_the_next_nb_on(tmp_path):
    trace, scenario = _lossy_run(tmp_path, 3, 0.1)
    summary = scenario["navigation"]["summary"]
    assert summary["outcome"] == "reached"  # it had 10 conflicts and one on at the end
    assert summary["frequency_conflicts"] == 0 and summary["actuators_on_at_end"] == 0
    assert failures(trace, scenario) == []


def test_the_ugv_switches_off_a_silent_b_and_the_trace_verifies(silent_b):
    trace, scenario = silent_b
    silenced = [
        signals
        for _, signals in _offs(trace)
        if signals["Reason"] == RECOVERY and (signals["NodeA"], signals["NodeC"]) == (NONE_ID,) * 2
    ]
    assert silenced and silenced[0]["Phase"] == 0  # B 235 never reached it with its NB_IDS
    assert [c.name + ": " + c.detail for c in failures(trace, scenario)] == []


def test_a_silent_b_s_switch_off_naming_another_node_fails(tmp_path, silent_b):
    trace, scenario = silent_b
    lines = _lines(trace)
    index, signals = next(
        (i, s) for i, s in _offs(trace) if s["Reason"] == RECOVERY and s["NodeA"] == NONE_ID
    )
    forged = UGV_OFF.encode({**signals, "NodeB": signals["NodeB"] + 1})
    lines[index] = _with(lines[index], data=forged)
    edited = _write(tmp_path, lines)
    assert any(c.name.startswith("each phase ended") for c in failures(edited, scenario))


@pytest.mark.parametrize("auth", [False, True])
def test_the_members_of_a_crashed_b_go_off_when_its_lease_runs_out(tmp_path, auth):
    """`wsan sweep faults`' seed 4 at 10 % loss with B and 5 % of the nodes crashing at
    step 20: B's member beyond the UGV's range stayed on (10 conflicts, one on at the
    end). Without B's renewals it goes off within the lease."""
    crashes = [
        NodeFault("crash", "B", at_step=20),
        NodeFault("crash", "random", at_step=20, share=0.05),
    ]
    trace, scenario = _lossy_run(tmp_path, 4, 0.1, node_faults=crashes, auth=auth)
    summary = scenario["navigation"]["summary"]
    assert summary["frequency_conflicts"] == 0 and summary["actuators_on_at_end"] == 0
    assert [c.name + ": " + c.detail for c in failures(trace, scenario)] == []


# --- the mission's last UGV_OFF, until B relays it ------------------------------------
def _jammed_ugv() -> tuple[UgvController, ListHal]:
    """The paper's UGV whose first B (7) reports A 9 and no C: it switches the triplet off
    and the mission ends ``jammed``."""
    net = ListHal()
    ugv = UgvController(net, ListHal(), CODEC, ControllerConfig())
    ugv.setup()
    net.inbox.append(CODEC.encode("LEVEL_REPLY", 7, Dest=UGV_ID, Phase=0, Level=3, IsTarget=0))
    ugv.loop()
    net.now = ugv.config.reply_window_ms
    ugv.loop()
    net.inbox.append(CODEC.encode("NB_IDS", 7, Dest=UGV_ID, Phase=0, NodeA=9, NodeC=NONE_ID))
    ugv.loop()
    assert ugv.outcome == "jammed"
    return ugv, net


def _offs_sent(net: ListHal) -> list[dict]:
    decoded = (CODEC.decode(frame) for frame in net.sent)
    return [signals for name, _, signals in decoded if name == "UGV_OFF"]


def _wait(ugv: UgvController, net: ListHal, windows: int) -> None:
    for _ in range(windows):
        net.now += ugv.config.reply_window_ms
        ugv.loop()


def test_the_last_off_goes_again_until_b_relays_it():
    """Nothing after the mission's end would switch off a B that lost its UGV_OFF."""
    ugv, net = _jammed_ugv()
    assert not ugv.finished  # waiting for B's relay
    _wait(ugv, net, 10)
    offs = _offs_sent(net)
    assert len(offs) == 1 + ugv.config.retries and all(off == offs[0] for off in offs)
    assert ugv.finished and ugv.outcome == "jammed"


def test_b_s_relay_ends_the_wait_and_nobody_else_s_does():
    ugv, net = _jammed_ugv()
    net.inbox += [CODEC.encode("NB_OFF", 9, Phase=0), CODEC.encode("NB_OFF", 7, Phase=1)]
    _wait(ugv, net, 1)
    assert not ugv.finished and len(_offs_sent(net)) == 2  # A's answer, another phase's
    net.inbox.append(CODEC.encode("NB_OFF", 7, Phase=0))
    _wait(ugv, net, 5)
    assert ugv.finished and len(_offs_sent(net)) == 2


def _silent_b_then_next_b(relayed: bool) -> tuple[UgvController, list[tuple[int, str, dict]]]:
    """The hardened UGV: B 7 never reports (its switch-off names it alone), then node 8
    answers the next request; with ``relayed``, B 7 relays that switch-off. Every frame
    the UGV sends, with the time it sent it."""
    net = ListHal()
    ugv = UgvController(net, ListHal(), CODEC, ControllerConfig(hardened=True))
    ugv.setup()
    sent: list[tuple[int, str, dict]] = []
    while net.now < 3000 and not any(name == "UGV_NB_ON" and s["Dest"] == 8 for _, name, s in sent):
        net.now += 1
        ugv.loop()
        for frame in net.sent:
            name, _, signals = CODEC.decode(frame)
            sent.append((net.now, name, signals))
            if name == "UGV_REQUEST":
                replier = 7 if signals["Phase"] == 0 else 8
                reply = {"Dest": UGV_ID, "Phase": signals["Phase"], "Level": 3, "IsTarget": 0}
                net.inbox.append(CODEC.encode("LEVEL_REPLY", replier, **reply))
            if name == "UGV_OFF" and relayed:
                net.inbox.append(CODEC.encode("NB_OFF", 7, Phase=signals["Phase"]))
        net.sent.clear()
    return ugv, sent


@pytest.mark.parametrize("relayed", [False, True])
def test_the_next_b_waits_for_the_lease_of_a_b_that_never_relayed_the_off(relayed):
    """B 7 may have switched a triplet on and crashed: its members stay on for their
    lease, and the next triplet would use their frequencies."""
    ugv, sent = _silent_b_then_next_b(relayed)
    off_ms = next(ms for ms, name, s in sent if name == "UGV_OFF")
    request_ms = max(ms for ms, name, _ in sent if name == "UGV_REQUEST")
    nb_on_ms = next(ms for ms, name, s in sent if name == "UGV_NB_ON" and s["Dest"] == 8)
    assert request_ms > off_ms
    if relayed:
        assert nb_on_ms == request_ms + ugv.config.reply_window_ms
    else:
        assert nb_on_ms == off_ms + ugv.config.stale_ms > request_ms + ugv.config.reply_window_ms


@pytest.fixture(scope="module")
def closing(tmp_path_factory):
    """The paper's mode at 10 % loss, seed 14: it reaches its target, and the UGV never
    heard B relay the last phase's UGV_OFF, which it sends again once the mission is
    over (after its request of the next phase, whose B is the target)."""
    return record_run(
        tmp_path_factory.mktemp("closing"),
        14,
        nodes=400,
        params=NavigationParams(),
        faults=ChannelFaults(loss=0.1),
    )


def test_the_last_off_sent_again_at_the_end_verifies(closing):
    trace, scenario = closing
    summary = scenario["navigation"]["summary"]
    assert summary["outcome"] == "reached"
    assert summary["frequency_conflicts"] == 0 and summary["actuators_on_at_end"] == 0
    offs = [signals for _, signals in _offs(trace)]
    last = offs[-1]
    assert offs.count(last) == 4 and offs[-4:] == [last] * 4  # once, then 3 more at the end
    assert [c.name + ": " + c.detail for c in failures(trace, scenario)] == []


def test_an_earlier_phase_s_off_again_before_the_end_fails(tmp_path, closing):
    """The first phase's UGV_OFF copied to just after the next phase's request: the UGV
    decides more after it, so it is not the closing of a mission that was over."""
    trace, scenario = closing
    lines = _lines(trace)
    first_off = _offs(trace)[0][0]
    request = next(
        i for i in range(first_off + 1, len(lines)) if _type_name(lines[i]) == "UGV_REQUEST"
    )
    copy = " ".join([lines[request].split()[0], *lines[first_off].split()[1:]])
    tampered = _write(tmp_path, [*lines[: request + 1], copy, *lines[request + 1 :]])
    details = [c.detail for c in failures(tampered, scenario) if c.name.startswith("each phase")]
    assert details and "an earlier phase's UGV_OFF again, and then line" in details[0]
