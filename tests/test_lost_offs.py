"""Issue 14's goal under loss: a lost ``UGV_OFF`` must not leave a stale actuator.

The cases are runs that did: a B that lost both copies of ``UGV_OFF`` and the next
request (it stayed on for ten phases), and a B whose ``NB_IDS`` never reached the UGV
(it had switched a triplet on that the UGV never learned of). Each run's trace must
still verify, and the UGV's switch-off of a silent B must be told from any other."""

from __future__ import annotations

import pytest

from tests.test_verify import _DB, _frame, _lines, _type_name, _with, _write, failures, record_run
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.dbc import NONE_ID
from wsan_nav.dbc.protocol import choices
from wsan_nav.tools.faults import NodeFault
from wsan_nav.tools.navigate import NavigationParams

RECOVERY = choices("UGV_OFF", "Reason")["RECOVERY"]
UGV_OFF = _DB.get_message_by_name("UGV_OFF")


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
