"""The mission as separate programs: segments, the UGV's radio, the launcher."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from tests.conftest import alive, children, run_main
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.segment import KERNEL_FILTER_LIMIT, FieldSegment, UgvRadio, cover_filters
from wsan_nav.dbc import NONE_ID, SENDER_MASK, UGV_ID
from wsan_nav.firmware.frames import Codec
from wsan_nav.firmware.hal import Frame
from wsan_nav.tools.cli import main
from wsan_nav.tools.hil import launcher
from wsan_nav.tools.hil.launcher import node_ranges, run_hil
from wsan_nav.tools.hil.mission import compare_in_process, rehearsal_scenario
from wsan_nav.tools.mission import load_mission, make_mission, write_mission
from wsan_nav.tools.navigate import NavigationParams, run_navigation
from wsan_nav.ugv.plant.deployment import random_deployment

CODEC = Codec()


def _decode(message: can.Message):
    return CODEC.decode(Frame(message.arbitration_id, bytes(message.data), True))


def _passes(filters: list[dict], sender: int) -> bool:
    return any(sender & f["can_mask"] == f["can_id"] & f["can_mask"] for f in filters)


def test_cover_filters_are_exact_when_they_fit_and_grouped_when_not():
    senders = set(range(0, 3000, 3))  # 1,000 senders
    exact = cover_filters(senders, limit=1000)
    assert len(exact) == 1000 and all(f["can_mask"] == SENDER_MASK for f in exact)
    grouped = cover_filters(senders, limit=KERNEL_FILTER_LIMIT)
    assert len(grouped) <= KERNEL_FILTER_LIMIT
    assert all(_passes(grouped, s) for s in senders)
    extra = [s for s in range(3000) if s not in senders and _passes(grouped, s)]
    assert 0 < len(extra) < 3 * len(senders)  # blocks of 4: some others pass too
    with pytest.raises(ValueError):
        cover_filters(senders, limit=0)


def _message(name, sender, **signals):
    frame = CODEC.encode(name, sender, **signals)
    return can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=True)


def test_a_segment_delivers_by_range_and_follows_the_ugv():
    # a line 0 - 1 - 2 - 3; the segment runs nodes 1 and 2
    neighbours = {0: {1}, 1: {0, 2}, 2: {1, 3}, 3: {2}}
    config = resolve_bus_config("virtual", "segment-test")
    segment = FieldSegment(config, neighbours, [1, 2], lambda: 0)
    field = config.open()
    try:
        field.send(_message("LEVEL", 0, Level=0))  # heard by 1 only
        field.send(_message("LEVEL", 3, Level=5))  # heard by 2 only
        field.send(_message("UGV_REQUEST", UGV_ID, Phase=0))  # the UGV is far away
        field.send(_message("SIM_RANGE", NONE_ID, Node=2, InRange=1))
        field.send(_message("UGV_REQUEST", UGV_ID, Phase=1))  # now 2 hears it
        time.sleep(0.05)
        segment.pump()
        inbox = {n: [CODEC.decode(f) for f in segment.hals[n].inbox] for n in (1, 2)}
        assert [(d.name, d.sender) for d in inbox[1]] == [("LEVEL", 0)]
        assert [(d.name, d.sender, d.signals.get("Phase")) for d in inbox[2]] == [
            ("LEVEL", 3, None),
            ("UGV_REQUEST", UGV_ID, 1),
        ]
        assert segment.counters["out_of_range"] == 1 and segment.counters["range_updates"] == 1
        segment.hals[1].send(CODEC.encode("LEVEL", 1, Level=1))  # local: to 2, and to the bus
        assert CODEC.decode(segment.hals[2].inbox[-1]).sender == 1
        segment.hals[2].actuator_on(2)
        heard = [_decode(m) for m in iter(lambda: field.recv(0.2), None)]
        assert [(d.name, d.sender) for d in heard] == [("LEVEL", 1), ("SIM_ACTUATOR", NONE_ID)]
        assert heard[1].signals == {"Node": 2, "Frequency": 2, "On": 1}
    finally:
        field.shutdown()
        segment.shutdown()


def test_the_plant_radio_forwards_only_within_range_and_ranges_first():
    net, radio = (resolve_bus_config("virtual", f"radio-test-{n}") for n in ("net", "radio"))
    buses = [net.open(), radio.open(), net.open(), radio.open()]
    plant_net, plant_radio, field, ugv = buses
    switched = []
    link = UgvRadio(plant_net, plant_radio, lambda node, f: switched.append((node, f)))
    try:
        link.set_ugv_in_range({4})
        field.send(_message("LEVEL_REPLY", 4, Dest=UGV_ID, Phase=0, Level=3, IsTarget=0))
        field.send(_message("LEVEL_REPLY", 5, Dest=UGV_ID, Phase=0, Level=2, IsTarget=0))
        field.send(_message("SIM_ACTUATOR", NONE_ID, Node=5, Frequency=1, On=0))
        ugv.send(_message("UGV_REQUEST", UGV_ID, Phase=1))
        ugv.send(_message("LEVEL", 9, Level=1))  # not the UGV's: not forwarded
        time.sleep(0.05)
        link.pump()
        to_ugv = [_decode(m) for m in iter(lambda: ugv.recv(0.1), None)]
        assert [d.sender for d in to_ugv] == [4]
        to_field = [_decode(m) for m in iter(lambda: field.recv(0.1), None)]
        assert [d.name for d in to_field] == ["SIM_RANGE", "UGV_REQUEST"]  # range first
        assert switched == [(5, None)]
        assert link.counters["out_of_range"] == 1 and link.counters["not_from_ugv"] == 1
    finally:
        for bus in buses:
            bus.shutdown()


def test_node_ranges_cover_the_field():
    assert node_ranges(10, 3) == [(0, 3), (4, 7), (8, 9)]
    with pytest.raises(ValueError):
        node_ranges(10, 0)


def _mission(tmp_path: Path, nodes: int = 100, seed: int = 3) -> Path:
    deployment = random_deployment(nodes, 400, 300, density=10, seed=seed, resample=True)
    return write_mission(make_mission(deployment, seed, NavigationParams()), tmp_path / "m.json")


def _in_process_summary(mission) -> dict:
    """What a rehearsal that matched the in-process run would report."""
    result = run_navigation(
        mission.deployment, resolve_bus_config(), "sched", mission.seed, mission.params
    )
    return {
        "reached": result.reached,
        "outcome": result.outcome,
        "levels": list(result.levels.levels),
        "triplets": result.triplets,
        "path": [list(point) for point in result.path],
    }


def test_check_names_every_difference_and_fails_on_any(tmp_path, monkeypatch, capsys):
    mission_path = _mission(tmp_path, nodes=40, seed=4)
    mission = load_mission(mission_path)
    summary = _in_process_summary(mission)
    assert summary["reached"] and compare_in_process(mission, summary) == {}
    doctored = dict(summary, levels=[*summary["levels"][:5], 99, *summary["levels"][6:]])
    doctored["path"] = summary["path"][:-1]
    differences = compare_in_process(mission, doctored)
    assert differences["levels"] == f"node 5: rehearsal 99, in-process {summary['levels'][5]}"
    assert "path" in differences and "triplets" not in differences
    for rehearsed, status in ((summary, 0), (doctored, 1)):
        monkeypatch.setattr(launcher, "run_hil", lambda *args, s=rehearsed, **kw: dict(s))
        assert main(["hil", "--mission", str(mission_path), "--check", "--json"]) == status
        err = capsys.readouterr().err
        assert ("levels differ from the in-process run: node 5" in err) == bool(status)


def test_a_mission_over_python_can_remote_equals_the_in_process_run(
    tmp_path, rehearsal_beside_others, capsys
):
    mission_path = _mission(tmp_path)
    trace = tmp_path / "hil.log"
    summary = run_hil(mission_path, tmp_path / "work", "remote", node_programs=3, trace=trace)
    assert summary["reached"] and summary["levels_match_bfs"]
    statuses = summary["exit_statuses"]  # master, 3 node programs, plant, UGV
    assert set(statuses.values()) == {0} and len(statuses) == 6 and "master" in statuses
    mission = load_mission(mission_path)
    assert compare_in_process(mission, summary) == {}
    reports = summary["reports"]
    assert sum(len(reports[f"nodes {lo}-{hi}"]["nodes"]) for lo, hi in node_ranges(100, 3)) == 100
    assert reports["plant"]["radio"]["to_ugv"] > 0 and reports["plant"]["frequency_conflicts"] == 0
    # the merged trace verifies against the mission's geometry
    scenario = tmp_path / "hil.json"
    scenario.write_text(json.dumps(rehearsal_scenario(mission, summary)))
    capsys.readouterr()  # the rehearsal's own output
    status, out, _ = run_main(["trace", "verify", trace, "--scenario", scenario], capsys)
    assert status == 3, out  # no FAIL; on the wall clock not everything can be checked
    assert " 0 failed" in out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_killing_a_program_mid_run_stops_everything_with_a_clear_message(
    tmp_path, rehearsal_beside_others
):
    mission_path = _mission(tmp_path, nodes=60, seed=4)
    launcher = subprocess.Popen(
        [sys.executable, "-m", "wsan_nav.tools.cli", "hil", "--mission", str(mission_path)]
        + ["--workdir", str(tmp_path / "work")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        victim, deadline = None, time.monotonic() + 120
        while victim is None and time.monotonic() < deadline:
            for child in children(launcher.pid):
                cmdline = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
                if b"node" in cmdline and b"--hold" in cmdline:
                    victim = child
            time.sleep(0.2)
        assert victim is not None, "no node program started"
        time.sleep(1.0)  # mid-run: the programs are up
        family = children(launcher.pid)
        os.kill(victim, signal.SIGKILL)
        _, stderr = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode != 0
    assert f"(pid {victim}) exited with status -9 before the mission ended" in stderr
    assert stderr.strip().splitlines()[-1].startswith("wsan hil: error: nodes ")
    assert "Traceback" not in stderr
    time.sleep(0.5)
    assert [pid for pid in family if alive(pid)] == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("trace", [False, True])
def test_a_dead_bus_server_is_named_and_stops_everything(trace, tmp_path, rehearsal_beside_others):
    mission_path = _mission(tmp_path, nodes=60, seed=4)
    extra = ["--trace", str(tmp_path / "hil.log")] if trace else []
    launcher = subprocess.Popen(
        [sys.executable, "-m", "wsan_nav.tools.cli", "hil", "--mission", str(mission_path)]
        + ["--workdir", str(tmp_path / "work"), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        server, deadline = None, time.monotonic() + 120
        while server is None and time.monotonic() < deadline:
            commands = {c: Path(f"/proc/{c}/cmdline").read_bytes() for c in children(launcher.pid)}
            if any(b"--hold" in command for command in commands.values()):  # nodes are up
                server = next(c for c, command in commands.items() if b"wsan-network" in command)
            time.sleep(0.2)
        assert server is not None, "no node program started"
        time.sleep(1.0)
        family = children(launcher.pid)
        os.kill(server, signal.SIGKILL)
        _, stderr = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode == 1, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("wsan hil: error:")]
    assert errors == [
        f"wsan hil: error: network bus server (pid {server}) exited with status -9 "
        f"before the mission ended; see {tmp_path / 'work'}"
    ]
    time.sleep(0.5)
    assert [pid for pid in family if alive(pid)] == []
    if trace:
        assert not (tmp_path / "hil.log").exists()  # only the recorder's partial file
    assert "Traceback" not in stderr


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_stopping_the_launcher_leaves_no_program_behind(number, tmp_path, rehearsal_beside_others):
    mission_path = _mission(tmp_path, nodes=60, seed=4)
    launcher = subprocess.Popen(
        [sys.executable, "-m", "wsan_nav.tools.cli", "hil", "--mission", str(mission_path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    # 3 servers, the master and 2 node programs
    while len(children(launcher.pid)) < 6 and time.monotonic() < deadline:
        time.sleep(0.2)
    family = children(launcher.pid)
    launcher.send_signal(number)
    _, stderr = launcher.communicate(timeout=60)
    if number != signal.SIGKILL:
        assert launcher.returncode == 128 + number
        assert stderr.strip().endswith("wsan hil: interrupted")
        assert "Traceback" not in stderr
    # SIGKILL: the programs get SIGTERM from the kernel (parent death); wait for them to
    # end (the deadline only a program that ignores it reaches), not for a guessed time
    deadline = time.monotonic() + 60
    while any(alive(pid) for pid in family) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert len(family) >= 6 and [pid for pid in family if alive(pid)] == []


@pytest.mark.parametrize(
    "argv, message",
    [
        (["hil", "--interface", "virtual", "--nodes", "20"], "lives inside one process"),
        (["hil", "--node-programs", "21", "--nodes", "20"], "--node-programs must be 1..20"),
        (["node", "--mission", "nope.json", "--nodes", "0-3", "--channel", "x"], "no such file"),
        (["node", "--mission", "m.json", "--nodes", "5-2", "--channel", "x"], "FIRST <= LAST"),
        (["hil", "--channel", "vcan0"], "give all of --channel"),
        (["ugv", "--mission", "m.json", "--radio-channel", "a", "--ugv-channel", "b"], "inside"),
    ],
)
def test_bad_rehearsal_options_are_one_line_errors(argv, message, tmp_path, monkeypatch, capsys):
    _mission(tmp_path, nodes=20)
    monkeypatch.chdir(tmp_path)
    status, _, err = run_main(argv, capsys)
    assert status != 0
    assert message in err and len(err.strip().splitlines()) == 1
