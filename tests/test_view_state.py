"""The view's state, frame by frame, from frames made here with the DBC: what each kind
of frame changes in the picture, and what it must not."""

from __future__ import annotations

import numpy as np
import pytest

from wsan_nav.bus.channels import INTERNAL, NETWORK, SIMULATION
from wsan_nav.bus.trace import TraceFrame
from wsan_nav.dbc import NONE_ID, SIM_SENDER, UGV_ID
from wsan_nav.dbc.protocol import choices
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.trace.records import Record, decode
from wsan_nav.tools.view.state import Field, MissionState

CODEC = Codec()
EVENT = choices("SIM_EVENT", "Event")


def _record(t: float, name: str, sender: int, channel: str = NETWORK, **signals) -> Record:
    frame = CODEC.encode(name, sender, **signals)
    record = decode(TraceFrame(1, t, channel, frame.can_id, True, frame.data), CODEC)
    assert isinstance(record, Record)
    return record


def _field(**changes) -> Field:
    positions = np.column_stack([np.arange(6) * 10.0, np.zeros(6)])
    values = dict(
        positions=positions, field_nodes=5, rc=15.0, width=60.0, height=10.0,
        targets=frozenset({0}), attackers={5: "sinkhole"}, start=(50.0, 5.0), step=4.0,
        listeners=8, bitrates={},
    )  # fmt: skip
    return Field(**{**values, **changes})


def test_levels_follow_each_nodes_last_level_frame_and_a_reboot_forgets_it():
    state = MissionState(_field())
    for t, node, level in [(0.001, 0, 0), (0.002, 1, 3), (0.003, 1, 1), (0.004, 2, 2)]:
        state.apply(_record(t, "LEVEL", node, Level=level))
    assert list(state.levels[:5]) == [0, 1, 2, -1, -1]
    sim = _record(0.01, "SIM_EVENT", SIM_SENDER, SIMULATION, Event=EVENT["CRASH"], Node=1, Step=0)
    state.apply(sim)
    assert state.down == {1} and state.faults == [(0.01, "crash", 1)]
    state.apply(
        _record(0.02, "SIM_EVENT", SIM_SENDER, SIMULATION, Event=EVENT["REBOOT"], Node=1, Step=0)
    )
    assert state.down == set() and state.levels[1] == -1  # no level until it floods again


def test_the_triplet_is_bs_answer_to_the_ugv_and_ends_with_its_off():
    state = MissionState(_field())
    state.apply(_record(0.1, "UGV_NB_ON", UGV_ID, Dest=2, Phase=0, Beacon=0))
    state.apply(_record(0.11, "UGV_NB_ON", UGV_ID, Dest=2, Phase=0, Beacon=0))  # a repeat
    state.apply(_record(0.12, "NB_IDS", 3, Dest=UGV_ID, Phase=0, NodeA=1, NodeC=4))  # not B
    assert state.phases == 1 and state.triplet is None
    state.apply(_record(0.13, "NB_IDS", 2, Dest=UGV_ID, Phase=0, NodeA=NONE_ID, NodeC=4))
    assert {role: node for role, (node, _) in state.triplet.members.items()} == {"B": 2, "C": 4}
    assert [f for _, f in state.triplet.members.values()] == ["F2", "F3"]
    off = dict(Phase=0, NodeA=NONE_ID, NodeB=2, NodeC=4, Reason=0)
    state.apply(_record(0.5, "UGV_OFF", 4, **off))  # only the UGV's off ends the phase
    assert state.triplet is not None
    state.apply(_record(0.5, "UGV_OFF", UGV_ID, **off))
    assert state.triplet is None and state.ended is not None
    state.apply(_record(0.6, "UGV_NB_ON", UGV_ID, Dest=4, Phase=1, Beacon=0))
    state.apply(_record(0.61, "NB_IDS", 4, Dest=UGV_ID, Phase=1, NodeA=2, NodeC=NONE_ID))
    assert state.phases == 2 and state.triplet.phase == 1
    state.apply(_record(0.9, "UGV_NB_ON", UGV_ID, Dest=3, Phase=2, Beacon=0))  # its OFF lost
    assert state.phases == 3 and state.triplet is None  # the last phase's triplet is off


def test_the_path_is_the_start_plus_each_move_and_readings_need_a_whole_set():
    state = MissionState(_field())
    quarter = 1 << 14  # a quarter turn: +y
    state.apply(_record(1.0, "MOVE_CMD", UGV_ID, INTERNAL, Seq=0, Heading=0, Distance=1024))
    state.apply(_record(1.1, "MOVE_CMD", UGV_ID, INTERNAL, Seq=1, Heading=quarter, Distance=512))
    assert state.path[0] == (50.0, 5.0)
    assert state.path[1] == pytest.approx((54.0, 5.0)) and state.path[2] == pytest.approx(
        (54.0, 7.0)
    )
    codes = [[j * 10 + k for k in range(3)] for j in range(9)]
    flat = [code for row in codes for code in row]
    parts = [flat[i : i + 4] + [0] * (4 - len(flat[i : i + 4])) for i in range(0, len(flat), 4)]
    for part, four in enumerate(parts):
        state.apply(
            _record(1.2, "ADC_SAMPLE", 1, INTERNAL, Seq=3, Part=part, Set=1,
                    **{f"Code{k + 1}": code for k, code in enumerate(four)})
        )  # fmt: skip
        assert (state.readings is None) == (part < len(parts) - 1)
    assert state.readings == [tuple(row) for row in codes]


def test_an_attackers_frames_mark_it_and_never_pass_as_the_fields():
    spoofed = _record(0.3, "LEVEL", 3, Level=0)  # the attacker, as node 3
    key = (300, spoofed.frame.can_id, bytes(spoofed.frame.data))
    state = MissionState(_field(attack_frames={key: 5}))
    state.apply(_record(0.2, "LEVEL", 3, Level=4))
    state.apply(spoofed)
    assert state.levels[3] == 4 and state.attackers_heard == {5} and state.attack_frames == 1


def test_the_load_strip_counts_every_window_from_the_first():
    state = MissionState(_field(), window_s=0.1)
    for t in (0.05, 0.06, 0.45):
        state.apply(_record(t, "LEVEL", 1, Level=1))
    starts, loads = state.load(NETWORK)
    assert np.allclose(starts, [0.0, 0.1, 0.2, 0.3, 0.4])
    assert loads[0] == pytest.approx(2 * loads[4]) and list(loads[1:4]) == [0, 0, 0]
