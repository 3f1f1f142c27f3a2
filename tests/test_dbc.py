"""The DBC: every message round-trips through cantools; ids carry type and sender."""

from __future__ import annotations

import re
from pathlib import Path

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsan_nav.dbc import (
    DBC_PATH,
    MAX_NODE_ID,
    NONE_ID,
    SENDER_MASK,
    TYPE_MASK,
    UGV_ID,
    load_database,
)
from wsan_nav.dbc.protocol import frequency_owner, frequency_set, ugv_ids
from wsan_nav.firmware.frames import Codec, DropReason, FrameError
from wsan_nav.firmware.hal import Frame

DB = load_database()
CODEC = Codec()
NETWORK = {
    "UGV_OFF",
    "NB_OFF",
    "NB_ACTUATE",
    "UGV_NB_ON",
    "NB_IDS",
    "UGV_REQUEST",
    "LEVEL_REPLY",
    "NB_QUERY",
    "NB_REPLY",
    "LEVEL",
    "REFLOOD",
}
INTERNAL = {"MOVE_CMD", "ADC_SAMPLE"}
AUTH = {f"{name}_AUTH" for name in NETWORK}  # every radio frame has a secured form
SIMULATION = {
    "SIM_EVENT",
    "SIM_RANGE",
    "SIM_ACTUATOR",
    "SIM_TRACE_END",
    "SIM_TIME_SYNC",
    "SIM_TIME_FUP",
}


def test_every_frame_of_the_system_is_defined():
    assert {m.name for m in DB.messages} == NETWORK | INTERNAL | AUTH | SIMULATION


def test_classic_can_extended_ids_and_metadata():
    nodes = {node.name for node in DB.nodes}
    assert nodes == {"NODE", "UGV", "ADC", "DRIVE"}
    for message in DB.messages:
        assert message.is_extended_frame and not message.is_fd
        assert 1 <= message.length <= 8
        assert message.frame_id & SENDER_MASK == 0, "sender bits are zero in the DBC id"
        assert message.frame_id < 1 << 29
        assert message.comment, f"{message.name} has no CM_ comment"
        assert set(message.senders) <= nodes
        for signal in message.signals:
            assert signal.minimum is not None and signal.maximum is not None


def test_type_mask_is_documented_in_the_dbc():
    text = DBC_PATH.read_text()
    assert f"0x{TYPE_MASK:08X}" in text
    assert TYPE_MASK == 0x1FFF8000 and SENDER_MASK == 0x7FFF


def test_at_least_16384_node_ids_and_the_ugv_fit_the_sender_bits():
    assert MAX_NODE_ID >= 16383 and UGV_ID <= SENDER_MASK


def test_priority_follows_importance():
    order = [
        "UGV_OFF",
        "NB_ACTUATE",
        "UGV_NB_ON",
        "NB_IDS",
        "UGV_REQUEST",
        "LEVEL_REPLY",
        "NB_QUERY",
        "NB_REPLY",
        "LEVEL",
    ]
    ids = [DB.get_message_by_name(name).frame_id for name in order]
    assert ids == sorted(ids)


def test_value_tables_for_enums():
    actuate = DB.get_message_by_name("NB_ACTUATE")
    frequencies = {0: "F1", 1: "F2", 2: "F3", 3: "F4", 4: "F5", 5: "F6"}
    assert dict(actuate.get_signal_by_name("Frequency").choices) == frequencies
    reply = DB.get_message_by_name("LEVEL_REPLY")
    assert reply.get_signal_by_name("Level").choices[65535] == "UNASSIGNED"


def _signal_values(message):
    return st.fixed_dictionaries(
        {s.name: st.integers(int(s.minimum), int(s.maximum)) for s in message.signals}
    )


@pytest.mark.parametrize("name", sorted(NETWORK | INTERNAL | AUTH | SIMULATION))
@settings(max_examples=40, deadline=None)
@given(data=st.data(), sender=st.integers(0, SENDER_MASK - 1))
def test_round_trip_through_cantools(name, data, sender):
    message = DB.get_message_by_name(name)
    values = data.draw(_signal_values(message))
    frame = CODEC.encode(name, sender, **values)
    assert frame.can_id & SENDER_MASK == sender
    assert frame.can_id & TYPE_MASK == message.frame_id
    assert len(frame.data) == message.length
    # cantools itself, with the mask, finds the message from the full id and decodes it
    found = DB.get_message_by_frame_id(frame.can_id)
    assert found.name == name
    assert found.decode(frame.data, decode_choices=False) == values
    decoded = CODEC.decode(frame)
    assert (decoded.name, decoded.sender, decoded.signals) == (name, sender, values)


def test_out_of_range_values_are_refused_by_cantools():
    with pytest.raises(cantools.database.EncodeError):
        CODEC.encode("LEVEL", 1, Level=65535)
    with pytest.raises(cantools.database.EncodeError):
        CODEC.encode("NB_ACTUATE", 1, Dest=3, Frequency=6, Phase=0)
    with pytest.raises(cantools.database.EncodeError):  # the id of the second UGV
        CODEC.encode("NB_ACTUATE", 1, Dest=MAX_NODE_ID + 1, Frequency=0, Phase=0)
    with pytest.raises(cantools.database.EncodeError, match="Phase is required"):
        CODEC.encode("NB_ACTUATE", 1, Dest=3, Frequency=0)
    for name, values in [("LEVEL", {"Level": -1}), ("NB_QUERY", {"Phase": 256, "Level": 1})]:
        with pytest.raises(cantools.database.EncodeError, match="outside"):
            CODEC.encode(name, 1, **values)


def test_every_ugv_has_its_own_id_and_frequencies():
    """The DBC's UGVs: ids above every node's, the first one UGV_ID, and three
    frequencies each that no other UGV's triplet uses."""
    assert ugv_ids()[0] == UGV_ID and len(ugv_ids()) == 2
    assert all(MAX_NODE_ID < ugv < NONE_ID for ugv in ugv_ids())
    sets = [frequency_set(ugv) for ugv in ugv_ids()]
    assert sets == [(0, 1, 2), (3, 4, 5)]
    assert all(frequency_owner(f) == ugv for ugv, s in zip(ugv_ids(), sets, strict=True) for f in s)


@pytest.mark.parametrize(
    "frame, reason",
    [
        (Frame(0x123, b"\x01\x00", False), DropReason.STANDARD_ID),
        (Frame(0x3FFF << 15 | 4, b"\x01\x00"), DropReason.UNKNOWN_ID),
        (
            Frame(DB.get_message_by_name("LEVEL").frame_id | 4, b"\x01\x00\x00"),
            DropReason.WRONG_LENGTH,
        ),
        (Frame(DB.get_message_by_name("LEVEL").frame_id | 4, b"\xff\xff"), DropReason.OUT_OF_RANGE),
        (
            Frame(DB.get_message_by_name("NB_ACTUATE").frame_id | 4, b"\x01\x00\x06\x00"),
            DropReason.OUT_OF_RANGE,
        ),
    ],
)
def test_decode_rejects_with_a_reason(frame, reason):
    with pytest.raises(FrameError) as error:
        CODEC.decode(frame)
    assert error.value.reason is reason


@settings(max_examples=500, deadline=None)
@given(can_id=st.integers(0, (1 << 29) - 1), data=st.binary(max_size=8), extended=st.booleans())
def test_decode_of_any_frame_either_parses_or_says_why(can_id, data, extended):
    try:
        decoded = CODEC.decode(Frame(can_id, data, extended))
    except FrameError as error:
        assert isinstance(error.reason, DropReason)
    else:
        assert decoded.sender == can_id & SENDER_MASK


def test_no_hand_packed_bytes_in_the_project():
    root = Path(__file__).resolve().parents[1]
    pattern = re.compile(r"\bstruct\.(pack|unpack)|\.to_bytes\(|int\.from_bytes\(|bitstruct")
    offenders = [
        str(path.relative_to(root))
        for package in ("firmware", "bus", "ugv", "tools", "dbc")
        for path in (root / package).rglob("*.py")
        if pattern.search(path.read_text())
    ]
    assert offenders == []
