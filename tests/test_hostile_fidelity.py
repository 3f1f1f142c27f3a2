"""Hostile tests of issue 14's changes (NB_OFF, the HOP beacon, the adaptive step, Lemma 1
at the field's continuous minimum, MOVE_CMD's heading and distance, fig5's options).

Each test is one attack: an honest run in a mode the change touches that must verify,
or a tampered trace or scenario that must fail. Bugs found are ``xfail(strict=True)``:
they fail loudly once fixed."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from tests.test_verify import (
    _edited,
    _failed_names,
    _frame,
    _lines,
    _type_name,
    _with,
    _write,
    failures,
    record_run,
)
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.bus.wire import Bitrates
from wsan_nav.dbc import NONE_ID, SENDER_MASK, UGV_ID, load_database
from wsan_nav.dbc.protocol import choices
from wsan_nav.tools.faults import parse_fault
from wsan_nav.tools.navigate import NavigationParams
from wsan_nav.ugv.adc import AdcSpec

BEACON = choices("UGV_NB_ON", "Beacon")  # TRIPLET, SINGLE, HOP
NB_OFF_ID = load_database().get_message_by_name("NB_OFF").frame_id & 0x1FFFFFFF & ~SENDER_MASK


def _run(tmp_path: Path, seed: int = 3, **params) -> tuple[Path, dict]:
    return record_run(tmp_path, seed, params=NavigationParams(**params))


def _summary(scenario: dict) -> dict:
    return scenario["navigation"]["summary"]


def _honest(trace: Path, scenario: dict) -> None:
    """An honest run in paper mode: a true outcome, the field left dark, verified."""
    summary = _summary(scenario)
    assert summary["outcome"] == "reached"
    assert summary["frequency_conflicts"] == 0 and summary["actuators_on_at_end"] == 0
    assert [c.name + ": " + c.detail for c in failures(trace, scenario)] == []


# --- honest runs of the new modes must verify ------------------------------------------


def test_hop_beacon_with_the_adaptive_step_verifies(tmp_path):
    trace, scenario = _run(tmp_path, beacon="hop", stepping="adaptive")
    moves = [_frame(line)[1] for line in _lines(trace) if _type_name(line) == "MOVE_CMD"]
    assert all(int.from_bytes(data[3:5], "little") != 1024 for data in moves)  # no fallback
    _honest(trace, scenario)


def test_hop_beacon_under_forged_actuations_is_steered_as_verified(tmp_path):
    from wsan_nav.tools.security import parse_attack

    trace, scenario = record_run(
        tmp_path,
        3,
        params=NavigationParams(beacon="hop"),
        attacks=[parse_attack("forge-actuate:5")],
    )
    assert _summary(scenario)["outcome"] == "reached"
    assert "steered by the listeners" not in _failed_names(trace, scenario)


def test_the_adaptive_step_s_fallback_to_the_paper_s_step_verifies(tmp_path):
    trace, scenario = _run(tmp_path, m=1.0, stepping="adaptive")
    moves = [_frame(line)[1] for line in _lines(trace) if _type_name(line) == "MOVE_CMD"]
    assert any(int.from_bytes(data[3:5], "little") == 1024 for data in moves)  # fallbacks
    _honest(trace, scenario)


def test_a_mission_ending_no_signal_leaves_no_actuator_on(tmp_path):
    _, scenario = _run(tmp_path, m=4.0)  # m = 4: the field is below the ADC's floor at r_c
    summary = _summary(scenario)
    assert summary["outcome"] == "no_signal"
    assert summary["actuators_on_at_end"] == 0


#: modes with the new options that verify today (hop with the adaptive step: above)
HONEST = {
    "hop": {"params": {"beacon": "hop"}},
    "single, adaptive": {"params": {"beacon": "single", "stepping": "adaptive"}},
    "4 listeners, adaptive": {"params": {"listeners": 4, "stepping": "adaptive"}},
    "3 listeners, adaptive": {"params": {"listeners": 3, "stepping": "adaptive"}},
    "64 listeners, adaptive": {"params": {"listeners": 64, "stepping": "adaptive"}},
    "step 3 x rho, adaptive": {"params": {"step": 15.0, "stepping": "adaptive"}},
    "ADC noise 3 LSB, adaptive": {
        "params": {"stepping": "adaptive", "adc": AdcSpec(noise_lsb=3.0)}
    },
    "hop, hardened": {"params": {"beacon": "hop"}, "hardened": True},
    "single, hardened, adaptive": {
        "params": {"beacon": "single", "stepping": "adaptive"},
        "hardened": True,
    },
    "hop, auth": {"params": {"beacon": "hop"}, "auth": True},
    "single, auth, adaptive": {
        "params": {"beacon": "single", "stepping": "adaptive"},
        "auth": True,
    },
    "adaptive, hardened + auth, 10 % loss": {
        "params": {"stepping": "adaptive"},
        "hardened": True,
        "auth": True,
        "faults": ChannelFaults(loss=0.1),
    },
    "hop, 125k": {"params": {"beacon": "hop"}, "bitrates": Bitrates(125_000, 125_000)},
    "single, 125k, adaptive": {
        "params": {"beacon": "single", "stepping": "adaptive"},
        "bitrates": Bitrates(125_000, 125_000),
    },
    "hop, B crashes at step 20, hardened": {
        "params": {"beacon": "hop"},
        "hardened": True,
        "node_faults": [parse_fault("crash:B@step20")],
    },
    "adaptive, B crashes at step 20, hardened": {
        "params": {"stepping": "adaptive"},
        "hardened": True,
        "node_faults": [parse_fault("crash:B@step20")],
    },
    "hop, threads": {"params": {"beacon": "hop"}, "runtime": "threads", "nodes": 40},
}


@pytest.mark.parametrize("mode", sorted(HONEST))
def test_an_honest_run_with_the_new_options_verifies(tmp_path, mode):
    kw = dict(HONEST[mode])
    params = NavigationParams(**kw.pop("params"))
    trace, scenario = record_run(tmp_path, 3, params=params, **kw)
    summary = _summary(scenario)
    assert summary["outcome"] == "reached"
    assert summary["frequency_conflicts"] == 0 and summary["actuators_on_at_end"] == 0
    assert [c.name + ": " + c.detail for c in failures(trace, scenario)] == []


def test_an_honest_run_with_jitter_verifies(tmp_path):
    trace, scenario = record_run(tmp_path, 2, faults=ChannelFaults(jitter_ms=100))
    assert _summary(scenario)["outcome"] == "reached"
    assert [c.name for c in failures(trace, scenario)] == []


@pytest.mark.xfail(
    strict=True,
    reason="a known limit: NB_OFF reaches A and C from B only: with 3 listeners and rho "
    "near r_c (both legal) the paper's step stops 63.8 from B (r_c 61.8), B never hears "
    "UGV_OFF, and B stays on at F2 for the rest of the mission (4 conflicts, 1 on at the end)",
)
def test_no_actuator_is_left_on_with_a_wide_listener_circle(tmp_path):
    trace, scenario = _run(tmp_path, seed=4, listeners=3, rho=60.0)
    assert not [c.name for c in failures(trace, scenario)]  # a true fact, as reported
    _honest(trace, scenario)


# --- tampered traces: B's relay (NB_OFF) -------------------------------------------------


@pytest.fixture(scope="module")
def paper(tmp_path_factory) -> tuple[Path, dict]:
    return _run(tmp_path_factory.mktemp("paper"))


@pytest.fixture(scope="module")
def single(tmp_path_factory) -> tuple[Path, dict]:
    return _run(tmp_path_factory.mktemp("single"), beacon="single")


def _account(document: dict, sender: int, name: str, delta: int) -> None:
    """The scenario's counts made to agree with a frame of ``sender`` added or deleted."""
    counts = [document["nodes"][sender]["sent"], _summary(document)["frames_by_type"]]
    for sent in counts:
        sent[name] = sent.get(name, 0) + delta
        if not sent[name]:
            del sent[name]
    _summary(document)["frames"] += delta


def _indices(lines: list[str], name: str) -> list[int]:
    return [i for i, line in enumerate(lines) if _type_name(line) == name]


def _sender(line: str) -> int:
    return _frame(line)[0] & SENDER_MASK


def test_the_paper_run_relays_each_phase_s_off_once_and_verifies(paper):
    trace, scenario = paper
    lines = _lines(trace)
    relays = [_frame(lines[i])[1][0] for i in _indices(lines, "NB_OFF")]
    assert relays == [t["phase"] for t in scenario["navigation"]["triplets"]]
    _honest(trace, scenario)


def _failed_without(tmp_path, run, name: str, nth: int) -> list[str]:
    """The checks that fail once the run's ``nth`` frame ``name`` is deleted, with the
    scenario's frame counts agreeing (only the frame's absence can be blamed)."""
    trace, scenario = run
    lines = _lines(trace)
    index = _indices(lines, name)[nth]
    sender = _sender(lines[index])
    tampered = _write(tmp_path, lines[:index] + lines[index + 1 :])
    return _failed_names(tampered, _edited(scenario, lambda s: _account(s, sender, name, -1)))


def test_a_deleted_relay_fails(tmp_path, paper):
    assert _failed_without(tmp_path, paper, "NB_OFF", 1)


def test_a_relay_moved_to_the_end_of_the_run_fails(tmp_path, paper):
    trace, scenario = paper
    lines = _lines(trace)
    index = _indices(lines, "NB_OFF")[0]
    moved = lines[index]
    rest = lines[:index] + lines[index + 1 :]
    last = len(rest) - 1  # the end-of-trace record; the relay just before it, at its time
    late = " ".join([rest[last - 1].split()[0], *moved.split()[1:]])
    assert _failed_names(_write(tmp_path, [*rest[:last], late, rest[last]]), scenario)


def test_a_duplicated_relay_fails_in_paper_mode(tmp_path, paper):
    trace, scenario = paper
    lines = _lines(trace)
    index = _indices(lines, "NB_OFF")[1]
    sender = _sender(lines[index])
    tampered = _write(tmp_path, lines[: index + 1] + lines[index:])
    edited = _edited(scenario, lambda s: _account(s, sender, "NB_OFF", 1))
    assert "each phase ended with its own triplet" in _failed_names(tampered, edited)


def test_a_relay_for_a_phase_not_yet_ended_fails(tmp_path, paper):
    """B's relay with the next phase's number (that phase is still running)."""
    trace, scenario = paper
    lines = _lines(trace)
    index = _indices(lines, "NB_OFF")[0]
    data = _frame(lines[index])[1]
    lines[index] = _with(lines[index], data=bytes([data[0] + 1]))
    assert "each phase ended with its own triplet" in _failed_names(
        _write(tmp_path, lines), scenario
    )


def test_a_relay_from_a_b_that_switched_nobody_on_fails(tmp_path, single):
    """A single beacon's B has nobody to relay to: an NB_OFF inserted after its UGV_OFF."""
    trace, scenario = single
    lines = _lines(trace)
    assert not _indices(lines, "NB_OFF")
    off = _indices(lines, "UGV_OFF")[0]
    phase = _frame(lines[off])[1][0]
    b = scenario["navigation"]["triplets"][0]["B"]
    relay = _with(lines[off], can_id=NB_OFF_ID | b, data=bytes([phase]))
    tampered = _write(tmp_path, [*lines[: off + 1], relay, *lines[off + 1 :]])
    edited = _edited(scenario, lambda s: _account(s, b, "NB_OFF", 1))
    assert "each phase ended with its own triplet" in _failed_names(tampered, edited)


# --- tampered traces: MOVE_CMD's heading and distance, the path redrawn to match --------


@pytest.fixture(scope="module")
def adaptive(tmp_path_factory) -> tuple[Path, dict]:
    return _run(tmp_path_factory.mktemp("adaptive"), stepping="adaptive")


def _redrawn(document: dict, lines: list[str]) -> None:
    """The scenario's path made to follow the (tampered) MOVE_CMD frames exactly."""
    navigation = document["navigation"]
    path, step = [navigation["path"][0]], navigation["params"]["step"]
    for line in lines:
        if _type_name(line) == "MOVE_CMD":
            data = _frame(line)[1]
            angle = 2 * math.pi * int.from_bytes(data[1:3], "little") / 65536
            length = step * int.from_bytes(data[3:5], "little") / 1024
            x, y = path[-1]
            path.append([x + length * math.cos(angle), y + length * math.sin(angle)])
    navigation["path"] = path


def _moved(line: str, heading: int | None = None, distance: int | None = None) -> str:
    data = _frame(line)[1]
    heading = int.from_bytes(data[1:3], "little") if heading is None else heading
    distance = int.from_bytes(data[3:5], "little") if distance is None else distance
    return _with(
        line, data=data[:1] + heading.to_bytes(2, "little") + distance.to_bytes(2, "little")
    )


def _failed_with_third_move(tmp_path, run, distance=None, turn=0):
    """The checks that fail once the run's third MOVE_CMD goes ``distance`` units or turns
    ``turn`` 1/65536 of a turn more (the scenario's path redrawn to match the trace, so
    only the steering can be blamed)."""
    trace, scenario = run
    lines = _lines(trace)
    index = _indices(lines, "MOVE_CMD")[2]
    heading = (int.from_bytes(_frame(lines[index])[1][1:3], "little") + turn) % 65536
    lines[index] = _moved(lines[index], heading=heading, distance=distance)
    return _failed_names(_write(tmp_path, lines), _edited(scenario, lambda s: _redrawn(s, lines)))


def test_a_move_of_distance_zero_is_no_frame_of_the_dbc(tmp_path, adaptive):
    """Distance 0 is outside the DBC's range (the drive would drop it): unreadable."""
    assert "trace readable" in _failed_with_third_move(tmp_path, adaptive, distance=0)


@pytest.mark.parametrize("distance", [1, 65535], ids=["one unit", "huge"])
def test_an_adaptive_move_s_distance_changed_fails(tmp_path, adaptive, distance):
    failed = _failed_with_third_move(tmp_path, adaptive, distance=distance)
    assert "steered by the listeners" in failed and "path follows MOVE_CMD" not in failed


@pytest.mark.parametrize("distance", [1023, 2048], ids=["a unit short", "two steps"])
def test_a_fixed_step_of_another_length_fails(tmp_path, paper, distance):
    failed = _failed_with_third_move(tmp_path, paper, distance=distance)
    assert "moves in sequence, inside a phase" in failed and "path follows MOVE_CMD" not in failed


def test_a_fixed_step_s_heading_off_a_listener_fails(tmp_path, paper):
    """One 1/65536 of a turn off the listener's heading."""
    assert "moves in sequence, inside a phase" in _failed_with_third_move(tmp_path, paper, turn=1)


def _swapped_without_their_samples(lines: list[str]) -> tuple[list[str], int]:
    """Two consecutive moves of one phase that differ exchanged, and the ADC_SAMPLE
    frames published before each of them deleted: no sample set left to replay them."""
    moves = _indices(lines, "MOVE_CMD")
    k = next(
        k
        for k in range(1, len(moves) - 1)
        if _frame(lines[moves[k]])[1][1:5] != _frame(lines[moves[k + 1]])[1][1:5]
        and not any(
            _type_name(lines[i]) in ("UGV_OFF", "NB_IDS") for i in range(moves[k - 1], moves[k + 1])
        )
    )
    first, second = moves[k], moves[k + 1]
    data_1, data_2 = _frame(lines[first])[1], _frame(lines[second])[1]
    lines = list(lines)
    lines[first] = _with(lines[first], data=data_1[:1] + data_2[1:5])
    lines[second] = _with(lines[second], data=data_2[:1] + data_1[1:5])
    gone = {i for i in range(moves[k - 1] + 1, second) if _type_name(lines[i]) == "ADC_SAMPLE"}
    return [line for i, line in enumerate(lines) if i not in gone], len(gone)


def _fewer_samples(document: dict, lines: list[str], gone: int) -> None:
    _redrawn(document, lines)
    document["navigation"]["adc_frames"] -= gone
    _summary(document)["frames_by_type"]["ADC_SAMPLE"] -= gone
    _summary(document)["frames"] -= gone


@pytest.mark.parametrize("run", ["paper", "adaptive"])
def test_moves_exchanged_with_their_samples_deleted_fail(tmp_path, run, request):
    trace, scenario = request.getfixturevalue(run)
    lines, gone = _swapped_without_their_samples(_lines(trace))
    assert gone
    edited = _edited(scenario, lambda s: _fewer_samples(s, lines, gone))
    assert _failed_names(_write(tmp_path, lines), edited)


# --- false claims about Lemma 1 at the field's minimum ------------------------------------


@pytest.mark.parametrize(
    "claim",
    [{"lemma1_field_violations": 2}, {"lemma1_field_checked": 0}, {"phases_not_fully_on": 3}],
    ids=["field violations", "field checked", "not fully on"],
)
def test_a_false_count_of_lemma1_at_the_field_s_minimum_fails(paper, claim):
    trace, scenario = paper
    assert _failed_names(trace, _edited(scenario, lambda s: _summary(s).update(claim)))


@pytest.mark.parametrize("key", ["frequency_conflicts", "actuators_on_at_end"])
def test_a_false_claim_of_conflicts_or_actuators_left_on_fails(paper, key):
    trace, scenario = paper
    assert _failed_names(trace, _edited(scenario, lambda s: _summary(s).update({key: 5})))


@pytest.mark.parametrize(
    "key, value",
    [
        ("stop_to_minimum", 0.5),
        ("fully_on", 1),
        ("field_lemma1", 1),
        ("field_minimum", "here"),
        ("field_minimum", [[0.0, 0.0]]),
        ("field_minimum", None),
    ],
)
def test_a_minimum_row_s_field_claims_are_checked(paper, key, value):
    trace, scenario = paper
    edited = _edited(scenario, lambda s: s["navigation"]["minima"][1].update({key: value}))
    assert "summary as the trace gives it" in _failed_names(trace, edited)


def test_a_minimum_row_without_its_stop_to_minimum_fails(paper):
    trace, scenario = paper
    edited = _edited(scenario, lambda s: s["navigation"]["minima"][1].pop("stop_to_minimum"))
    assert "summary as the trace gives it" in _failed_names(trace, edited)


def test_a_minimum_claimed_fully_on_with_a_member_dark_fails(tmp_path, paper):
    """Every NB_ACTUATE to phase 1's A deleted, its lease renewals too (counts agree): A
    never came on, so the phase was not fully on, as the scenario still claims (the
    rebuilt actuators say so, beside the triplet rule)."""
    trace, scenario = paper
    lines = _lines(trace)
    a = next(t["A"] for t in scenario["navigation"]["triplets"] if t["phase"] == 1)
    actuate = load_database().get_message_by_name("NB_ACTUATE")
    signals = {i: actuate.decode(_frame(lines[i])[1]) for i in _indices(lines, "NB_ACTUATE")}
    to_a = {i for i, s in signals.items() if (s["Dest"], s["Phase"]) == (a, 1)}
    assert len(to_a) > 1  # the first, and the renewals
    edited = scenario
    for i in to_a:
        edited = _edited(edited, lambda s, i=i: _account(s, _sender(lines[i]), "NB_ACTUATE", -1))
    tampered = _write(tmp_path, [line for i, line in enumerate(lines) if i not in to_a])
    failed = _failed_names(tampered, edited)
    assert "summary as the trace gives it" in failed
    assert "triplets (C below B, A and C neighbours of B, actuated to match)" in failed


# --- bad values: a mission file's, fig5's options -----------------------------------------


@pytest.fixture(scope="module")
def mission_file(tmp_path_factory) -> Path:
    from wsan_nav.tools.cli import main

    path = tmp_path_factory.mktemp("mission") / "m.json"
    argv = ["hil", "--nodes", "60", "--seed", "3", "--stepping", "adaptive", "--beacon", "hop"]
    assert main([*argv, "--mission-out", str(path)]) == 0
    return path


@pytest.mark.parametrize(
    "key, value",
    [
        ("beacon", "HOP"),
        ("beacon", 2),
        ("beacon", None),
        ("beacon", ["hop"]),
        ("stepping", "newton"),
        ("stepping", None),
        ("stepping", 1),
        ("tolerance", -1),
        ("tolerance", 0),
        ("tolerance", "0.1"),
        ("tolerance", True),
        ("tolerance", 1e308),
        ("tolerance", [1]),
        ("tolerance", {}),
        ("beacon", "x" * 5000),
    ],
)
def test_a_bad_mission_value_is_one_line_and_exit_2(tmp_path, mission_file, capsys, key, value):
    from wsan_nav.tools.cli import main

    document = json.loads(mission_file.read_text())
    document["mission"]["params"][key] = value
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(document))
    assert main(["hil", "--mission", str(bad), "--timeout", "30"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and f"params.{key}" in error and len(error) < 300


@pytest.mark.parametrize(
    "option, value",
    [
        ("--stepping", "newton"),
        ("--stepping", ""),
        ("--stepping", "adaptive,"),
        ("--stepping", "FIXED"),
        ("--baselines", "triplet"),
        ("--baselines", ","),
        ("--baselines", "SINGLE"),
        ("--baselines", "hop,x"),
    ],
)
def test_fig5_s_bad_stepping_or_baselines_is_one_line_and_exit_2(tmp_path, capsys, option, value):
    from wsan_nav.tools.cli import main

    out = tmp_path / "sweep"
    argv = ["sweep", "fig5", option, value, "--trials", "1", "--densities", "6", "--out", str(out)]
    assert main([*argv, "--no-progress"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and option in error
    assert not (out / "results.csv").exists()


# --- a scenario's stepping parameters --------------------------------------------------


@pytest.mark.parametrize(
    "edit",
    [
        lambda p: p.update(tolerance=0.5),
        lambda p: p.update(tolerance=0.01),
        lambda p: p["controller"].update(max_step=4.0),
        lambda p: p["controller"].update(max_step=100.0),
        lambda p: p.update(stepping="fixed"),
        lambda p: p.pop("stepping"),
        lambda p: p.update(beacon="hop"),
    ],
    ids=["tolerance x10", "tolerance / 5", "max_step 4", "max_step 100", "fixed", "none", "hop"],
)
def test_an_adaptive_run_s_parameters_changed_in_the_scenario_fail(adaptive, edit):
    trace, scenario = adaptive
    assert _failed_names(trace, _edited(scenario, lambda s: edit(s["navigation"]["params"])))


def _split_steps(lines: list[str]) -> list[str]:
    """Two consecutive paper steps toward one listener made 1.5 and 0.5 steps: the same
    end, every decision toward the same listener."""
    moves = _indices(lines, "MOVE_CMD")
    k = next(
        k
        for k in range(len(moves) - 1)
        if _frame(lines[moves[k]])[1][1:5] == _frame(lines[moves[k + 1]])[1][1:5]
    )
    lines = list(lines)
    for index, distance in ((moves[k], 1536), (moves[k + 1], 512)):
        lines[index] = _moved(lines[index], distance=distance)
    return lines


def test_paper_steps_split_unevenly_fail(tmp_path, paper):
    trace, scenario = paper
    lines = _split_steps(_lines(trace))
    edited = _edited(scenario, lambda s: _redrawn(s, lines))
    assert "moves in sequence, inside a phase" in _failed_names(_write(tmp_path, lines), edited)


@pytest.mark.parametrize("stepping", [None, "Fixed", "newton"])
def test_a_scenario_with_an_unknown_stepping_fails(tmp_path, paper, stepping):
    trace, scenario = paper
    lines = _split_steps(_lines(trace))

    def edit(document):
        _redrawn(document, lines)
        document["navigation"]["params"]["stepping"] = stepping

    assert _failed_names(_write(tmp_path, lines), _edited(scenario, edit))


# --- the rehearsal (programs over python-can-remote) with the adaptive step ------------


@pytest.fixture(scope="module")
def rehearsal(tmp_path_factory) -> tuple[Path, Path, dict]:
    """One small rehearsal (40 nodes, 2 node programs, about 15 s) with the adaptive
    step: its trace, its scenario and its summary."""
    from wsan_nav.tools.hil.launcher import run_hil
    from wsan_nav.tools.hil.mission import rehearsal_scenario
    from wsan_nav.tools.mission import load_mission, make_mission, write_mission
    from wsan_nav.ugv.plant.deployment import random_deployment

    folder = tmp_path_factory.mktemp("rehearsal")
    deployment = random_deployment(40, 400, 300, density=10, seed=4, resample=True)
    params = NavigationParams(stepping="adaptive")
    mission_path = write_mission(make_mission(deployment, 4, params), folder / "m.json")
    trace = folder / "hil.log"
    summary = run_hil(mission_path, folder / "work", "remote", trace=trace, timeout_s=120)
    scenario = folder / "hil.json"
    scenario.write_text(json.dumps(rehearsal_scenario(load_mission(mission_path), summary)))
    return trace, scenario, summary


def test_a_rehearsal_with_the_adaptive_step_equals_the_in_process_run(rehearsal):
    from wsan_nav.tools.hil.mission import compare_in_process

    _, scenario, summary = rehearsal
    document = json.loads(scenario.read_text())
    assert summary["reached"]
    from wsan_nav.tools.mission import load_mission

    mission = load_mission(Path(scenario).with_name("m.json"))
    assert compare_in_process(mission, summary) == {}
    minima = document["navigation"]["minima"]
    assert minima and all(
        {"fully_on", "field_minimum", "field_lemma1", "stop_to_minimum"} <= row.keys()
        for row in minima
        if row["fully_on"]
    )
    assert {"lemma1_field_checked", "phases_not_fully_on"} <= summary.keys()


def test_a_rehearsal_s_trace_with_the_adaptive_step_verifies(rehearsal, capsys):
    from tests.conftest import run_main

    trace, scenario, _ = rehearsal
    status, out, _ = run_main(["trace", "verify", trace, "--scenario", scenario], capsys)
    assert status == 3 and " 0 failed" in out, out  # the wall clock: the ADC period unchecked


# --- the field's continuous minimum for m = 1 ------------------------------------------


def test_the_continuous_minimum_for_m_1_is_the_fermat_point():
    import numpy as np

    from wsan_nav.ugv.plant.physics import potential_minimum

    sources = np.array([[57.2, 47.8], [40.3, 50.7], [56.3, 1.4]])  # largest angle 98.6
    point = potential_minimum(sources, 1.0)
    units = (point - sources) / np.linalg.norm(point - sources, axis=1)[:, None]
    assert np.linalg.norm(units.sum(axis=0)) < 1e-6  # the gradient of sum d_i vanishes


def test_an_honest_run_with_m_1_verifies(tmp_path):
    _honest(*_run(tmp_path, seed=4, m=1.0))


def test_two_sources_at_m_1_give_a_minimum_of_the_same_potential_both_ways():
    """For m = 1 every point of the segment between two sources is a minimum: the run and
    the verifier may find different ones, of the same potential, which verify accepts."""
    import numpy as np

    from wsan_nav.tools.trace.verify.navigation import _grid_minimum, _potential
    from wsan_nav.ugv.plant.physics import potential_minimum

    sources = np.array([[100.3, 220.7], [141.9, 251.2]])
    run, verify = potential_minimum(sources, 1.0), _grid_minimum(sources, 1.0)
    length = float(np.linalg.norm(sources[1] - sources[0]))
    assert _potential(sources, run, 1.0) == pytest.approx(length, rel=1e-12)
    assert _potential(sources, verify, 1.0) == pytest.approx(length, rel=1e-9)


# --- the node's side: HOP, the relay --------------------------------------------------


def _serve(node, hal, phase: int, beacon: int) -> None:
    from tests.test_repairs import B, _hear

    _hear(node, hal, ("UGV_NB_ON", UGV_ID, {"Dest": B, "Phase": phase, "Beacon": beacon}))
    replies = [
        ("NB_REPLY", n, {"Dest": B, "Phase": phase, "Level": level})
        for n, level in ((1, 2), (9, 3))
    ]
    _hear(node, hal, *replies, until_ms=hal.now + node.config.query_window_ms)


def _off(phase: int, a: int, c: int) -> tuple:
    from tests.test_repairs import B

    return ("UGV_OFF", UGV_ID, {"Phase": phase, "NodeA": a, "NodeB": B, "NodeC": c, "Reason": 0})


@pytest.mark.parametrize("hardened", [False, True])
def test_a_hop_b_recruits_its_lowest_lower_neighbour_alone_and_stays_dark(hardened):
    from tests.test_repairs import F3, _node, _sent

    node, hal = _node(hardened)
    _serve(node, hal, 4, BEACON["HOP"])
    sent = _sent(hal)
    assert {(s["Dest"], s["Frequency"]) for name, s in sent if name == "NB_ACTUATE"} == {(1, F3)}
    assert [(s["NodeA"], s["NodeC"]) for name, s in sent if name == "NB_IDS"] == [(NONE_ID, 1)]
    assert node.actuating is None


@pytest.mark.parametrize("beacon", ["TRIPLET", "HOP"])
def test_b_relays_each_phase_s_off_once_however_many_arrive(beacon):
    from tests.test_repairs import _hear, _names, _node, _sent

    node, hal = _node(False)
    _serve(node, hal, 4, BEACON[beacon])
    _sent(hal)
    a = 9 if beacon == "TRIPLET" else NONE_ID
    _hear(node, hal, _off(4, a, 1), _off(4, a, 1))
    assert _names(_sent(hal)) == ["NB_OFF"]


def test_a_single_beacon_b_relays_nothing():
    from tests.test_repairs import B, _hear, _names, _node, _sent

    node, hal = _node(False)
    _hear(node, hal, ("UGV_NB_ON", UGV_ID, {"Dest": B, "Phase": 4, "Beacon": BEACON["SINGLE"]}))
    _sent(hal)
    _hear(node, hal, _off(4, NONE_ID, NONE_ID))
    assert _names(_sent(hal)) == [] and node.actuating is None


def test_an_nb_off_from_another_node_or_phase_is_ignored():
    from tests.test_repairs import F1, B, _hear, _node

    node, hal = _node(False)
    _hear(node, hal, ("NB_ACTUATE", 2, {"Dest": B, "Frequency": F1, "Phase": 4}))
    _hear(node, hal, ("NB_OFF", 3, {"Phase": 4}), ("NB_OFF", 2, {"Phase": 5}))
    assert node.actuating == F1
    _hear(node, hal, ("NB_OFF", 2, {"Phase": 4}))
    assert node.actuating is None


@pytest.mark.xfail(
    strict=True,
    reason="a known limit: outside paper mode (here hardened, on a lossless channel without "
    "faults) verify takes a minimum's fully_on from the scenario, so a scenario that says a "
    "phase was not fully on hides its Lemma 1 at the field's minimum",
)
def test_a_hardened_scenario_cannot_hide_a_field_minimum_by_calling_it_not_fully_on(tmp_path):
    trace, scenario = record_run(tmp_path, 3, hardened=True)
    assert failures(trace, scenario) == []

    def edit(document):
        row = document["navigation"]["minima"][1]
        row.update(fully_on=False, field_minimum=None, field_lemma1=None)
        row.pop("stop_to_minimum")
        for claims in (_summary(document), *_summary(document).get("ugvs", ())):
            claims["lemma1_field_checked"] -= 1  # the summary and its UGV's row alike
            claims["phases_not_fully_on"] += 1

    assert _failed_names(trace, _edited(scenario, edit))


# --- how a phase ended (UGV_OFF's Reason), relabelled with the scenario to match -------


def _relabelled(lines: list[str], phase: int, reason: int) -> list[str]:
    lines = list(lines)
    index = _indices(lines, "UGV_OFF")[phase]
    data = _frame(lines[index])[1]
    lines[index] = _with(lines[index], data=data[:7] + bytes([reason]))
    return lines


@pytest.mark.parametrize("run", ["paper", "adaptive"])
@pytest.mark.parametrize("reason, name", [(1, "oscillation"), (2, "step_limit")])
def test_a_minimum_relabelled_fails(tmp_path, request, run, reason, name):
    trace, scenario = request.getfixturevalue(run)
    lines = _relabelled(_lines(trace), 0, reason)

    def edit(document):
        document["navigation"]["minima"][0]["reason"] = name
        document["navigation"]["triplets"][0]["end"] = name

    assert _failed_names(_write(tmp_path, lines), _edited(scenario, edit))


def test_a_paper_minimum_relabelled_a_recovery_fails(tmp_path, paper):
    trace, scenario = paper
    lines = _relabelled(_lines(trace), 1, 3)

    def edit(document):
        navigation = document["navigation"]
        summary, path = navigation["summary"], navigation["path"]
        navigation["minima"].pop(1)
        navigation["triplets"][1]["end"] = "recovery:lost"
        waypoints = [path[0]] + [[row["x"], row["y"]] for row in navigation["minima"]]
        summary["shortest"] = sum(
            math.dist(p, q) for p, q in zip(waypoints, waypoints[1:], strict=False)
        )
        summary["R"] = summary["distance"] / summary["shortest"]
        summary["lemma1_checked"] -= 1
        summary["lemma1_field_checked"] -= 1

    assert _failed_names(_write(tmp_path, lines), _edited(scenario, edit))
