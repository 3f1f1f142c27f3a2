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
    FORMER_LAYOUTS,
    MAX_NODE_ID,
    NONE_ID,
    SENDER_BITS,
    SENDER_MASK,
    TYPE_MASK,
    UGV_ID,
    dbc_version,
    load_database,
    stream_id,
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
    assert TYPE_MASK == 0x1FFE0000 and SENDER_MASK == 0x1FFFF


def test_at_least_100000_node_ids_and_the_ugvs_fit_the_sender_bits():
    assert MAX_NODE_ID >= 100_000 and UGV_ID < NONE_ID == SENDER_MASK


def test_every_message_type_fits_the_type_bits():
    types = [message.frame_id >> SENDER_BITS for message in DB.messages]
    assert max(types) < 1 << (29 - SENDER_BITS) and len(set(types)) == len(types)


#: the signals that hold a node id (or a UGV's, or NONE)
NODE_SIGNALS = {"Dest", "NodeA", "NodeB", "NodeC", "Node"}


def _node_signals():
    return [(m, s) for m in DB.messages for s in m.signals if s.name in NODE_SIGNALS]


def test_every_node_id_signal_is_as_wide_as_the_sender_bits_and_names_the_dbcs_ids():
    """The DBC holds the layout: its node-id signals, ranges and tables agree with the
    sender bits (a signal a bit short would wrap node 100,000 to another node)."""
    assert len(_node_signals()) >= 14
    for message, signal in _node_signals():
        where = f"{message.name}.{signal.name}"
        assert signal.length == SENDER_BITS, where
        assert signal.maximum in (MAX_NODE_ID, UGV_ID, NONE_ID), where
        named = {str(name): value for value, name in (signal.choices or {}).items()}
        assert named.get("NONE", NONE_ID) == NONE_ID and named.get("UGV", UGV_ID) == UGV_ID, where
    assert f"nodes 0..{MAX_NODE_ID}" in DBC_PATH.read_text()


@pytest.mark.parametrize("node", [100_000, MAX_NODE_ID])
def test_a_node_id_of_100000_round_trips_through_every_node_signal_and_the_frame_id(node):
    for message, signal in _node_signals():
        if signal.minimum > node:  # a response's Dest names a UGV: its sender is the node
            values = {s.name: int(s.minimum) for s in message.signals}
        else:
            values = {s.name: int(s.minimum) for s in message.signals} | {signal.name: node}
        frame = CODEC.encode(message.name, node, **values)
        decoded = CODEC.decode(frame)
        assert (decoded.name, decoded.sender, decoded.signals) == (message.name, node, values)


def test_ids_above_the_layouts_are_refused():
    with pytest.raises(ValueError, match="sender id 131072 does not fit"):
        CODEC.frame_id("LEVEL", SENDER_MASK + 1)
    with pytest.raises(cantools.database.EncodeError):
        CODEC.encode("NB_REPLY", 1, Dest=MAX_NODE_ID + 1, Phase=0, Level=1)
    with pytest.raises(cantools.database.EncodeError):
        CODEC.encode("UGV_OFF", UGV_ID, Phase=0, NodeA=SENDER_MASK + 1, NodeB=1, NodeC=2, Reason=0)


def test_the_ugvs_random_streams_are_seeded_as_in_the_first_layout():
    """A seed's run is the same run whatever the layout: the UGVs' tie-break and
    turn-taking streams are seeded with the ids they had in wsan-nav 1."""
    assert [stream_id(ugv) for ugv in ugv_ids()] == [32766, 32765]
    assert stream_id(0) == 0 and stream_id(MAX_NODE_ID) == MAX_NODE_ID


def test_the_dbc_names_its_layout_and_the_former_ones():
    """A file of a former layout is told by its name (see test_trace_files, test_verify)."""
    assert dbc_version() == "wsan-nav 2" and dbc_version() not in FORMER_LAYOUTS
    assert FORMER_LAYOUTS == {"wsan-nav 1": 15}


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
        (Frame(TYPE_MASK | 4, b"\x01\x00"), DropReason.UNKNOWN_ID),
        (
            Frame(DB.get_message_by_name("LEVEL").frame_id | 4, b"\x01\x00\x00"),
            DropReason.WRONG_LENGTH,
        ),
        (Frame(DB.get_message_by_name("LEVEL").frame_id | 4, b"\xff\xff"), DropReason.OUT_OF_RANGE),
        (
            Frame(DB.get_message_by_name("NB_ACTUATE").frame_id | 4, b"\x01\x00\x0c\x00"),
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
    # the bus load reads a frame's bits as one number for its CRC and stuff bits: it
    # packs no signal
    reads_bits = {"tools/trace/busload.py"}
    offenders = [
        str(path.relative_to(root))
        for package in ("firmware", "bus", "ugv", "tools", "dbc")
        for path in (root / package).rglob("*.py")
        if pattern.search(path.read_text())
    ]
    assert sorted(set(offenders) - reads_bits) == []
