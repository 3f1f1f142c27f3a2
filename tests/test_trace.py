"""Traces: recording in every format, standard tools, stats, verify, replay, bad input."""

from __future__ import annotations

import json
import random
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import run_main
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.trace import LOG_NAMES, TraceFrame, TraceProblem, read_trace
from wsan_nav.dbc import TYPE_MASK, UGV_ID
from wsan_nav.tools.cli import main
from wsan_nav.tools.navigate import run_navigation
from wsan_nav.tools.scenario import navigation_scenario
from wsan_nav.tools.trace.busload import frame_bits, stuffed_length
from wsan_nav.tools.trace.records import load
from wsan_nav.tools.trace.replay import replay
from wsan_nav.tools.trace.stats import trace_stats
from wsan_nav.tools.trace.verify import verify
from wsan_nav.ugv.plant.deployment import random_deployment

ROOT = Path(__file__).resolve().parents[1]


def _run(tmp_path, seed=2, suffix=".log", nodes=50):
    deployment = random_deployment(nodes, 300, 200, density=10, seed=seed, resample=True)
    trace = tmp_path / f"run-{seed}{suffix}"
    result = run_navigation(deployment, resolve_bus_config(), "sched", seed, trace_path=trace)
    scenario = tmp_path / f"run-{seed}.json"
    scenario.write_text(json.dumps(navigation_scenario(deployment, result)))
    return deployment, result, trace, scenario


def _frames(path):
    items = list(read_trace(path))
    assert not [i for i in items if isinstance(i, TraceProblem)]
    return items


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("trace"))


def test_every_format_round_trips(tmp_path, recorded):
    _, result, reference_path, _ = recorded
    reference = _frames(reference_path)
    assert len(reference) == result.frames
    assert {f.channel for f in reference} == {"net", "ugv"}
    for suffix in (".asc", ".blf", ".csv", ".trc"):
        _, again, path, _ = _run(tmp_path, suffix=suffix)
        frames = _frames(path)
        assert again.path == result.path
        assert [(f.can_id, f.extended, f.data, f.channel) for f in frames] == [
            (f.can_id, f.extended, f.data, f.channel) for f in reference
        ], suffix
        assert all(
            abs(a.timestamp - b.timestamp) < 1e-3 for a, b in zip(frames, reference, strict=True)
        )


def test_log_lines_are_candump_format(recorded):
    pattern = re.compile(
        r"^\(\d+\.\d{6}\) \w{1,15} ([0-9A-F]{3}|[0-9A-F]{8})#([0-9A-F]{2}){0,8}( [RT])?$"
    )
    lines = recorded[2].read_text().splitlines()
    assert lines and all(pattern.match(line) for line in lines)
    stamps = [float(line[1 : line.index(")")]) for line in lines]
    assert stamps == sorted(stamps), "timestamps are monotone"


def test_same_seed_byte_identical_and_trace_does_not_change_the_run(tmp_path, recorded):
    deployment, result, trace, _ = recorded
    _, again, trace_again, _ = _run(tmp_path)
    assert trace.read_bytes() == trace_again.read_bytes()
    untraced = run_navigation(deployment, resolve_bus_config(), "sched", 2)
    for key in ("reached", "phases", "steps", "distance", "R", "frames_by_type"):
        assert getattr(untraced, key) == getattr(result, key)
    assert untraced.path == result.path and untraced.triplets == result.triplets


@pytest.mark.parametrize("seed", range(4))
def test_metrics_from_the_trace_equal_the_live_metrics(tmp_path, seed):
    deployment, result, trace, scenario = _run(tmp_path, seed=seed)
    records, problems = load(trace)
    assert problems == []
    stats = trace_stats(records, nodes=deployment.n)
    assert stats.by_type == result.frames_by_type
    assert stats.alg1_messages == result.levels.broadcasts
    assert stats.alg1_messages_per_node["mean"] == pytest.approx(
        result.levels.messages_per_node["mean"]
    )
    assert stats.by_type.get("MOVE_CMD", 0) == result.steps
    assert stats.by_type["NB_IDS"] == result.phases
    checks = verify(records, problems, json.loads(scenario.read_text()))
    assert all(check.passed for check in checks), [c for c in checks if not c.passed]


def test_standard_tools_read_our_traces(tmp_path, recorded):
    trace = recorded[2]
    lines = trace.read_text().splitlines()
    decoded = subprocess.run(
        [
            sys.executable,
            "-m",
            "cantools",
            "decode",
            "-m",
            f"0x{TYPE_MASK:08X}",
            str(ROOT / "dbc/wsan.dbc"),
        ],
        stdin=trace.open(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert decoded.returncode == 0
    assert "Unknown frame id" not in decoded.stdout
    assert decoded.stdout.count("::") == len(lines)
    converted = tmp_path / "converted.asc"
    subprocess.run(
        [sys.executable, "-m", "can.logconvert", str(trace), str(converted)],
        check=True,
        capture_output=True,
        timeout=120,
    )
    assert [(f.can_id, f.data) for f in _frames(converted)] == [
        (f.can_id, f.data) for f in _frames(trace)
    ]
    played = subprocess.run(
        [
            sys.executable,
            "-m",
            "can.player",
            "-i",
            "virtual",
            "-c",
            "replay-test",
            "--ignore-timestamps",
            "-v",
            str(trace),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert played.returncode == 0, played.stderr
    assert played.stdout.count("Timestamp") >= len(lines)


def test_replay_feeds_a_bus(recorded):
    trace = recorded[2]
    config = resolve_bus_config("virtual")
    listener = config.open()
    try:
        sent, problems = replay(trace, config, realtime=False, only="ugv")
        received = []
        while (message := listener.recv(timeout=0)) is not None:
            received.append(message)
    finally:
        listener.shutdown()
    expected = [f for f in _frames(trace) if f.channel == "ugv"]
    assert problems == [] and sent == len(expected) == len(received)
    assert [m.arbitration_id for m in received] == [f.can_id for f in expected]


def test_frame_bits_with_stuffing():
    # all-zero standard frame, no data: 34 zero bits before stuffing need 6 stuff bits
    assert frame_bits(0x000, False, b"") == 34 + 6 + 13
    assert stuffed_length(0b111111, 6) == 7
    assert stuffed_length(0b010101, 6) == 6
    assert stuffed_length(0b0000011110, 10) == 12  # the stuff bit starts the ones' run
    # unstuffed lengths are the textbook 47 + 8n and 67 + 8n; stuffing only adds
    for data in (b"", b"\x55" * 8, b"\x00" * 8, b"\xff" * 3):
        n = len(data)
        assert 47 + 8 * n <= frame_bits(0x2AA, False, data) <= 47 + 8 * n + (34 + 8 * n - 1) // 4
        assert (
            67 + 8 * n <= frame_bits(0x0AAAAAAA, True, data) <= 67 + 8 * n + (54 + 8 * n - 1) // 4
        )


def _reference_frame_bits(can_id: int, extended: bool, data: bytes, remote: bool) -> int:
    """ISO 11898-1 bit by bit: the frame's bits as a list, CRC-15 one bit at a time,
    then stuffing, one bit at a time (an independent reference for ``frame_bits``)."""

    def bits(value: int, width: int) -> list[int]:
        return [(value >> shift) & 1 for shift in range(width - 1, -1, -1)]

    if extended:
        head = [0, *bits(can_id >> 18, 11), 1, 1, *bits(can_id & 0x3FFFF, 18), int(remote), 0, 0]
    else:
        head = [0, *bits(can_id, 11), int(remote), 0, 0]
    head += bits(len(data), 4)
    for byte in b"" if remote else data:
        head += bits(byte, 8)
    crc = 0
    for bit in head:
        feedback = bit ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        crc ^= 0x4599 if feedback else 0
    head += bits(crc, 15)
    length, run, last = 0, 0, None
    for bit in head:
        length += 1
        run, last = (run + 1 if bit == last else 1), bit
        if run == 5:
            length, run, last = length + 1, 1, 1 - bit
    return length + 13  # CRC and ACK delimiters, ACK slot, EOF, interframe space


def test_frame_bits_equal_a_bit_by_bit_reference():
    rng = random.Random(11)
    for _ in range(20_000):
        extended = rng.random() < 0.7
        can_id = rng.choice([0, (1 << (29 if extended else 11)) - 1, rng.getrandbits(29)])
        can_id &= (1 << (29 if extended else 11)) - 1
        data = bytes(rng.choice([0, 0xFF, rng.getrandbits(8)]) for _ in range(rng.randrange(9)))
        remote = rng.random() < 0.1
        assert frame_bits(can_id, extended, data, remote) == _reference_frame_bits(
            can_id, extended, data, remote
        ), (hex(can_id), extended, data.hex(), remote)


def test_bad_traces_are_reported_with_line_numbers(tmp_path, recorded, capsys):
    trace = recorded[2]
    lines = trace.read_text().splitlines()
    broken = (
        lines[:3]
        + ["(garbage", "(1.0) net 1FFFFFFF#00 R", "(1.0) net 00480005#000000 R"]
        + lines[3:6]
    )
    path = tmp_path / "broken.log"
    path.write_text("\n".join(broken) + "\n")
    assert main(["trace", "decode", str(path)]) == 1
    out, err = capsys.readouterr()
    assert len(out.strip().splitlines()) == 6
    assert "line 4:" in err and "line 5:" in err and "unknown_id" in err
    assert "line 6:" in err and "wrong_length" in err
    assert main(["trace", "stats", str(path)]) == 1
    empty = tmp_path / "empty.log"
    empty.write_text("")
    assert main(["trace", "stats", str(empty)]) == 1
    assert "incomplete trace: empty file" in capsys.readouterr().err
    blf = tmp_path / "cut.blf"
    blf.write_bytes(b"LOGG" + b"\x00" * 40)
    items = list(read_trace(blf))
    assert all(isinstance(i, (TraceFrame, TraceProblem)) for i in items)


@pytest.mark.parametrize(
    "args",
    [
        ["trace", "decode", "/no/such.log"],
        ["trace", "stats", "file.xyz"],
        ["trace", "verify", "/no/such.log", "--scenario", "/no/such.json"],
        ["trace", "stats", "x.log", "--bitrate", "fast"],
        ["trace", "replay", "/no/such.log", "--interface", "nope"],
    ],
)
def test_trace_cli_bad_input(args, capsys):
    status, _, err = run_main(args, capsys)
    assert status == 2 and len(err.strip().splitlines()) == 1, err


def test_verify_cli_passes_and_fails_clearly(tmp_path, recorded, capsys):
    _, _, trace, scenario = recorded
    assert main(["trace", "verify", str(trace), "--scenario", str(scenario)]) == 0
    assert "0 failed" in capsys.readouterr().out
    garbage = tmp_path / "garbage.json"
    garbage.write_text('{"nodes": "none"}')
    assert main(["trace", "verify", str(trace), "--scenario", str(garbage)]) == 1
    assert "FAIL  scenario" in capsys.readouterr().out


def test_stats_cli_text_and_json(recorded, capsys):
    trace = recorded[2]
    assert main(["trace", "stats", str(trace), "--bitrate", "125k,1M"]) == 0
    text = capsys.readouterr().out
    assert "Alg. 1 msgs/node" in text and "125000 bit/s" in text and "by phase" in text
    assert main(["trace", "stats", str(trace), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    *frames, end = trace.read_text().splitlines()
    assert f" {LOG_NAMES['sim']} 05C7FFFF#" in end, "the last line is the end-of-trace record"
    assert data["frames"] == len(frames) and data["problems"] == []


def test_decode_raw_shows_each_frame_as_candump_wrote_it(recorded, capsys):
    _, _, trace, _ = recorded
    assert main(["trace", "decode", str(trace), "--raw"]) == 0
    shown = [line.rsplit(None, 1)[1] for line in capsys.readouterr().out.splitlines()]
    written = [line.split()[2] for line in trace.read_text().splitlines()][:-1]  # end record
    assert shown == written and len(shown) > 500


def test_decode_choices_names_values_by_the_dbc_value_tables(recorded, capsys):
    _, _, trace, _ = recorded
    argv = ["trace", "decode", str(trace), "--message", "NB_ACTUATE", "--message", "LEVEL_REPLY"]
    assert main([*argv, "--choices"]) == 0
    named = capsys.readouterr().out
    assert main(argv) == 0
    plain = capsys.readouterr().out
    assert "Frequency=F1" in named and "Frequency=F3" in named and "Dest=UGV " in named
    assert "IsTarget=NO" in named and "Frequency=0" in plain and f"Dest={UGV_ID}" in plain
    assert len(named.splitlines()) == len(plain.splitlines())
