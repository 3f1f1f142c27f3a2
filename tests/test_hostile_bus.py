"""Hostile tests of the bit-timed bus (``--bitrate``): bad input, tampered bit-timed
traces, mission files and ``trace stats``; the bugs it found are fixed, their tests below."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import run_main
from wsan_nav.bus.wire import Bitrates, parse_bitrate
from wsan_nav.dbc import TYPE_MASK, load_database

WSAN = [sys.executable, "-m", "wsan_nav.tools.cli"]
LINE = re.compile(r"\((\d+\.\d+)\) (\S+) ([0-9A-F]+)#([0-9A-F]*)(.*)")
NB_IDS = load_database().get_message_by_name("NB_IDS")


def _wsan(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*_entry(), *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def _entry() -> list[str]:
    exe = Path(sys.executable).with_name("wsan")
    return [str(exe)] if exe.exists() else WSAN


@pytest.fixture(scope="module")
def run125(tmp_path_factory) -> tuple[Path, Path]:
    """The default mission on a 125 kbit/s bus: its trace and scenario."""
    folder = tmp_path_factory.mktemp("run125")
    trace, scenario = folder / "run.log", folder / "run.json"
    done = _wsan(
        "navigate", "--bitrate", "125k", "--trace", str(trace), "--scenario-out", str(scenario)
    )
    assert done.returncode == 0, done.stderr
    return trace, scenario


def _verify(lines: list[str], scenario: Path, path: Path, capsys) -> int:
    """``wsan trace verify`` of ``lines`` (in this process): its exit status."""
    path.write_text("\n".join(lines) + "\n")
    return run_main(["trace", "verify", path, "--scenario", scenario], capsys)[0]


def _type(line: str) -> int | None:
    match = LINE.match(line)
    return int(match.group(3), 16) & TYPE_MASK if match else None


# --- attacks that hold -------------------------------------------------------------


@pytest.mark.parametrize(
    "text",
    ["999", "1000001", "500K", "0x1F4", "net=", "=500k", "net=500k,", "nan", "inf", "", "k"]
    + ["net=1k,net=2k", "ugv=1k,foo=2", "net=500k,,ugv=1M", "9" * 5000],
)
def test_bad_bitrate_refused_in_one_line(text, capsys):
    status, _, err = run_main(["navigate", "--nodes", "30", f"--bitrate={text}"], capsys)
    assert status == 2
    assert len(err.strip().splitlines()) == 1
    assert "--bitrate" in err


def test_threads_runtime_refuses_a_bit_timed_bus(capsys):
    argv = ["navigate", "--nodes", "30", "--bitrate", "125k", "--runtime", "threads"]
    status, _, err = run_main(argv, capsys)
    assert status == 2 and len(err.strip().splitlines()) == 1, err


def test_same_seed_and_bitrate_same_trace(tmp_path):
    outputs = []
    for name in ("a", "b"):
        trace = tmp_path / f"{name}.log"
        done = _wsan(
            "navigate", "--nodes", "100", "--seed", "7", "--auth", "--json",
            "--bitrate", "net=250k,ugv=125k", "--trace", str(trace),
        )  # fmt: skip
        assert done.returncode in (0, 1), done.stderr
        result = json.loads(done.stdout)
        result.pop("wall_time_s", None)
        result.pop("levels_wall_time_s", None)
        outputs.append((trace.read_bytes(), result))
    assert outputs[0][0] == outputs[1][0]


def test_deleted_frame_fails(run125, tmp_path, capsys):
    trace, scenario = run125
    lines = trace.read_text().splitlines()
    index = next(i for i, line in enumerate(lines) if _type(line) == NB_IDS.frame_id)
    del lines[index]
    assert _verify(lines, scenario, tmp_path / "t.log", capsys) == 1


def _mission_with_bitrates(path: Path, value: object, capsys) -> Path:
    """A mission file made by ``wsan hil --mission-out``, its bitrates set to ``value``."""
    status, _, err = run_main(["hil", "--nodes", "30", "--mission-out", path], capsys)
    assert status == 0, err
    document = json.loads(path.read_text())
    document["mission"]["bitrates"] = value
    path.write_text(json.dumps(document))
    return path


@pytest.mark.parametrize(
    "value",
    [{"net": "500k"}, {"net": 500000.0}, {"net": -5}, {"net": {"a": 1}}, {"net": 10**40}]
    + [{"net": True}, {"can": 1}, [1, 2], "500k"],
)
def test_hostile_mission_bitrates_refused(tmp_path, value, capsys):
    mission = _mission_with_bitrates(tmp_path / "m.json", value, capsys)
    status, _, err = run_main(["hil", "--mission", mission], capsys)
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    assert "m.json" in err and "bitrates" in err


def test_bit_timed_mission_refused_by_a_program(tmp_path, capsys):
    bit_timed = {"net": 125000, "ugv": None}
    mission = _mission_with_bitrates(tmp_path / "m.json", bit_timed, capsys)
    argv = ["node", "--mission", mission, "--nodes", "0", "--channel", "x"]
    status, _, err = run_main(argv, capsys)
    assert status == 2 and "bit timing" in err


def test_stats_below_the_recorded_bitrate_over_capacity(run125, capsys):
    _, out, _ = run_main(["trace", "stats", run125[0], "--bitrate", "100k"], capsys)
    assert "OVER CAPACITY" in out


# --- bugs found by the hostile pass, fixed since ------------------------------------


@pytest.mark.parametrize("text", ["1e3", " 500k", "1_000k", "5e2k"])
def test_bitrate_accepts_only_the_documented_forms(text):
    with pytest.raises(ValueError):
        parse_bitrate(text)
    with pytest.raises(ValueError):
        Bitrates.parse(f"net={text}")


def test_flipped_nb_ids_on_a_bit_timed_trace_fails(tmp_path, capsys):
    """Missed on 82d1b7a (Algorithm 2 SKIPped at 125k); caught since f2dc7e1. At 250k:
    with 17-bit node ids (NB_IDS 8 bytes, NB_REPLY 6) a frame of the default mission
    waits 21 ms for a 125 kbit/s bus, beyond the 20 ms window, and Algorithm 2 SKIPs."""
    trace, scenario = tmp_path / "run.log", tmp_path / "run.json"
    argv = ["navigate", "--bitrate", "250k", "--trace", trace, "--scenario-out", scenario]
    assert run_main(argv, capsys)[0] == 0
    verified = run_main(["trace", "verify", trace, "--scenario", scenario], capsys)
    assert verified[0] == 3 and " 0 failed" in verified[1]  # readings unchecked when bit-timed
    assert "SKIP  Algorithm 2" not in verified[1]
    lines = trace.read_text().splitlines()
    index = next(i for i, line in enumerate(lines) if _type(line) == NB_IDS.frame_id)
    match = LINE.match(lines[index])
    signals = NB_IDS.decode(bytes.fromhex(match.group(4)), decode_choices=False)
    data = NB_IDS.encode({**signals, "NodeC": signals["NodeC"] ^ 256})  # 331 -> 75
    lines[index] = f"({match.group(1)}) {match.group(2)} {match.group(3)}#{data.hex().upper()}"
    lines[index] += match.group(5)
    assert _verify(lines, scenario, tmp_path / "t.log", capsys) == 1


def test_frames_overlapping_on_a_bit_timed_bus_fail(run125, tmp_path, capsys):
    trace, scenario = run125
    lines = trace.read_text().splitlines()
    stamp = LINE.match(lines[20]).group(1)
    for i in range(20, 40):
        lines[i] = f"({stamp})" + lines[i].split(")", 1)[1]
    assert _verify(lines, scenario, tmp_path / "t.log", capsys) == 1


def test_stats_at_the_recorded_bitrate_never_over_capacity(tmp_path, capsys):
    trace = tmp_path / "run.log"
    status, _, err = run_main(["navigate", "--bitrate", "ugv=1k", "--trace", trace], capsys)
    assert status == 1, err  # no_signal: the ADC's queue grows
    argv = ["trace", "stats", trace, "--bitrate", "ugv=1k", "--json"]
    load = json.loads(run_main(argv, capsys)[1])["bus_load"]["ugv"]["1000"]
    assert load["busy_peak"] <= 1 and load["mean"] <= 1
