"""``wsan bench`` runs and reports every target (figures only; no timing is asserted)."""

from __future__ import annotations

import importlib.util
import json
import sys

import pytest

from wsan_nav.tools import bench
from wsan_nav.tools.bench import BenchResult, Target, floor_row, run_process
from wsan_nav.tools.cli import main
from wsan_nav.tools.cli.bench import format_table


@pytest.fixture
def processes(monkeypatch):
    """Whole processes not started: a runner that records each argv and takes 0.05 s."""
    seen: list[list[str]] = []

    def runner(argv):
        seen.append(list(argv))
        return 0.05, 0

    monkeypatch.setattr(bench, "run_process", runner)
    return seen


def test_bench_prints_rows_and_targets_and_exits_by_them(processes, capsys):
    status = main(
        ["bench", "--sizes", "240,60", "--repeat", "1", "--navigate-nodes", "0", "--json"]
    )
    report = json.loads(capsys.readouterr().out)
    benches = [row["bench"] for row in report["rows"]]
    assert benches.count("alg1-400") == 2 and "navigate-400" in benches and "floor" in benches
    assert {"help", "navigate-help", "navigate-process", "navigate-1M", "animate-gif"} <= set(
        benches
    )
    assert [row["nodes"] for row in report["rows"] if row["bench"] == "alg1-scaling"] == [240, 60]
    assert all(row["ok"] for row in report["rows"])
    targets = report["targets"]
    assert len(targets) == 11 and targets[-1]["value"] == 1.0  # every run was correct
    animate = next(argv for argv in processes if "animate" in argv)
    assert animate[-2] == "-o" and animate[-1].endswith("run.gif")
    for target in targets:  # numbers, and MET exactly when the number meets the goal
        for key in ("value", "goal", "ratio"):
            assert isinstance(target[key], float)
        assert target["ratio"] == pytest.approx(target["value"] / target["goal"])
        wanted = (
            target["value"] <= target["goal"]
            if target["at_most"]
            else (target["value"] >= target["goal"])
        )
        assert target["met"] == wanted
    # labels follow the sizes measured, whatever the order given; goals scale with them
    names = " | ".join(target["target"] for target in targets)
    assert "from 60 to 240 nodes" in names and "240-node level assignment" in names
    assert "60 s × 240/100,000" in names and "10,000" not in names
    by_name = {target["target"]: target for target in targets}
    wall = next(t for n, t in by_name.items() if n.startswith("240-node level assignment, wall"))
    assert wall["goal"] == pytest.approx(60.0 * 240 / 100_000)
    # memory per node: the peak RSS growth between the two largest sizes, against 4 GiB
    # over 100,000 nodes
    memory = next(t for n, t in by_name.items() if n.startswith("memory per node"))
    largest = next(row for row in report["rows"] if row.get("nodes") == 240)
    assert "from 60 to 240 nodes" in next(n for n in by_name if n.startswith("memory"))
    assert memory["value"] == largest["kib_per_node"] and memory["unit"] == "KiB"
    assert memory["goal"] == pytest.approx(4096 * 1024 / 100_000)
    # the emulation speed is the emulated end of the 1 Mbit/s mission over its wall time
    timed = next(row for row in report["rows"] if row["bench"] == "navigate-1M")
    speed = next(t for n, t in by_name.items() if "--bitrate 1M" in n)
    assert timed["emulated_s"] > 0 and speed["value"] == timed["emulated_s"] / timed["wall_s"]
    assert report["notes"][0] == (
        "100,000 nodes: not run (wsan bench --sizes 100,1600,10000,100000 runs it); the level "
        "assignment's goals are scaled to 240 nodes"
    )
    asammdf = importlib.util.find_spec("asammdf") is not None
    assert [note.startswith("asammdf is installed") for note in report["notes"][1:]] == (
        [True] if asammdf else []
    )
    # the exit status is the verdict: non-zero on any MISS
    assert report["met"] == all(target["met"] for target in targets)
    assert status == (0 if report["met"] else 1)


def test_startup_runs_the_help_and_the_default_mission_as_whole_processes(processes):
    rows = [bench.process_row("help", ("--help",), 3), bench.process_row("nav", ("navigate",), 1)]
    wsan = [sys.executable, "-m", "wsan_nav.tools.cli"]
    assert processes == [[*wsan, "--help"]] * 4 + [[*wsan, "navigate"]] * 2  # one to warm up
    assert rows[0]["wall_s"] == 0.05 and rows[0]["ok"] and rows[0]["argv"] == "wsan --help"


def test_the_runner_times_a_real_process_and_reports_its_status():
    wall, status = run_process([sys.executable, "-c", "raise SystemExit(3)"])
    assert wall > 0 and status == 3


def test_a_whole_process_caches_its_bytecode_as_a_user_s_does(monkeypatch):
    monkeypatch.setenv("PYTHONDONTWRITEBYTECODE", "1")
    check = "import sys; sys.exit(3 if sys.dont_write_bytecode else 0)"
    assert run_process([sys.executable, "-c", check])[1] == 0


def test_a_missed_target_exits_non_zero(monkeypatch, capsys):
    missed = BenchResult(
        targets=[Target("t", 2.0, 1.0, "s"), Target("u", 1.0, 1.0, "s")], notes=["n"]
    )
    monkeypatch.setattr(bench, "run_bench", lambda *args: missed)
    assert main(["bench", "--repeat", "1"]) == 1
    out = capsys.readouterr().out
    assert "MISS  t: 2 s (at most 1 s; value/goal 2.000)" in out
    assert "MET   u: 1 s (at most 1 s; value/goal 1.000)" in out
    assert "1 met, 1 missed" in out and "note: n" in out


def test_memory_per_node_is_the_growth_between_the_two_largest_sizes():
    rows = [{"nodes": 100, "peak_rss_mib": 100.0}, {"nodes": 1_100, "peak_rss_mib": 101.0}]
    bench.memory_per_node(rows)
    assert rows[1]["kib_per_node"] == pytest.approx(1024 / 1_000)
    assert rows[1]["kib_per_node_from"] == 100


def test_memory_per_node_is_measured_in_processes_of_their_own():
    """This process's peak RSS made larger than any small size's: measured here, both
    sizes had that peak, and memory per node was 0 KiB, MET."""
    ballast = b"x" * (512 << 20)  # written, so resident: the peak stays after del
    del ballast
    rows = bench._scaling_rows(BenchResult(), (60, 240), 1, lambda text: None)
    here = bench.peak_rss_mib()
    assert [row["nodes"] for row in rows] == [60, 240] and all(row["ok"] for row in rows)
    assert all(row["peak_rss_mib"] < here - 256 for row in rows)
    assert rows[1]["kib_per_node"] > 0 and bench.memory_target(rows[1]).met


def test_memory_that_did_not_grow_is_not_measured_and_not_met(capsys):
    rows = [{"nodes": 100, "peak_rss_mib": 101.0}, {"nodes": 1_100, "peak_rss_mib": 101.0}]
    bench.memory_per_node(rows)
    target = bench.memory_target(rows[1])
    assert rows[1]["kib_per_node"] is None and not target.met
    assert target.to_json()["value"] is None and target.to_json()["ratio"] is None
    assert bench._notes(rows)[0].startswith("memory per node: not measured, peak RSS did not")
    table = format_table(BenchResult(rows=[], targets=[target]))
    assert "MISS  memory per node, peak RSS growth from 100 to 1,100 nodes" in table
    assert ": not measured (at most 41.9 KiB)" in table and "0 met, 1 missed" in table


def test_floor_does_the_per_frame_work():
    row = floor_row(frames=50, deliveries=500)
    assert row["deliveries"] == 500 and row["us_per_delivery"] > 0
