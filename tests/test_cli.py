"""The ``wsan`` command line: output, JSON keys, scenario file, bad input."""

from __future__ import annotations

import json

import pytest

from tests.conftest import run_main
from wsan_nav.tools.cli import main


def test_levels_json_has_the_documented_keys(capsys):
    assert main(["levels", "--nodes", "60", "--json", "--seed", "4"]) == 0
    report = json.loads(capsys.readouterr().out)
    for key in (
        "nodes",
        "density",
        "max_level",
        "broadcasts",
        "messages_per_node",
        "frames",
        "levels_match_bfs",
        "wall_s",
    ):
        assert key in report
    assert report["nodes"] == 60 and report["levels_match_bfs"] is True
    assert report["density"] == pytest.approx(10.0)


def test_levels_text_summary_and_scenario_file(tmp_path, capsys):
    out = tmp_path / "scenario.json"
    assert main(["levels", "--nodes", "40", "--targets", "2", "--scenario-out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "levels_match_bfs  true" in text and "messages per node" in text
    scenario = json.loads(out.read_text())
    assert len(scenario["nodes"]) == 40 and scenario["seed"] == 1 and scenario["rc"] > 0
    assert sum(node["target"] for node in scenario["nodes"]) == 2
    assert all(
        {"id", "x", "y", "target", "level", "broadcasts"} <= set(n) for n in scenario["nodes"]
    )
    # the scenario is itself a deployment file
    assert main(["levels", "--deployment", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["nodes"] == 40


def test_lattice_and_threads_from_the_cli(capsys):
    assert (
        main(
            [
                "levels",
                "--deployment",
                "lattice",
                "--nodes",
                "60",
                "--area",
                "300x200",
                "--runtime",
                "threads",
                "--json",
            ]
        )
        == 0
    )
    assert json.loads(capsys.readouterr().out)["levels_match_bfs"] is True


@pytest.mark.parametrize(
    "args",
    [
        ["levels", "--nodes", "-5"],
        ["levels", "--nodes", "zero"],
        ["levels", "--rc", "0"],
        ["levels", "--density", "-2"],
        ["levels", "--rc", "5", "--density", "3"],
        ["levels", "--area", "800by600"],
        ["levels", "--deployment", "/no/such/file.json"],
        ["levels", "--interface", "no_such_interface"],
        ["levels", "--runtime", "fibers"],
        ["levels", "--targets", "0"],
        ["nonsense"],
    ],
)
def test_bad_input_is_one_line_nonzero_no_traceback(args, capsys):
    status, _, err = run_main(args, capsys)
    assert status != 0
    assert len(err.strip().splitlines()) == 1, err
    assert "error" in err


def test_garbage_deployment_file(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    status, _, err = run_main(["levels", "--deployment", bad], capsys)
    assert status == 2 and len(err.strip().splitlines()) == 1


def test_navigate_json_plot_and_scenario(tmp_path, capsys):
    plot, scenario = tmp_path / "path.png", tmp_path / "run.json"
    args = [
        "navigate",
        "--nodes",
        "80",
        "--area",
        "400x300",
        "--seed",
        "3",
        "--resample",
        "--listeners",
        "16",
        "--json",
        "--plot",
        str(plot),
        "--scenario-out",
        str(scenario),
    ]
    assert main(args) == 0
    report = json.loads(capsys.readouterr().out)
    for key in (
        "reached",
        "phases",
        "steps",
        "distance",
        "shortest",
        "R",
        "straight",
        "lemma1_violations",
        "frames",
        "wall_s",
    ):
        assert key in report
    assert report["reached"] is True and report["R"] >= 1
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    document = json.loads(scenario.read_text())
    navigation = document["navigation"]
    assert len(navigation["path"]) == report["steps"] + 1
    assert len(navigation["triplets"]) == report["phases"] == len(navigation["minima"])
    assert navigation["params"]["listeners"] == 16
    assert all("level" in node for node in document["nodes"])


def test_navigate_text_summary_and_unreachable_start(tmp_path, capsys):
    assert (
        main(["navigate", "--nodes", "60", "--area", "300x200", "--seed", "2", "--resample"]) == 0
    )
    assert "outcome           reached" in capsys.readouterr().out
    # nodes in one corner of the field; the UGV starts in the far corner, out of range
    corner = [{"id": 3 * i + j, "x": 20.0 * i, "y": 20.0 * j} for i in range(3) for j in range(3)]
    corner[0]["target"] = True
    field = tmp_path / "corner.json"
    field.write_text(json.dumps({"rc": 25, "width": 500, "height": 500, "nodes": corner}))
    code = main(["navigate", "--deployment", str(field), "--start", "490,490", "--json"])
    assert code == 1
    assert json.loads(capsys.readouterr().out)["outcome"] == "no_nodes_in_range"


@pytest.mark.parametrize(
    "args",
    [
        ["--listeners", "2"],
        ["--listeners", "65"],
        ["--rho", "0"],
        ["--step", "-1"],
        ["--m", "0.5"],
        ["--start", "a,b"],
        ["--adc-bits", "3"],
        ["--adc-noise", "-1"],
        ["--adc-period", "0"],
        ["--adc-transfer", "cubic"],
        ["--ra", "1"],
    ],
)
def test_navigate_bad_input_is_one_line(args, capsys):
    status, _, err = run_main(["navigate", "--nodes", "30", *args], capsys)
    assert status == 2, err
    assert len(err.strip().splitlines()) == 1, err


def test_a_subcommand_that_cannot_be_imported_leaves_the_others_working(monkeypatch, capsys):
    import importlib
    import sys as _sys

    from wsan_nav.tools import cli

    real = importlib.import_module

    def broken(name, *args, **kwargs):
        if name == "wsan_nav.tools.cli.sweep":
            raise ImportError("No module named 'dask' (a broken optional piece)")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(importlib, "import_module", broken)
    monkeypatch.delitem(_sys.modules, "wsan_nav.tools.cli.sweep", raising=False)
    assert cli.main(["sweep", "fig4", "--trials", "1"]) == 2
    assert "wsan sweep: error: unavailable: No module named 'dask'" in capsys.readouterr().err
    assert cli.main(["levels", "--nodes", "30", "--area", "200x150", "--seed", "1"]) in (0, 1)
    assert "levels" in capsys.readouterr().out
