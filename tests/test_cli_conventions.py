"""What a CAN engineer expects of a command line (issue 29): ``--version``, where a
result came from, summaries a person reads, figures that explain themselves, and
options that mean nothing refused, not dropped."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
from importlib import metadata

import pytest

from tests.conftest import run_main
from wsan_nav.tools.provenance import commit

HEAVY = ("can", "cantools", "numpy", "networkx", "matplotlib")


# --version, and where a --json result came from


def test_version_names_the_distribution_its_commit_and_the_can_libraries():
    """In a fresh interpreter, which also tells that it imported nothing heavy."""
    child = (
        "import sys\nfrom wsan_nav.tools.cli import main\n"
        "try:\n    main(['--version'])\nexcept SystemExit as stop:\n    print(stop.code)\n"
        f"print([name for name in {HEAVY!r} if name in sys.modules])"
    )
    result = subprocess.run(
        [sys.executable, "-c", child], capture_output=True, text=True, timeout=120, check=True
    )
    line, status, heavy = result.stdout.splitlines()
    assert result.stderr == "" and status in ("0", "None") and heavy == "[]"
    assert line.startswith(f"wsan {metadata.version('wsan-nav')} (wsan-nav, commit {commit()})")
    for library in ("python-can", "cantools"):
        assert f"{library} {metadata.version(library)}" in line


def test_a_json_result_says_where_it_came_from(capsys):
    status, out, _ = run_main(["levels", "--nodes", "20", "--json"], capsys)
    assert status == 0
    origin = json.loads(out)["provenance"]
    assert origin["version"] == metadata.version("wsan-nav") and origin["commit"] == commit()
    assert origin["libraries"] == {
        name: metadata.version(name) for name in ("python-can", "cantools")
    }


# options that would mean nothing are refused: one line naming the option, exit 2

TWICE = [
    ["trace", "replay", "run.log", "--map", "net=vcan0", "--map", "net=vcan1"],
    ["trace", "replay", "run.log", "--map", "net=vcan0", "--map", "ugv=vcan1"],
    ["trace", "stats", "run.log", "--bitrate", "net=500k", "--bitrate", "ugv=125k"],
    ["trace", "decode", "run.log", "--channels", "net=1", "--channels", "ugv=2"],
    ["navigate", "--bitrate", "net=500k", "--bitrate", "ugv=125k"],
    ["levels", "--bitrate", "500k", "--bitrate", "500k"],  # even the same: one is dropped
]


@pytest.mark.parametrize("argv", TWICE, ids=lambda argv: " ".join(argv[:3]))
def test_an_option_of_several_items_given_twice_is_refused(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # nothing is read or written: refused while parsing
    status, out, err = run_main(argv, capsys)
    option = next(word for word in argv if argv.count(word) == 2 and word.startswith("--"))
    assert status == 2 and out == ""
    assert err.strip() == (
        f"wsan {' '.join(argv[:2] if argv[0] == 'trace' else argv[:1])}: error: "
        f"argument {option}: given twice, and only the last would count; give its items "
        "in one, comma-separated"
    )


def test_options_meant_to_be_repeated_append_and_those_of_items_refuse_a_second(capsys):
    from wsan_nav.tools.cli import build_parser

    args = build_parser().parse_args(
        ["navigate", "--fail", "crash:3@10ms", "--fail", "crash:4@10ms", "--start", "1,1"]
        + ["--start", "2,2", "--attack", "babble:3", "--attack", "babble:4"]
    )
    assert [str(fault) for fault in args.fail] == ["crash:3@10ms", "crash:4@10ms"]
    assert args.start == [(1.0, 1.0), (2.0, 2.0)] and len(args.attack) == 2
    with pytest.raises(SystemExit) as stop:
        build_parser().parse_args(
            ["navigate", "--fail", "crash:3@10ms", "--bitrate", "net=1M", "--bitrate", "ugv=1M"]
        )
    assert stop.value.code == 2 and "argument --bitrate: given twice" in capsys.readouterr().err


MEANINGLESS = [
    (["navigate", "--watch-speed", "2"], "--watch-speed has no effect without --watch"),
    (["navigate", "--watch-fps", "10"], "--watch-fps has no effect without --watch"),
    (
        ["navigate", "--adc-transfer", "linear", "--adc-range-db", "40"],
        "--adc-range-db has no effect with --adc-transfer linear",
    ),
    (
        ["hil", "--adc-transfer", "linear", "--adc-range-db", "40", "--mission-out", "m.json"],
        "--adc-range-db has no effect with --adc-transfer linear",
    ),
    (
        ["trace", "replay", "run.log", "--channel", "vcan0", "--map", "net=vcan1"],
        "--channel has no effect with --map",
    ),
    (["trace", "stats", "run.log", "--per-node", "--json"], "not allowed with argument"),
    (["trace", "stats", "run.log", "--bitrate", "net=500k,net=125k"], "channel net named twice"),
    (["trace", "stats", "run.log", "--bitrate", "500k,500000"], "bitrate 500000 given twice"),
    (["trace", "stats", "run.log", "--bitrate", "ugv=1M,ugv=1M"], "channel ugv named twice"),
    (
        ["trace", "animate", "run.log", "--scenario", "s.json", "-o", "s.png", "--fps", "5"],
        "--fps has no effect on a still (.png)",
    ),
    (
        ["trace", "animate", "run.log", "--scenario", "s.json", "-o", "s.png", "--speed", "2"],
        "--speed has no effect on a still (.png)",
    ),
    (
        ["trace", "animate", "run.log", "--scenario", "s.json", "-o", "S.PNG"]
        + ["--flood-speed", "2"],
        "--flood-speed has no effect on a still (.png)",
    ),
    (["levels", "--bitrate", "ugv=125k"], "ugv= has no effect without a UGV"),
    (["levels", "--bitrate", "net=500k,ugv=125k"], "ugv= has no effect without a UGV"),
    (["hil", "--mission-out", "m.json", "--timeout", "5"], "--timeout has no effect"),
    (["hil", "--mission-out", "m.json", "--node-programs", "3"], "--node-programs has no effect"),
    (["hil", "--mission-out", "m.json", "--interface", "socketcan"], "--interface has no effect"),
]


@pytest.mark.parametrize("argv, message", MEANINGLESS, ids=lambda v: str(v)[:40])
def test_an_option_whose_partner_is_absent_is_refused(argv, message, tmp_path, monkeypatch, capsys):
    """Refused before anything is read, run or written (no input file exists here)."""
    monkeypatch.chdir(tmp_path)
    given = [*argv, "--nodes", "20"] if argv[0] in ("navigate", "levels") else argv
    status, out, err = run_main(given, capsys)
    assert status == 2 and out == ""
    assert message in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_the_same_options_with_their_partner_are_accepted(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = ["hil", "--nodes", "20", "--adc-range-db", "40", "--mission-out", "m.json"]
    assert run_main([*argv, "--adc-transfer", "linear"], capsys)[0] == 2
    assert run_main([*argv, "--adc-transfer", "log"], capsys)[0] == 0
    mission = json.loads((tmp_path / "m.json").read_text())
    assert '"dynamic_range_db": 40' in json.dumps(mission)
    from wsan_nav.tools.cli import build_parser

    assert run_main(["levels", "--nodes", "20", "--bitrate", "125k"], capsys)[0] == 0  # both
    args = build_parser().parse_args(["navigate", "--watch", "0", "--watch-speed", "2"])
    assert args.watch_speed == 2.0
    args = build_parser().parse_args(["trace", "stats", "x.log", "--bitrate", "500k,ugv=125k"])
    assert args.bitrate == {None: (500_000,), "ugv": (125_000,)}


# the reason a planned fault never applied


def test_a_reboot_of_a_node_removed_first_says_so(capsys):
    field = ["--nodes", "60", "--area", "300x200", "--seed", "2", "--resample"]
    argv = ["navigate", *field, "--fail", "remove:5@step2", "--fail", "reboot:5@step4"]
    status, _, err = run_main([*argv, "--fail", "crash:B@step5000", "--json"], capsys)
    assert status == 1
    line = err.strip().splitlines()[-1]
    assert line.startswith("wsan navigate: planned faults never applied: ")
    assert "reboot:5@step4 (node 5 was removed before it)" in line
    assert re.search(r"crash:B@step5000 \(the mission ended first, at step \d+, \d+ ms\)", line)


def test_the_injector_records_which_removed_nodes_refused_a_fault():
    from wsan_nav.bus.factory import resolve_bus_config
    from wsan_nav.tools.faults import parse_fault
    from wsan_nav.tools.levels import run_levels
    from wsan_nav.ugv.plant.deployment import random_deployment

    deployment = random_deployment(60, 300, 200, density=10, seed=5, resample=True)
    node = next(n for n in range(deployment.n) if n not in deployment.targets)
    faults = [parse_fault(f"remove:{node}@300ms"), parse_fault(f"reboot:{node}@900ms")]
    result = run_levels(deployment, resolve_bus_config(), "sched", 5, node_faults=faults)
    assert result.faults["refused"] == [{"fault": f"reboot:{node}@900ms", "removed": [node]}]
    assert [f["kind"] for f in result.faults["pending"]] == ["reboot"]


# wsan hil: a summary a person reads, and where its live view is


def test_hil_watch_refuses_an_address_it_cannot_serve_before_anything_starts(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        argv = ["hil", "--nodes", "20", "--workdir", "work", "--watch", f"127.0.0.1:{port}"]
        status, out, err = run_main(argv, capsys)
    assert status == 2 and out == ""
    assert err.startswith(f"wsan hil: error: --watch 127.0.0.1:{port}: cannot serve a page there")
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "work").exists()


def test_hil_prints_a_table_and_where_it_serves_the_view(tmp_path, rehearsal_beside_others):
    from wsan_nav.tools.hil.launcher import node_ranges
    from wsan_nav.ugv.plant.deployment import random_deployment

    field = ["--nodes", "40", "--area", "200x150", "--seed", "3", "--resample"]
    deployment = random_deployment(40, 200, 150, density=10, seed=3, resample=True)
    argv = ["hil", *field, "--fail", "remove:5@step2", "--fail", "reboot:5@step4"]
    result = subprocess.run(
        [sys.executable, "-m", "wsan_nav.tools.cli", *argv, "--watch", "0"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert result.returncode == 1, result.stderr  # reached, but a planned fault never applied
    rows = {line[:18].strip(): line[18:] for line in result.stdout.splitlines()}
    assert not re.search(r"[\[\]{}']|True|False|None", result.stdout)  # no Python reprs
    assert rows["field"].startswith(
        f"{deployment.n} nodes in {len(node_ranges(deployment.n, 2))} node programs"
    )
    target = int(re.fullmatch(r"reached \(B = target (\d+)\)", rows["outcome"])[1])
    assert target in deployment.targets
    assert rows["node faults"] == "1 applied (remove 1), 1 never applied"
    said = re.search(r"^wsan hil: watch at (http://127\.0\.0\.1:(\d+)/)$", result.stderr, re.M)
    assert said and int(said[2]) != 0 and rows["watched at"].startswith(f"{said[1]}: ")
    assert result.stderr.strip().splitlines()[-1] == (
        "wsan hil: planned faults never applied: reboot:5@step4 (node 5 was removed before it)"
    )


# figures a person reads without the README


@pytest.fixture(scope="module")
def mission_run():
    from wsan_nav.bus.factory import resolve_bus_config
    from wsan_nav.tools.navigate import run_navigation
    from wsan_nav.ugv.plant.deployment import random_deployment

    deployment = random_deployment(60, 300, 200, density=10, seed=2, resample=True)
    return deployment, run_navigation(deployment, resolve_bus_config(), "sched", 2)


def _overlap(a, b) -> bool:
    """Whether two display boxes share some area."""
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def test_the_path_picture_has_labelled_axes_a_colour_bar_and_one_legend_off_the_field(
    mission_run,
):
    import matplotlib.pyplot as plt

    from wsan_nav.tools.plot import navigation_figure

    deployment, result = mission_run
    figure = navigation_figure(deployment, result)
    figure.canvas.draw()
    field, *others = figure.axes
    assert "field units" in field.get_xlabel() and "field units" in field.get_ylabel()
    [bar] = others  # the phases' colour bar
    assert "phase" in bar.get_ylabel()
    ticks = [float(t) for t in bar.get_yticks() if 1 <= t <= len(result.triplets)]
    assert ticks and all(t.is_integer() for t in ticks)
    assert field.get_legend() is None and len(figure.legends) == 1
    legend = figure.legends[0].get_window_extent()
    assert not _overlap(legend, field.get_window_extent())
    plt.close(figure)


def test_the_view_has_a_colour_bar_of_levels_and_legends_off_the_data(mission_run, tmp_path):
    from wsan_nav.tools.files import write_json
    from wsan_nav.tools.scenario import navigation_scenario
    from wsan_nav.tools.view.fields import field_of_scenario
    from wsan_nav.tools.view.figure import MissionFigure

    deployment, result = mission_run
    write_json(tmp_path / "s.json", navigation_scenario(deployment, result))
    field = field_of_scenario(tmp_path / "s.json")
    view = MissionFigure(field)
    view.canvas.draw()
    bars = [axes for axes in view.figure.axes if axes.get_xlabel().startswith("level")]
    assert len(bars) == 1
    ticks = [float(t) for t in bars[0].get_xticks()]
    assert ticks[0] == 0 and ticks[-1] <= field.max_level and all(t.is_integer() for t in ticks)
    for axes in view.figure.axes:
        legend = axes.get_legend()
        if legend is None:
            continue
        box = legend.get_window_extent().transformed(axes.transData.inverted())
        if axes.get_ylabel() == "bus load":  # the strip: above it
            assert not _overlap(legend.get_window_extent(), axes.get_window_extent())
        else:  # the readings: above the top code, where no bar reaches
            assert box.y0 > field.code_max


def test_fig5_has_one_legend_under_its_panels():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wsan_nav.tools.experiments.fig5 import plot

    rows = [
        {"beacon": beacon, "stepping": "fixed", "listeners": listeners, "density": density}
        | {key: 0.5 for key in ("p_i", "p_i_low", "p_i_high", "R_mean", "R_low", "R_high")}
        | {"reached": 1.0, "reached_low": 0.9, "reached_high": 1.0}
        for beacon, listeners in (("triplet", 4), ("triplet", 8), ("hop", 8))
        for density in (6.0, 8.0)
    ]
    figure = plot(rows, plt)
    figure.tight_layout()  # as the sweep saves it
    figure.canvas.draw()
    legends = [axes.get_legend() for axes in figure.axes if axes.get_legend() is not None]
    assert len(legends) + len(figure.legends) == 1
    [legend] = legends
    labels = [text.get_text() for text in legend.get_texts()]
    assert labels == [
        "4 listeners, fixed step",
        "8 listeners, fixed step",
        "8 listeners, fixed step (hop beacon)",
    ]
    box = legend.get_window_extent()
    assert not any(_overlap(box, axes.get_window_extent()) for axes in figure.axes)
    plt.close(figure)
