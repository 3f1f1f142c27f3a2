"""Hostile input: every bad option, file or output is refused with one line before
anything starts (exit 2, no traceback, nothing written); a stopped run leaves its
outputs as they were."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import pytest

from tests.conftest import run_main, wsan
from wsan_nav.tools.cli import main
from wsan_nav.tools.mission import make_mission, write_mission
from wsan_nav.tools.navigate import NavigationParams
from wsan_nav.ugv.plant.deployment import MAX_NODES, random_deployment

GARBAGE = ["nan", "inf", "-inf", "", "abc"]
LENGTH = [*GARBAGE, "-1", "0", "1e308", "1e-320"]
PROBABILITY = [*GARBAGE, "-1", "1.5", "1e308"]
COUNT = ["nan", "", "abc", "-1", "0", "1e308", "2.5"]

#: option -> values it must refuse, for each command (numeric options only)
DEPLOYMENT_CASES = {
    "--nodes": [*COUNT, str(MAX_NODES + 1)],
    "--area": ["nanx600", "800xinf", "-1x600", "0x600", "1e308x600", "1e-320x600", "", "abc"],
    "--rc": LENGTH,
    "--density": LENGTH,
    "--targets": [*COUNT, "401"],
    "--seed": ["nan", "", "abc", "-1", "1e308", str(2**32), "2.5"],
}
FAULT_CASES = {
    "--loss": PROBABILITY,
    "--duplicate": PROBABILITY,
    "--reorder": PROBABILITY,
    "--burst": ["nan,0.5", "0.1,inf", "0.1,-1", "0.1", "", "abc"],
    "--jitter": ["nan", "", "abc", "-1", "1e308", "100000000"],
}
UGV_CASES = {
    "--listeners": [*COUNT, "2", "65"],
    "--rho": LENGTH,
    "--step": LENGTH,
    "--m": [*GARBAGE, "-1", "0", "0.5", "1e308"],
    "--a": LENGTH,
    "--ra": [*LENGTH, "1"],  # 1 < 2 r_c
    "--start": ["nan,nan", "inf,0", "0,-inf", "1e308,0", "-1,-1", "", "abc", "1"],
    "--adc-bits": [*COUNT, "3", "17"],
    "--adc-full-scale": LENGTH,
    "--adc-range-db": LENGTH,
    "--adc-noise": [*GARBAGE, "-1", "1e308", "1e-320"],
    "--adc-period": [*COUNT, "60001"],
}
HIL_CASES = {
    "--timeout": [*GARBAGE, "-1", "0", "1e308"],
    "--node-programs": ["nan", "", "abc", "-1", "0", "1e308"],
}


def _cases(command: str, table: dict[str, list[str]]) -> list:
    return [
        pytest.param(command, option, value, id=f"{command} {option} {value!r}")
        for option, values in table.items()
        for value in values
    ]


def assert_refused(status: int, out: str, err: str, *names: str) -> None:
    """Exit 2, nothing printed on stdout, one stderr line naming ``names``."""
    assert status == 2, err
    assert out == "", "the run started"
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    for name in names:
        assert name in err, err


@pytest.mark.parametrize(
    "command, option, value",
    _cases("levels", {**DEPLOYMENT_CASES, **FAULT_CASES})
    + _cases("navigate", UGV_CASES)
    + _cases("hil", {**HIL_CASES, **UGV_CASES, "--rc": LENGTH, "--seed": ["-1", str(2**32)]}),
)
def test_every_bad_number_is_one_line_naming_the_option(command, option, value, tmp_path, capsys):
    # hil: a value that got through would only write a mission file, not start programs
    tail = ["--mission-out", str(tmp_path / "m.json")] if command == "hil" else []
    status, out, err = run_main([command, f"{option}={value}", *tail], capsys)
    assert_refused(status, out, err, option)
    assert not (tmp_path / "m.json").exists()


@pytest.mark.parametrize(
    "argv, names",
    [
        (["levels", "--area", "1e-200x1e-200", "--rc", "1e-201"], ["--area"]),
        (["levels", "--rc", "0.001"], ["--rc", "hops"]),  # wider than 16-bit levels count
        (["levels", "--nodes", "1", "--area", "1e-150x1e-150", "--rc", "1e150"], ["--rc"]),
        (["levels", "--deployment", "lattice", "--rc", "0.05"], ["--rc", "lattice"]),
        (["levels", "--deployment", "lattice", "--rc", "5", "--nodes", "10"], ["--nodes"]),
        (["levels", "--deployment", "lattice", "--density", "5"], ["--density"]),
        (["levels", "--fail", "crash:B@500ms"], ["--fail", "no triplet"]),
        (["levels", "--fail", "crash:3@step4"], ["--fail", "no step"]),
        (["levels", "--fail", "crash:400@5ms"], ["--fail", "no node 400"]),
        (["levels", "--fail", "explode:3@5ms"], ["--fail"]),
        (["levels", "--attack", "replay:999"], ["--attack", "no node 999"]),
        (["levels", "--attack", "sinkhole@" + "9" * 400 + ",1"], ["--attack", "finite"]),
        (["levels", "--burst", "1,0"], ["--burst:", "burst_exit > 0"]),
        (["navigate", "--channel", "same", "--ugv-channel", "same"], ["--ugv-channel"]),
        (["navigate", "--start", "801,10"], ["--start", "outside"]),
        (["navigate", "--adc-range-db", "4000"], ["--adc-range-db", "smallest reading"]),
        (["hil", "--channel", "a", "--radio-channel", "a", "--ugv-channel", "b"], ["--channel"]),
        (["hil", "--channel", "a", "--radio-channel", "b", "--ugv-channel", "b"], ["--radio"]),
        (["hil", "--channel", "b", "--radio-channel", "a", "--ugv-channel", "b"], ["--ugv"]),
        # bench: refused before the first benchmark, not after minutes of them
        (["bench", "--sizes", f"100,{MAX_NODES + 1}"], ["--sizes", str(MAX_NODES)]),
        (["bench", "--sizes", "1"], ["--sizes"]),
        (["bench", "--navigate-nodes", "1"], ["--navigate-nodes"]),
        (["bench", "--navigate-nodes", str(MAX_NODES + 1)], ["--navigate-nodes", str(MAX_NODES)]),
        (["bench", "--navigate-nodes", "-5"], ["--navigate-nodes"]),
        (["trace", "stats", "none.log", "--bitrate", "20M"], ["--bitrate", "1000..1000000"]),
        (["trace", "stats", "none.log", "--bitrate", "125k,0"], ["--bitrate"]),
    ],
)
def test_nonsense_is_refused_before_anything_starts(argv, names, capsys):
    status, out, err = run_main(argv, capsys)
    assert_refused(status, out, err, *names)


def test_a_lattice_is_refused_before_it_is_built(capsys):
    """Memory follows the node limit, not --rc: an 800x600 lattice of edge 1 would be
    550,000 points, refused before they all exist."""
    tracemalloc.start()
    try:
        status = main(["levels", "--deployment", "lattice", "--rc", "1"])
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert status == 2 and "--rc" in capsys.readouterr().err
    assert peak < 20e6, f"{peak / 1e6:.0f} MB to refuse a lattice"


def _field(tmp_path: Path, document, name: str = "field.json") -> Path:
    path = tmp_path / name
    path.write_text(document if isinstance(document, str) else json.dumps(document))
    return path


def _nodes(count: int = 3, **first) -> list[dict]:
    nodes = [{"id": i, "x": 10.0 * i, "y": 5.0, "target": i == 0} for i in range(count)]
    nodes[0].update(first)
    return nodes


BAD_DEPLOYMENTS = {
    "truncated JSON": '{"rc": 5, "nodes": [{"id": 0,',
    "binary garbage": "\x00\xff\xfe\x13garbage",
    "a list": [1, 2, 3],
    "no nodes key": {"rc": 5},
    "no rc key": {"nodes": _nodes()},
    "empty node list": {"rc": 5, "nodes": []},
    "nodes not a list": {"rc": 5, "nodes": {"0": {}}},
    "a node not an object": {"rc": 5, "nodes": [1, 2]},
    "duplicate ids": {"rc": 5, "nodes": [*_nodes(2), {"id": 1, "x": 0, "y": 0}]},
    "a float id": {"rc": 5, "nodes": [*_nodes(1), {"id": 1.5, "x": 1, "y": 1}]},  # int(): 1
    "a boolean id": {"rc": 5, "nodes": [*_nodes(1), {"id": True, "x": 1, "y": 1}]},
    "a string id": {"rc": 5, "nodes": [*_nodes(1), {"id": "1", "x": 1, "y": 1}]},
    "ids not 0..n-1": {"rc": 5, "nodes": _nodes(2, id=7)},
    "target 'no'": {"rc": 5, "nodes": [*_nodes(2), {"id": 2, "x": 1, "y": 1, "target": "no"}]},
    "a string x": {"rc": 5, "nodes": _nodes(x="12")},
    "a boolean y": {"rc": 5, "nodes": _nodes(y=False)},
    "an infinite x": '{"rc": 5, "nodes": [{"id": 0, "x": 1e999, "y": 0, "target": true}]}',
    "NaN": '{"rc": NaN, "nodes": [{"id": 0, "x": 0, "y": 0, "target": true}]}',
    "width 0": {"rc": 5, "width": 0, "height": 10, "nodes": _nodes()},
    "negative height": {"rc": 5, "width": 100, "height": -10, "nodes": _nodes()},
    "a node outside": {"rc": 5, "width": 15, "height": 10, "nodes": _nodes()},
    "a node at negative x": {"rc": 5, "nodes": _nodes(x=-1)},
    "all nodes at 0,0 (width 0)": {"rc": 5, "nodes": [{"id": 0, "x": 0, "y": 0, "target": True}]},
    "rc 0": {"rc": 0, "nodes": _nodes()},
    "rc a string": {"rc": "5", "nodes": _nodes()},
    "no target": {"rc": 5, "nodes": _nodes(target=False)},
    "a seed of -1": {"rc": 5, "seed": -1, "nodes": _nodes()},
    "deeply nested": "[" * 100_000 + "]" * 100_000,
}


@pytest.mark.parametrize("document", BAD_DEPLOYMENTS.values(), ids=BAD_DEPLOYMENTS.keys())
def test_a_broken_deployment_file_is_one_line_naming_it(document, tmp_path, capsys):
    path = _field(tmp_path, document)
    status, out, err = run_main(["levels", "--deployment", str(path)], capsys)
    assert_refused(status, out, err, str(path))


def test_a_million_nodes_are_refused_naming_the_limit(tmp_path, capsys):
    nodes = ",".join(f'{{"id":{i},"x":0,"y":0}}' for i in range(10**6))
    path = _field(tmp_path, f'{{"rc":5,"nodes":[{nodes}]}}')
    status, out, err = run_main(["levels", "--deployment", str(path)], capsys)
    assert_refused(status, out, err, str(path), str(MAX_NODES))


@pytest.mark.parametrize("option", ["--nodes=30", "--area=300x200", "--targets=2", "--rc=9"])
def test_deployment_options_are_not_silently_ignored_by_a_file(option, tmp_path, capsys):
    path = _field(tmp_path, {"rc": 15, "nodes": _nodes()})
    status, out, err = run_main(["levels", "--deployment", str(path), option], capsys)
    assert_refused(status, out, err, option.split("=")[0], "no effect")


def _mission(tmp_path: Path, name: str = "m.json") -> Path:
    deployment = random_deployment(20, 200, 150, density=10, seed=3, resample=True)
    mission = make_mission(deployment, 3, NavigationParams())
    return write_mission(mission, tmp_path / name)


def _doctored(tmp_path: Path, change) -> Path:
    path = _mission(tmp_path)
    document = json.loads(path.read_text())
    change(document)
    return _field(tmp_path, document, "bad-mission.json")


def _set(*keys_value):
    *keys, value = keys_value

    def change(document):
        entry = document
        for key in keys[:-1]:
            entry = entry[key]
        if value is _DELETE:
            del entry[keys[-1]]
        else:
            entry[keys[-1]] = value

    return change


_DELETE = object()
PARAMS = ("mission", "params")
BAD_MISSIONS = {
    "adc_period_ms 0": (_set(*PARAMS, "adc_period_ms", 0), "mission.params.adc_period_ms"),
    "adc_period_ms 2.5": (_set(*PARAMS, "adc_period_ms", 2.5), "adc_period_ms"),
    "ra below 2 r_c": (_set(*PARAMS, "ra", 1.0), "mission.params.ra"),
    "listeners 2": (_set(*PARAMS, "listeners", 2), "mission.params.listeners"),
    "listeners true": (_set(*PARAMS, "listeners", True), "listeners"),
    "rho a string": (_set(*PARAMS, "rho", "5"), "mission.params.rho"),
    "rho 1e308": (_set(*PARAMS, "rho", 1e308), "rho"),
    "step 0": (_set(*PARAMS, "step", 0), "mission.params.step"),
    "m 0.5": (_set(*PARAMS, "m", 0.5), "mission.params.m"),
    "a negative": (_set(*PARAMS, "a", -1), "mission.params.a"),
    "start outside": (_set(*PARAMS, "start", [-5, 10]), "mission.params.start"),
    "start one number": (_set(*PARAMS, "start", [5]), "mission.params.start"),
    "start missing": (_set(*PARAMS, "start", None), "mission.params.start"),
    "beacon 'no'": (_set(*PARAMS, "beacon", "no"), "mission.params.beacon"),
    "stepping 'fast'": (_set(*PARAMS, "stepping", "fast"), "mission.params.stepping"),
    "tolerance 0": (_set(*PARAMS, "tolerance", 0), "mission.params.tolerance"),
    "adc bits 3": (_set(*PARAMS, "adc", "bits", 3), "mission.params.adc.bits"),
    "adc transfer cubic": (_set(*PARAMS, "adc", "transfer", "cubic"), "adc.transfer"),
    "adc full scale 0": (_set(*PARAMS, "adc", "full_scale", 0), "adc.full_scale"),
    "adc noise -1": (_set(*PARAMS, "adc", "noise_lsb", -1), "adc.noise_lsb"),
    "adc not an object": (_set(*PARAMS, "adc", 12), "mission.params.adc"),
    "an unknown key": (_set(*PARAMS, "speed", 3), "speed"),
    "a missing key": (_set(*PARAMS, "rho", _DELETE), "rho"),
    "seed -1": (_set("mission", "seed", -1), "mission.seed"),
    "seed 1.5": (_set("mission", "seed", 1.5), "mission.seed"),
    "params a list": (_set(*PARAMS, [1]), "mission.params"),
    "no mission": (_set("mission", _DELETE), "mission"),
    "a node outside": (_set("nodes", 0, "x", -3.0), "outside"),
}


@pytest.mark.parametrize("change, key", BAD_MISSIONS.values(), ids=BAD_MISSIONS.keys())
def test_a_bad_mission_file_is_refused_as_the_command_line_would(change, key, tmp_path, capsys):
    path = _doctored(tmp_path, change)
    out_path = tmp_path / "copy.json"
    status, out, err = run_main(
        ["hil", "--mission", str(path), "--mission-out", str(out_path)], capsys
    )
    assert_refused(status, out, err, str(path), key)
    assert not out_path.exists()


def test_every_rehearsal_program_refuses_a_bad_mission_before_its_bus(tmp_path, capsys):
    path = _doctored(tmp_path, _set(*PARAMS, "adc_period_ms", 0))
    for argv in (
        ["node", "--nodes", "0-3", "--channel", "x"],
        ["plant", "--channel", "x", "--radio-channel", "y", "--ugv-channel", "z"],
        ["ugv", "--radio-channel", "y", "--ugv-channel", "z"],
    ):
        status, out, err = run_main(
            [*argv, "--interface", "remote", "--mission", str(path)], capsys
        )
        assert_refused(status, out, err, "adc_period_ms")


@pytest.mark.parametrize("deep", ["[" * 100_000, "{" + '"a":{' * 100_000])
def test_a_deeply_nested_mission_is_one_line(deep, tmp_path, capsys):
    path = _field(tmp_path, deep, "deep.json")
    status, out, err = run_main(["hil", "--mission", str(path)], capsys)
    assert_refused(status, out, err, str(path), "nested")


def test_options_ignored_by_a_mission_file_are_refused(tmp_path, capsys):
    path = _mission(tmp_path)
    for option in ("--nodes=30", "--seed=4", "--rho=3", "--adc-bits=10", "--deployment=lattice"):
        status, out, err = run_main(["hil", "--mission", str(path), option], capsys)
        assert_refused(status, out, err, option.split("=")[0], "with --mission")


# ---------------------------------------------------------------- outputs


def _outputs(tmp_path: Path) -> dict[str, list]:
    folder = tmp_path / "folder.log"  # a trace's suffix, and still a directory
    folder.mkdir()
    return {
        "a missing folder": [tmp_path / "missing" / "x.json"],
        "a directory": [folder],
        "/proc": [Path("/proc/x.json")],
    }


@pytest.mark.parametrize("command", ["levels", "navigate"])
@pytest.mark.parametrize("option", ["--scenario-out", "--trace"])
@pytest.mark.parametrize("where", ["a missing folder", "a directory", "/proc"])
def test_an_output_that_cannot_be_written_is_refused_first(
    command, option, where, tmp_path, capsys
):
    (path,) = _outputs(tmp_path)[where]
    if option == "--trace" and not path.is_dir():
        path = path.with_suffix(".log")
    status, out, err = run_main([command, "--nodes", "30", option, str(path)], capsys)
    assert_refused(status, out, err, option)


@pytest.mark.parametrize(
    "argv, names",
    [
        (["levels", "--trace", "{d}/x.json"], ["--trace", "trace format"]),
        (["navigate", "--plot", "{d}/x.nosuchext"], ["--plot", "matplotlib"]),
        (["navigate", "--plot", "{d}/x"], ["--plot"]),
        (["levels", "--trace", "{d}/same.log", "--scenario-out", "{d}/same.log"], ["same file"]),
        (["navigate", "--plot", "{d}/f.png", "--scenario-out", "{d}/f.png"], ["same file"]),
        (["navigate", "--trace", "{d}/a/../f.log", "--scenario-out", "{d}/f.log"], ["same"]),
        (["hil", "--mission-out", "{d}/x.json", "--trace", "{d}/x.log"], ["--trace"]),
        (["hil", "--mission-out", "{d}/x.json", "--workdir", "{d}"], ["--workdir"]),
        (["hil", "--mission-out", "{d}/x.json", "--check"], ["--check"]),
        (["hil", "--trace", "{d}/x.log", "--workdir", "{d}"], ["--trace", "--workdir"]),
        (["hil", "--workdir", "{d}/missing/w"], ["--workdir", "does not exist"]),
        (["hil", "--workdir", "{d}/file.txt"], ["--workdir", "not a folder"]),
        (["hil", "--trace", "{d}/x.txt"], ["--trace"]),
        (["hil", "--mission-out", "{d}/missing/x.json"], ["--mission-out"]),
    ],
)
def test_outputs_are_checked_and_never_two_on_one_path(argv, names, tmp_path, capsys):
    (tmp_path / "a").mkdir()
    (tmp_path / "file.txt").write_text("keep")
    argv = [arg.format(d=tmp_path) for arg in argv]
    before = sorted(tmp_path.rglob("*"))
    status, out, err = run_main([*argv, "--nodes", "30"], capsys)
    assert_refused(status, out, err, *names)
    assert sorted(tmp_path.rglob("*")) == before, "something was written"


def test_an_output_never_replaces_an_input(tmp_path, capsys):
    field = _field(tmp_path, {"rc": 15, "nodes": _nodes()})
    status, out, err = run_main(
        ["levels", "--deployment", str(field), "--scenario-out", str(field)], capsys
    )
    assert_refused(status, out, err, "--scenario-out", "--deployment")
    mission = _mission(tmp_path, "x.json")
    before = mission.read_text()
    # the trace's scenario (x.json, next to x.log) would replace the mission itself
    status, out, err = run_main(
        ["hil", "--mission", str(mission), "--trace", str(tmp_path / "x.log")], capsys
    )
    assert_refused(status, out, err, "--trace", "--mission")
    assert mission.read_text() == before


def test_a_rehearsal_program_checks_its_report_before_its_bus(tmp_path, capsys):
    mission = _mission(tmp_path)
    report = tmp_path / "missing" / "r.json"
    argv = ["node", "--mission", str(mission), "--nodes", "0-3", "--interface", "remote"]
    status, out, err = run_main([*argv, "--channel", "x", "--report", str(report)], capsys)
    assert_refused(status, out, err, "--report")


def test_signal_handlers_are_restored_after_main(capsys):
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    assert main(["levels", "--nodes", "20", "--json"]) == 0
    assert main(["hil", "--nodes", "20", "--interface", "virtual"]) == 2
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


# ---------------------------------------------------------------- stopped runs


@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_a_stopped_run_leaves_its_output_as_it_was(number, tmp_path):
    """The signal comes while the mission runs, whatever the machine's speed: watched, it
    is held back to a thousandth of its pace (minutes of wall time) and says when it has
    begun (its live view's address), and only then is it signalled."""
    out = tmp_path / "X.json"
    out.write_text("previous")
    run = subprocess.Popen(
        [sys.executable, "-m", "wsan_nav.tools.cli", "navigate", "--scenario-out", str(out)]
        + ["--watch", "127.0.0.1:0", "--watch-speed", "0.001"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready = run.stderr.readline()  # printed as the mission starts
        assert ready.startswith("wsan navigate: watch at http://127.0.0.1:"), (
            ready + run.communicate()[1]
        )
        run.send_signal(number)
        stdout, stderr = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
    assert stdout == ""
    assert out.read_text() == "previous"
    assert [p.name for p in tmp_path.iterdir()] == ["X.json"]
    if number != signal.SIGKILL:
        assert run.returncode == 128 + number and stderr.strip() == "wsan navigate: interrupted"


def test_two_runs_at_once_in_one_folder(tmp_path):
    runs = [
        subprocess.Popen(
            [sys.executable, "-m", "wsan_nav.tools.cli", "levels", "--nodes", str(nodes)]
            + ["--scenario-out", str(tmp_path / f"{nodes}.json"), "--json"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for nodes in (300, 301)
    ]
    for run in runs:
        _, stderr = run.communicate(timeout=300)
        assert run.returncode == 0, stderr
    for nodes in (300, 301):
        assert len(json.loads((tmp_path / f"{nodes}.json").read_text())["nodes"]) == nodes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["300.json", "301.json"]


def test_json_output_is_strict(tmp_path, capsys):
    """--json and scenario files are strict JSON (a NaN would be a bug to report)."""
    out = tmp_path / "s.json"
    assert (
        main(
            ["navigate", "--nodes", "60", "--area", "300x200", "--seed", "2"]
            + ["--resample", "--json", "--scenario-out", str(out)]
        )
        == 0
    )
    strict = {"parse_constant": lambda name: pytest.fail(f"{name} in JSON")}
    json.loads(capsys.readouterr().out, **strict)
    json.loads(out.read_text(), **strict)


def test_a_wsan_subprocess_error_is_one_line(tmp_path):
    """The console entry point itself (no pytest around it): one line, exit 2."""
    result = wsan("navigate", "--step", "inf", timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines() == [result.stderr.strip()]
    assert "--step" in result.stderr


# -- found by a second hostile pass ------------------------------------------------------


def test_a_rehearsal_never_writes_over_its_deployment_file(tmp_path, capsys):
    field = tmp_path / "run.json"
    assert main(["levels", "--nodes", "30", "--resample", "--scenario-out", str(field)]) == 0
    capsys.readouterr()
    before = field.read_bytes()
    for outputs in (["--trace", str(tmp_path / "run.log")], ["--mission-out", str(field)]):
        status, out, err = run_main(["hil", "--deployment", str(field), *outputs], capsys)
        assert_refused(status, out, err, "--deployment")
    assert field.read_bytes() == before


def test_a_rehearsals_workdir_must_be_its_own(tmp_path, capsys):
    workdir = tmp_path / "wd"
    workdir.mkdir()
    (workdir / "precious.txt").write_text("mine")
    status, out, err = run_main(["hil", "--nodes", "30", "--workdir", str(workdir)], capsys)
    assert_refused(status, out, err, "--workdir", "holds other files")
    assert (workdir / "precious.txt").read_text() == "mine"


def test_two_rehearsals_cannot_share_a_workdir(tmp_path, capsys):
    from wsan_nav.tools.cli.hil import WORKDIR_LOCK
    from wsan_nav.tools.files import holding

    workdir = tmp_path / "wd"
    workdir.mkdir()
    with holding(workdir, WORKDIR_LOCK, "rehearsal"):  # as a running rehearsal does
        status, out, err = run_main(["hil", "--nodes", "30", "--workdir", str(workdir)], capsys)
    assert status == 2 and "another rehearsal" in err and "Traceback" not in err


def test_a_program_on_a_silent_server_stops_at_sigterm(tmp_path):
    import socket

    mission = _mission(tmp_path)
    with socket.socket() as server:  # accepts connections, never answers
        server.bind(("127.0.0.1", 0))
        server.listen()
        port = server.getsockname()[1]
        program = subprocess.Popen(
            [sys.executable, "-m", "wsan_nav.tools.cli", "node", "--mission", str(mission)]
            + ["--nodes", "0-5", "--interface", "remote", "--channel", f"127.0.0.1:{port}"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            connection, _ = server.accept()  # it is opening its bus
            time.sleep(0.5)
            program.send_signal(signal.SIGTERM)
            _, err = program.communicate(timeout=30)
            connection.close()
        finally:
            if program.poll() is None:
                program.kill()
    assert program.returncode == 128 + signal.SIGTERM and "Traceback" not in err


def test_a_sweep_never_writes_into_a_folder_of_other_files(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "summary.md").write_text("my notes")
    status, stdout, err = run_main(
        ["sweep", "fig4", "--trials", "1", "--densities", "10", "--out", str(out)], capsys
    )
    assert status == 2 and "holds other files" in err
    assert sorted(p.name for p in out.iterdir()) == ["summary.md"]


def test_a_field_too_dense_to_hold_is_refused_not_built(capsys):
    argv = ["levels", "--nodes", "5000", "--area", "100x100", "--rc", "1000"]
    status, out, err = run_main(argv, capsys)
    assert_refused(status, out, err, "--rc", "links")


def test_a_fifo_is_no_input_file(tmp_path, capsys):
    fifo = tmp_path / "field.json"
    os.mkfifo(fifo)
    status, out, err = run_main(["levels", "--deployment", str(fifo)], capsys)
    assert_refused(status, out, err, "not a regular file")
    trace = tmp_path / "run.log"
    os.mkfifo(trace)
    status, out, err = run_main(["trace", "stats", str(trace)], capsys)
    assert_refused(status, out, err, "not a regular file")


def test_a_key_given_twice_is_refused(tmp_path, capsys):
    field = _field(tmp_path, None)
    field.write_text('{"rc": 5, "rc": 6, "width": 9, "height": 9, "nodes": []}')
    status, out, err = run_main(["levels", "--deployment", str(field)], capsys)
    assert_refused(status, out, err, "'rc' given twice")


@pytest.mark.parametrize("option", ["--step", "--rho"])
def test_a_step_or_listener_circle_beyond_r_c_is_refused(option, capsys):
    argv = ["navigate", "--nodes", "40", "--area", "120x120", option, "100"]
    status, out, err = run_main(argv, capsys)
    assert_refused(status, out, err, option, "at most r_c")


def test_a_hand_edited_scenario_is_a_failed_check_not_a_traceback(tmp_path, capsys):
    trace, scenario = tmp_path / "run.log", tmp_path / "run.json"
    argv = ["navigate", "--nodes", "40", "--resample", "--trace", str(trace)]
    assert main([*argv, "--scenario-out", str(scenario)]) == 0
    document = json.loads(scenario.read_text())
    document["levels"] = "x"
    scenario.write_text(json.dumps(document))
    capsys.readouterr()
    assert main(["trace", "verify", str(trace), "--scenario", str(scenario)]) == 1
    captured = capsys.readouterr()
    assert "FAIL  scenario: levels must be an object" in captured.out
    assert "Traceback" not in captured.err


def _say_and_wait(path: str) -> None:
    """A benchmark size's run that never ends, in its own process: it says its pid."""
    import threading

    Path(path).write_text(str(os.getpid()))
    threading.Event().wait()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_a_stopped_bench_does_not_wait_for_the_size_it_runs(number, tmp_path):
    """``wsan bench`` runs each scaling size in a process of its own: stopped, it stops
    that process at once (SIGINT) or the process follows it (SIGTERM, SIGKILL)."""
    from tests.conftest import alive

    ready = tmp_path / "pid"
    code = (
        "import sys; from wsan_nav.tools.bench import in_own_process; "
        "from tests.test_hostile import _say_and_wait; in_own_process(_say_and_wait, sys.argv[1])"
    )
    run = subprocess.Popen(
        [sys.executable, "-c", code, str(ready)], stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 120
        while not ready.exists() or not ready.read_text():  # the size's process has begun
            assert run.poll() is None and time.monotonic() < deadline, run.communicate()
            time.sleep(0.05)
        size = int(ready.read_text())
        run.send_signal(number)
        run.communicate(timeout=60)  # the size never ends: only a bench that stops it does
    finally:
        if run.poll() is None:
            run.kill()
    deadline = time.monotonic() + 10
    while alive(size) and time.monotonic() < deadline:  # SIGKILL: its parent-death signal
        time.sleep(0.05)
    assert not alive(size)


# ---------------------------------------------------------------- a loaded machine

#: the mode whose clean trace failed verify on a loaded CI machine ("UGV_OFF_AUTH from
#: 131070: bad MAC or stale")
LOADED = "threads runtime, hardened, auth, 10 % loss, jitter, B crashes"


def _stalled_ugv(monkeypatch, stall_s: float) -> list[bytes]:
    """The UGV's thread kept off the CPU for ``stall_s`` between making its first
    UGV_OFF (its freshness value, its MAC) and sending it, as on a loaded machine:
    the frame's bytes, once sent."""
    from wsan_nav.ugv.controller.controller import UgvController

    send, stalled = UgvController._send_net, []

    def late(self, name, **signals):
        if name != "UGV_OFF" or stalled:
            return send(self, name, **signals)
        frame = self.radio.encode(name, self.ugv_id, **signals)
        time.sleep(stall_s)  # the stall itself: what is checked is verify's reading of it
        self.net.send(frame)
        self.frames_sent[self.radio.wire_name(name)] += 1
        stalled.append(bytes(frame.data))

    monkeypatch.setattr(UgvController, "_send_net", late)
    return stalled


@pytest.mark.parametrize("stall_s", [0.45, 1.5])  # past SecOC's window; past its 10 bits too
def test_a_frame_a_stalled_thread_sent_late_is_stale_not_forged(tmp_path, monkeypatch, stall_s):
    """On the wall clock a frame may go out any time after its sender made it: its
    receivers drop it as stale, and verify says so (its MAC is good for the sender's
    clock then), instead of failing the run for a bad MAC."""
    from tests.test_verify import MODES, failures, record_run
    from wsan_nav.tools.trace.records import load
    from wsan_nav.tools.trace.verify.events import events
    from wsan_nav.tools.trace.verify.model import load_scenario

    stalled = _stalled_ugv(monkeypatch, stall_s)
    trace, scenario = record_run(tmp_path, 2, **MODES[LOADED])
    assert failures(trace, scenario) == []
    records, _ = load(trace)
    late = [
        event
        for event in events(records, load_scenario(scenario))
        if event.record.name == "UGV_OFF_AUTH" and bytes(event.record.frame.data) == stalled[0]
    ]
    assert len(late) == 1 and late[0].stale and not late[0].accepted


@pytest.fixture(scope="module")
def threads_auth(tmp_path_factory):
    from tests.test_verify import MODES, record_run

    return record_run(tmp_path_factory.mktemp("threads-auth"), 2, **MODES[LOADED])


def _ugv_off(lines: list[str]) -> int:
    from tests.test_verify import _type_name

    return next(i for i, line in enumerate(lines) if _type_name(line) == "UGV_OFF_AUTH")


def test_a_forged_mac_on_the_wall_clock_is_still_tampering(tmp_path, threads_auth):
    from tests.test_verify import _failed_names, _frame, _lines, _with, _write

    trace, scenario = threads_auth
    lines = _lines(trace)
    index = _ugv_off(lines)
    data = _frame(lines[index])[1]
    lines[index] = _with(lines[index], data=data[:-1] + bytes([data[-1] ^ 1]))
    assert "frames of the mode" in _failed_names(_write(tmp_path, lines), scenario)


def test_a_replayed_frame_on_the_wall_clock_is_not_taken_for_a_late_one(tmp_path, threads_auth):
    """A copy of the UGV's frame right after it: its MAC is good for a value the UGV
    has used already, which a late frame's cannot be (a device's values only grow)."""
    from tests.test_verify import _failed_names, _lines, _write

    trace, scenario = threads_auth
    lines = _lines(trace)
    index = _ugv_off(lines)
    lines.insert(index + 1, lines[index])
    assert "frames of the mode" in _failed_names(_write(tmp_path, lines), scenario)
