"""``wsan dbc export``: a mission's traces decode in tools that match exact frame ids
(cantools without a mask, asammdf's bus logging, canmatrix) through the exported
database. Each tool is checked against the generic database decoded with the type
mask, frame by frame, and the generic database is shown to fail where the exported
one is needed (so the test cannot pass without it)."""

from __future__ import annotations

import copy
import json

import can
import cantools
import pytest

from tests.conftest import run_main
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.dbc import DBC_PATH, SENDER_MASK, load_database
from wsan_nav.dbc.concrete import device_name
from wsan_nav.tools.navigate import NavigationParams, run_navigation
from wsan_nav.tools.scenario import navigation_scenario
from wsan_nav.ugv.plant.deployment import random_deployment

asammdf = pytest.importorskip("asammdf")
canmatrix_formats = pytest.importorskip("canmatrix.formats")


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    """A 60-node mission's trace (.blf), its scenario and its exported database."""
    folder = tmp_path_factory.mktemp("export")
    deployment = random_deployment(nodes=60, width=300, height=220, seed=3, resample=True)
    trace = folder / "run.blf"
    result = run_navigation(
        deployment, resolve_bus_config("virtual"), "sched", 3, NavigationParams(), trace
    )
    assert result.reached
    scenario = folder / "run.json"
    scenario.write_text(json.dumps(navigation_scenario(deployment, result)))
    exported = folder / "field.dbc"
    status = run_main_quiet(["dbc", "export", "--scenario", scenario, "-o", exported])
    assert status == 0
    frames = [m for m in can.LogReader(str(trace)) if not m.is_error_frame]
    return folder, frames, exported


def run_main_quiet(argv) -> int:
    from wsan_nav.tools.cli import main

    return main([str(arg) for arg in argv])


def _truth(frame: can.Message) -> tuple[str, dict]:
    """The frame's meaning by the generic database, with the type mask."""
    message = load_database().get_message_by_frame_id(frame.arbitration_id)
    return message.name, message.decode(frame.data, decode_choices=False)


def test_cantools_without_a_mask_decodes_every_frame(mission):
    _, frames, exported = mission
    database = cantools.database.load_file(str(exported))  # exact ids: no mask
    generic = cantools.database.load_file(str(DBC_PATH))
    unknown_to_generic = 0
    for frame in frames:
        name, values = _truth(frame)
        message = database.get_message_by_frame_id(frame.arbitration_id)
        assert message.decode(frame.data, decode_choices=False) == values
        assert message.name in (name, f"{name}_{device_name(frame.arbitration_id & SENDER_MASK)}")
        try:
            generic.get_message_by_frame_id(frame.arbitration_id)
        except KeyError:
            unknown_to_generic += 1
    assert len(frames) > 500 and unknown_to_generic > len(frames) / 2


def test_every_device_is_a_node_of_the_database_and_sends_its_frames(mission):
    _, frames, exported = mission
    database = cantools.database.load_file(str(exported))
    devices = {node.name for node in database.nodes}
    assert {"N0", "N59", "UGV", "ADC", "DRIVE"} <= devices and "N60" not in devices
    for frame in frames:
        message = database.get_message_by_frame_id(frame.arbitration_id)
        sender = frame.arbitration_id & SENDER_MASK
        if message.name.endswith(f"_{device_name(sender)}"):
            assert message.senders == [device_name(sender)]


def test_asammdf_bus_logging_decodes_every_frame(mission):
    folder, frames, exported = mission
    mf4 = folder / "run.mf4"
    with can.Logger(str(mf4)) as writer:  # as can.logconvert writes it
        for frame in frames:
            writer(frame)

    def decoded(database) -> int:
        mdf = asammdf.MDF(str(mf4))
        extracted = mdf.extract_bus_logging({"CAN": [(str(database), 0)]})
        return sum(group.channel_group.cycles_nr for group in extracted.groups)

    assert decoded(exported) == len(frames)
    assert decoded(DBC_PATH) < len(frames) / 2  # the generic one: only node 0's ids


def test_canmatrix_loads_round_trips_and_decodes_every_frame(mission, tmp_path):
    _, frames, exported = mission
    matrix = canmatrix_formats.loadp_flat(str(exported))
    reference = cantools.database.load_file(str(exported))
    assert len(matrix.frames) == len(reference.messages)
    for frame in frames:
        found = matrix.frame_by_id(
            canmatrix_formats.canmatrix.ArbitrationId(frame.arbitration_id, extended=True)
        )
        assert found is not None, hex(frame.arbitration_id)
        values = {name: s.raw_value for name, s in found.decode(bytes(frame.data)).items()}
        assert values == _truth(frame)[1]
    again = tmp_path / "again.dbc"
    canmatrix_formats.dumpp({"": matrix}, str(again))
    back = cantools.database.load_file(str(again))
    assert sorted(m.frame_id for m in back.messages) == sorted(
        m.frame_id for m in reference.messages
    )


@pytest.mark.parametrize("suffix", ["kcd", "sym"])
def test_the_other_formats_hold_every_message(mission, tmp_path, suffix):
    folder, frames, exported = mission
    out = tmp_path / f"field.{suffix}"
    assert run_main_quiet(["dbc", "export", "--scenario", folder / "run.json", "-o", out]) == 0
    count = len(cantools.database.load_file(str(exported)).messages)
    assert len(canmatrix_formats.loadp_flat(str(out)).frames) == count
    if suffix == "kcd":  # cantools reads back its KCD (not its SYM of NB_ACTUATE_AUTH)
        database = cantools.database.load_file(str(out))
        for frame in frames:
            message = database.get_message_by_frame_id(frame.arbitration_id)
            assert message.decode(frame.data, decode_choices=False) == _truth(frame)[1]


@pytest.fixture(scope="module")
def arxml(mission):
    """The mission's database as ARXML, beside its DBC."""
    folder, frames, exported = mission
    out = folder / "field.arxml"
    assert run_main_quiet(["dbc", "export", "--scenario", folder / "run.json", "-o", out]) == 0
    return out


def test_arxml_decodes_every_frame_in_cantools_and_canmatrix(mission, arxml):
    """Both load it (cantools strictly: each path once) and read every frame of the
    trace as the generic database does, under the DBC's message names and senders."""
    _, frames, exported = mission
    reference = cantools.database.load_file(str(exported))
    database = cantools.database.load_file(str(arxml), strict=True)
    matrix = canmatrix_formats.loadp_flat(str(arxml))
    assert len(database.messages) == len(matrix.frames) == len(reference.messages)
    for frame in frames:
        values = _truth(frame)[1]
        expected = reference.get_message_by_frame_id(frame.arbitration_id)
        message = database.get_message_by_frame_id(frame.arbitration_id)
        assert message.name == expected.name
        assert message.decode(frame.data, decode_choices=False) == values
        found = matrix.frame_by_id(
            canmatrix_formats.canmatrix.ArbitrationId(frame.arbitration_id, extended=True)
        )
        assert found.name == expected.name and found.transmitters == expected.senders
        assert {name: s.raw_value for name, s in found.decode(bytes(frame.data)).items()} == values


def _signal(signal) -> tuple:
    choices = {int(value): str(text) for value, text in (signal.choices or {}).items()}
    return (
        signal.name, signal.start, signal.length, signal.byte_order, signal.is_signed,
        signal.scale, signal.offset, signal.minimum, signal.maximum, signal.unit,
        signal.comment, choices,
    )  # fmt: skip


def test_arxml_says_what_the_dbc_says_of_every_message(mission, arxml):
    """Ids, lengths, comments and every signal's layout, range, table, unit and
    comment, as cantools reads them from each file (its ARXML comments are by
    language; senders: see the next test)."""
    _, _, exported = mission
    reference = cantools.database.load_file(str(exported))
    database = cantools.database.load_file(str(arxml))
    for expected in reference.messages:
        message = database.get_message_by_name(expected.name)
        assert (message.frame_id, message.length) == (expected.frame_id, expected.length)
        assert message.comments == ({"FOR-ALL": expected.comment} if expected.comment else None)
        assert [_signal(s) for s in message.signals] == [_signal(s) for s in expected.signals]
        zero = expected.decode(bytes(expected.length))  # unused bits 0, as the DBC's
        assert message.encode(zero, strict=False) == expected.encode(zero, strict=False)


def test_arxml_writes_a_type_s_pdu_and_signals_once(mission, arxml):
    """What keeps it small and canmatrix's load linear: one PDU per message type, each
    signal once per type however many nodes send it; a frame and a triggering per
    message. cantools reads senders from I-PDU groups only, which a shared PDU cannot
    fill: its messages have none (canmatrix reads the frame ports: see above)."""
    import xml.etree.ElementTree as ET

    _, _, exported = mission
    reference = cantools.database.load_file(str(exported))
    types = {load_database().get_message_by_frame_id(m.frame_id).name for m in reference.messages}
    space = {"a": "http://autosar.org/schema/r4.0"}
    root = ET.parse(arxml).getroot()
    assert len(root.findall(".//a:I-SIGNAL-I-PDU", space)) == len(types)
    signals = sum(len(load_database().get_message_by_name(name).signals) for name in types)
    assert len(root.findall(".//a:I-SIGNAL", space)) == signals
    assert len(root.findall(".//a:CAN-FRAME", space)) == len(reference.messages)
    assert len(root.findall(".//a:CAN-FRAME-TRIGGERING", space)) == len(reference.messages)
    assert all(not m.senders for m in cantools.database.load_file(str(arxml)).messages)


def test_arxml_refuses_what_it_cannot_say():
    """A message whose payload is not its type's (the PDU it shares), and two elements
    at one path (here a message named as a PDU triggering): an error, not a file."""
    from wsan_nav.dbc.arxml import arxml_text
    from wsan_nav.dbc.concrete import concrete_database

    database = concrete_database([0, 1])
    signals = database.get_message_by_name("LEVEL_N1").signals  # shared with LEVEL_N0's
    signals[0] = copy.copy(signals[0])
    signals[0].minimum = 7
    with pytest.raises(ValueError, match="LEVEL_N1: not the layout of LEVEL"):
        arxml_text(database)
    database = concrete_database([0, 1])
    database.get_message_by_name("LEVEL_N1").name = "PDU_LEVEL"
    with pytest.raises(ValueError, match="two elements at /Cluster/CAN/CAN/PDU_LEVEL"):
        arxml_text(database)


@pytest.mark.parametrize("suffix", ["dbc", "arxml"])
def test_a_scenario_of_two_ugvs_exports_both(tmp_path, suffix):
    document = random_deployment(nodes=20, width=200, height=150, seed=1).to_json()
    document["navigation"] = {"params": {"ugvs": 2}}
    scenario = tmp_path / "s.json"
    scenario.write_text(json.dumps(document))
    out = tmp_path / f"f.{suffix}"
    assert run_main_quiet(["dbc", "export", "--scenario", scenario, "-o", out]) == 0
    names = {m.name for m in cantools.database.load_file(str(out)).messages}
    assert {"UGV_REQUEST_UGV", "UGV_REQUEST_UGV2", "LEVEL_REPLY_N19"} <= names


def _former(dbc: str, version: int = 3) -> str:
    """A scenario document of another frame-id layout (its ``dbc``, or of a format
    before the layout was named): its trace's ids mean other senders."""
    fields = ", ".join(
        part
        for part in (f'"format": {{"name": "wsan-nav scenario", "version": {version}}}', dbc)
        if part
    )
    return f'{{{fields}, "nodes": [{{"id": 0}}, {{"id": 1}}]}}'


@pytest.mark.parametrize(
    "document, output, names",
    [
        ('{"nodes": [{"id": 0}]}', "f.xls", ["--output", "f.xls"]),
        ("[1, 2]", "f.dbc", ["s.json", "not a scenario"]),
        ('{"nodes": [{"id": -1}]}', "f.dbc", ["s.json", "node ids"]),
        ('{"nodes": [{"id": 0}], "navigation": {"params": {"ugvs": 5}}}', "f.dbc", ["ugvs"]),
        ("{", "f.dbc", ["s.json"]),
        ('{"nodes": [{"id": 0}]}', "no/such/dir/f.dbc", ["--output"]),
        (_former('"dbc": "wsan-nav 1"'), "f.dbc", ["s.json", "wsan-nav 1 (15 sender bits)"]),
        (_former('"dbc": "wsan-nav 9"'), "f.arxml", ["s.json", "'wsan-nav 9'", "wsan-nav 2"]),
        (_former("", version=2), "f.dbc", ["s.json", "wsan-nav 1 (15 sender bits)"]),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(document, output, names, tmp_path, capsys):
    scenario = tmp_path / "s.json"
    scenario.write_text(document)
    argv = ["dbc", "export", "--scenario", scenario, "-o", tmp_path / output]
    status, out, err = run_main(argv, capsys)
    assert status == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    assert all(name in err for name in names), err
    assert not (tmp_path / output).exists()
