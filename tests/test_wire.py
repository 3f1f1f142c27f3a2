"""The bit-timed bus (``bus/wire.py``): CAN arbitration and serialisation, checked by
their invariants on random traffic, and a whole mission at a bitrate, checked from its
trace alone (frame lengths by ``frame_bits``, no overlap on a channel)."""

from __future__ import annotations

import json

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import mission_file_refusal, rehearsal_programs_refuse, run_main
from wsan_nav.bus.trace import read_trace
from wsan_nav.bus.wire import Bitrates, Wire, parse_bitrate
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.trace.busload import frame_bits

SUBMITTED: dict[int, int] = {}  # id(message) -> the ms it was sent (python-can's slots)


def _wire(bitrate=125_000) -> tuple[Wire, list[can.Message]]:
    wire, out = Wire(bitrate, frame_bits, lambda can_id: can_id >> 15), []
    return wire, out


def _send(wire, out, can_id, at_ms, data=b"\x01\x02", owner="dev"):
    message = can.Message(arbitration_id=can_id, is_extended_id=True, data=data)
    SUBMITTED[id(message)] = at_ms
    wire.submit(owner, out.append, message, at_ms)


def _run(wire, until_ms=10_000):
    now = 0
    while (event := wire.next_event_ms()) is not None and event <= until_ms:
        now = max(now, event)
        wire.advance(now)


def _length_s(message, bitrate):
    return frame_bits(message.arbitration_id, True, bytes(message.data)) / bitrate


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 30), st.integers(1, 0x1FFFFFFF), st.binary(max_size=8)),
        min_size=1,
        max_size=40,
    ),
    st.sampled_from([10_000, 125_000, 500_000, 1_000_000]),
)
def test_frames_never_overlap_and_the_lowest_waiting_id_wins(sends, bitrate):
    wire, out = _wire(bitrate)
    for at_ms, can_id, data in sorted(sends, key=lambda s: s[0]):
        _send(wire, out, can_id, at_ms, data, owner=can_id & 0xF)  # 16 devices
    _run(wire)
    assert len(out) == len(sends) == wire.frames
    spans = [(m.timestamp - _length_s(m, bitrate), m.timestamp, m) for m in out]
    for (_, end, _), (start, _, _) in zip(spans, spans[1:], strict=False):
        assert start >= end - 1e-9  # one frame at a time
    heads = {}  # each device's frames in the order it sent them
    for _, can_id, _ in sorted(sends, key=lambda s: s[0]):
        heads.setdefault(can_id & 0xF, []).append(can_id)
    assert all(
        [m.arbitration_id for m in out if m.arbitration_id & 0xF == dev] == sent
        for dev, sent in heads.items()
    ), "a device's frames keep their order"
    for index, (start, _, message) in enumerate(spans):
        assert start >= SUBMITTED[id(message)] / 1000 - 1e-9  # not before it was sent
        later = [m for _, _, m in spans[index + 1 :]]
        devices_first = {}  # each other device's oldest frame still waiting when it began
        for m in later:
            if SUBMITTED[id(m)] / 1000 <= start + 1e-9:
                devices_first.setdefault(m.arbitration_id & 0xF, m)
        rivals = [m for dev, m in devices_first.items() if dev != message.arbitration_id & 0xF]
        assert all(m.arbitration_id >= message.arbitration_id for m in rivals), "priority"
    for (_, end, _), (start, _, nxt) in zip(spans, spans[1:], strict=False):
        idle_from = max(end, SUBMITTED[id(nxt)] / 1000)
        assert start <= idle_from + 1e-6  # never idle while a frame waits


def test_a_frame_on_the_wire_finishes_before_a_higher_priority_one():
    wire, out = _wire()
    _send(wire, out, 0x500, 0, owner="a")
    _send(wire, out, 0x100, 0, owner="b")  # the same instant: arbitration, 0x100 first
    _run(wire, 0)
    _send(wire, out, 0x001, 1, owner="c")  # while 0x500 is on the wire: it waits for its end
    _run(wire)
    assert [m.arbitration_id for m in out] == [0x100, 0x500, 0x001]
    first = frame_bits(0x100, True, b"\x01\x02") / 125_000
    assert out[0].timestamp == pytest.approx(first, abs=1e-9)
    delays = wire.report(10, str)["queueing"]
    assert delays[str(0x500 >> 15)]["worst_ms"] == pytest.approx(first * 1000, abs=1e-6)


def test_a_device_sends_its_frames_in_order_whatever_their_ids():
    wire, out = _wire()
    _send(wire, out, 0x700, 0, owner="a")
    _send(wire, out, 0x100, 0, owner="a")  # behind its own 0x700, in its FIFO
    _send(wire, out, 0x300, 0, owner="b")
    _run(wire)
    assert [m.arbitration_id for m in out] == [0x300, 0x700, 0x100]


def test_frames_of_a_device_that_lost_power_are_dropped_but_the_one_on_the_wire_ends():
    wire, out = _wire()
    for can_id in (0x10, 0x20, 0x30):
        _send(wire, out, can_id, 0, owner="crashed")
    _run(wire, 0)
    wire.cancel("crashed")
    _run(wire)
    assert [m.arbitration_id for m in out] == [0x10] and wire.unsent == {0x20: 1, 0x30: 1}


@pytest.mark.parametrize(
    ("text", "rate"), [("500k", 500_000), ("1M", 1_000_000), ("83333", 83_333), ("12.5k", 12_500)]
)
def test_bitrates_are_read_as_can_tools_write_them(text, rate):
    assert parse_bitrate(text) == rate
    assert Bitrates.parse(f"net={text}") == Bitrates(net=rate)


@pytest.mark.parametrize(
    "bad",
    [
        "0",
        "2M",
        "fast",
        "500kk",
        "-1k",
        "1.5",
        "net=1M,net=1M",
        "bus=1M",
        "",
        "nan",
        "inf",
        "1e400",
    ],
)
def test_a_bad_bitrate_is_one_line_naming_the_option(bad, capsys):
    status, out, err = run_main(["navigate", "--bitrate", bad], capsys)
    assert status == 2 and "--bitrate" in err and "Traceback" not in err


def test_threads_refuse_a_bit_timed_bus(capsys):
    status, _, err = run_main(["navigate", "--bitrate", "500k", "--runtime", "threads"], capsys)
    assert status == 2 and "bitrate" in err and "sched" in err


def test_a_mission_at_500k_reaches_and_its_trace_never_overlaps_on_a_channel(tmp_path, capsys):
    trace, scenario = tmp_path / "run.log", tmp_path / "run.json"
    argv = ["navigate", "--nodes", "150", "--area", "500x400", "--resample", "--seed", "2"]
    status, out, err = run_main(
        [*argv, "--bitrate", "500k", "--trace", trace, "--scenario-out", scenario, "--json"],
        capsys,
    )
    assert status == 0, err
    result = json.loads(out)
    assert result["reached"] and set(result["bus"]) == {"net", "ugv"}
    assert 0 < result["bus"]["net"]["load"] < 1 and result["bus"]["ugv"]["peak_load_10ms"] <= 1
    ends: dict[str, float] = {}
    for frame in read_trace(trace):
        if frame.channel == "sim" or getattr(frame, "can_id", None) is None:
            continue
        start = frame.timestamp - frame_bits(frame.can_id, frame.extended, frame.data) / 500_000
        assert start >= ends.get(frame.channel, 0.0) - 1e-6, frame
        ends[frame.channel] = frame.timestamp
    status, out, err = run_main(["trace", "verify", trace, "--scenario", scenario], capsys)
    assert status == 3 and " 0 failed" in out, out + err  # not in full: readings unchecked
    assert "bit-timed bus" in out  # the delivery-time checks say why they skip
    assert "PASS  outcome as reported" in out and "phase by phase" not in out  # all rebuilt
    status, out, err = run_main(["trace", "stats", trace, "--bitrate", "500k", "--json"], capsys)
    assert status == 0, err
    loads = json.loads(out)["bus_load"]
    assert all(loads[channel]["500000"]["busy_peak"] <= 1 + 1e-9 for channel in ("net", "ugv"))
    assert loads["net"]["500000"]["busy_peak"] > 0.99  # Algorithm 1's flood fills the bus
    untimed = run_main([*argv, "--json"], capsys)
    assert json.loads(untimed[1])["bus"] == {}


def _mission(**mode):
    from wsan_nav.tools.mission import make_mission
    from wsan_nav.tools.navigate import NavigationParams
    from wsan_nav.ugv.plant.deployment import random_deployment

    deployment = random_deployment(nodes=100, width=400, height=300, seed=1, resample=True)
    return make_mission(deployment, 1, NavigationParams(), **mode)


def test_a_mission_file_keeps_its_bitrates_and_an_untimed_one_has_none(tmp_path):
    from wsan_nav.tools.mission import load_mission, write_mission

    timed = write_mission(_mission(bitrates=Bitrates(net=250_000)), tmp_path / "timed.json")
    assert load_mission(timed).bitrates == Bitrates(net=250_000)
    assert not load_mission(timed).paper_mode
    plain = write_mission(_mission(), tmp_path / "plain.json")
    assert "bitrates" not in json.loads(plain.read_text())["mission"]
    assert load_mission(plain).bitrates == Bitrates() and load_mission(plain).paper_mode


@pytest.mark.parametrize("bad", [{"net": 0}, {"net": 2_000_000}, {"net": 5e5}, {"bus": 1000}, [1]])
def test_a_bad_bitrate_in_a_mission_file_is_one_line_naming_the_key(bad, tmp_path):
    message = mission_file_refusal(_mission(), tmp_path / "m.json", "bitrates", bad)
    assert "mission.bitrates" in message


def test_a_rehearsal_program_refuses_a_bit_timed_mission(tmp_path, capsys):
    from wsan_nav.tools.mission import write_mission

    path = write_mission(_mission(bitrates=Bitrates(ugv=125_000)), tmp_path / "m.json")
    rehearsal_programs_refuse(path, capsys, "no bit timing")


def test_verify_still_catches_a_forged_level_in_a_bit_timed_trace(tmp_path, capsys):
    trace, scenario = tmp_path / "run.log", tmp_path / "run.json"
    argv = ["navigate", "--nodes", "100", "--area", "400x300", "--resample", "--bitrate", "125k"]
    status, _, err = run_main([*argv, "--trace", trace, "--scenario-out", scenario], capsys)
    assert status == 0, err
    lines = trace.read_text().splitlines()
    level = f" net0 {Codec().frame_id('LEVEL', 0) >> 16:04X}"  # a LEVEL, by its type's digits
    index = next(i for i, line in enumerate(lines) if level in line and "#03" in line)
    lines[index] = lines[index].replace("#03", "#01", 1)  # a level 3 claimed as 1
    forged = tmp_path / "forged.log"
    forged.write_text("\n".join(lines) + "\n")
    status, out, _ = run_main(["trace", "verify", forged, "--scenario", scenario], capsys)
    assert status == 1 and "FAIL  level frames explained" in out


def test_levels_alone_on_a_bit_timed_network_still_equal_bfs(capsys):
    argv = ["levels", "--nodes", "200", "--area", "500x400", "--resample", "--json"]
    status, out, err = run_main([*argv, "--bitrate", "net=50k"], capsys)
    assert status == 0, err
    result = json.loads(out)
    assert result["levels_match_bfs"] and result["bus"]["net"]["bitrate"] == 50_000
    assert result["bus"]["net"]["queueing"]["LEVEL"]["worst_ms"] > 0


def test_the_default_mission_uses_under_half_of_a_125k_ugv_channel(capsys):
    status, out, err = run_main(["navigate", "--bitrate", "ugv=125k"], capsys)
    assert status == 0, err
    (line,) = [line for line in out.splitlines() if line.startswith("bus ugv")]
    load = float(line.split("load ")[1].split("%")[0])
    assert 0 < load < 50, line
    assert "bus net" not in out  # the network not bit-timed: no report for it


def _stale_run(tmp_path, capsys):
    """An authenticated field on a bus far too slow for it: frames go stale waiting."""
    trace, scenario = tmp_path / "run.log", tmp_path / "run.json"
    argv = ["navigate", "--nodes", "60", "--area", "300x250", "--resample", "--auth"]
    status, _, err = run_main(
        [*argv, "--bitrate", "net=10k", "--trace", trace, "--scenario-out", scenario], capsys
    )
    assert status in (0, 1), err
    return trace, scenario


def test_verify_tells_honest_stale_frames_from_forged_ones_on_a_slow_bus(tmp_path, capsys):
    import importlib

    from wsan_nav.tools.trace.records import load

    trace, scenario = _stale_run(tmp_path, capsys)
    status, out, err = run_main(["trace", "verify", trace, "--scenario", scenario], capsys)
    assert status == 3 and " 0 failed" in out, out + err  # no FAIL, not verified in full
    assert "UNCHECKED  Algorithm 2, phase by phase: on a bit-timed bus" in out
    model = importlib.import_module("wsan_nav.tools.trace.verify.model")
    events = importlib.import_module("wsan_nav.tools.trace.verify.events")
    records, _ = load(trace)
    classified = events.events(records, model.load_scenario(json.loads(scenario.read_text())))
    stale = [event for event in classified if event.stale]
    assert stale and not any(event.accepted for event in stale)
    lines = trace.read_text().splitlines()
    index = stale[0].line - 1
    ident, data = lines[index].split()[2].split("#")
    forged = f"{data[:-2]}{int(data[-2:], 16) ^ 0x01:02X}"  # one bit of its MAC
    lines[index] = lines[index].replace(f"{ident}#{data}", f"{ident}#{forged}")
    tampered = tmp_path / "tampered.log"
    tampered.write_text("\n".join(lines) + "\n")
    status, out, _ = run_main(["trace", "verify", tampered, "--scenario", scenario], capsys)
    assert status == 1 and "bad MAC or stale, and no attacker's" in out
