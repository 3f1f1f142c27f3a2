"""``wsan bench`` runs and reports every target (figures only; no timing is asserted)."""

from __future__ import annotations

import json

from wsan_nav.tools.bench import floor_row
from wsan_nav.tools.cli import main


def test_bench_prints_rows_and_targets_and_exits_by_them(capsys):
    status = main(
        ["bench", "--sizes", "120,60", "--repeat", "1", "--navigate-nodes", "0", "--json"]
    )
    report = json.loads(capsys.readouterr().out)
    benches = [row["bench"] for row in report["rows"]]
    assert benches.count("alg1-400") == 2 and "navigate-400" in benches and "floor" in benches
    assert [row["nodes"] for row in report["rows"] if row["bench"] == "alg1-scaling"] == [120, 60]
    assert all(row["ok"] for row in report["rows"])
    targets = report["targets"]
    assert len(targets) == 7 and targets[-1]["value"] == 1.0  # every run was correct
    for target in targets:  # numbers, and MET exactly when the number meets the goal
        assert isinstance(target["value"], float) and isinstance(target["goal"], float)
        wanted = (
            target["value"] <= target["goal"]
            if target["at_most"]
            else (target["value"] >= target["goal"])
        )
        assert target["met"] == wanted
    # labels follow the sizes measured, whatever the order given
    names = " | ".join(target["target"] for target in targets)
    assert "from 60 to 120 nodes" in names and "120-node level assignment" in names
    assert "10,000" not in names
    # the exit status is the verdict: non-zero on any MISS
    assert report["met"] == all(target["met"] for target in targets)
    assert status == (0 if report["met"] else 1)


def test_a_missed_target_exits_non_zero(monkeypatch, capsys):
    from wsan_nav.tools.bench import BenchResult, Target
    from wsan_nav.tools.cli import bench as bench_cli

    missed = BenchResult(targets=[Target("t", 2.0, 1.0, "s"), Target("u", 1.0, 1.0, "s")])
    monkeypatch.setattr(bench_cli, "run_bench", lambda *args: missed)
    assert main(["bench", "--repeat", "1"]) == 1
    out = capsys.readouterr().out
    assert (
        "MISS  t: 2 s (at most 1 s)" in out and "MET   u: 1 s" in out and "1 met, 1 missed" in out
    )


def test_floor_does_the_per_frame_work():
    row = floor_row(frames=50, deliveries=500)
    assert row["deliveries"] == 500 and row["us_per_delivery"] > 0
