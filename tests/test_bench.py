"""``wsan bench`` runs and reports every target (figures only; no timing is asserted)."""

from __future__ import annotations

import json

from wsan_nav.tools.bench import floor_row
from wsan_nav.tools.cli import main


def test_bench_prints_rows_and_targets(capsys):
    assert (
        main(["bench", "--sizes", "60,120", "--repeat", "1", "--navigate-nodes", "0", "--json"])
        == 0
    )
    report = json.loads(capsys.readouterr().out)
    benches = [row["bench"] for row in report["rows"]]
    assert benches.count("alg1-400") == 2 and "navigate-400" in benches and "floor" in benches
    assert [row["nodes"] for row in report["rows"] if row["bench"] == "alg1-scaling"] == [60, 120]
    assert all(row["ok"] for row in report["rows"])
    assert len(report["targets"]) == 5 and all("met" in t and t["value"] for t in report["targets"])


def test_floor_does_the_per_frame_work():
    row = floor_row(frames=50, deliveries=500)
    assert row["deliveries"] == 500 and row["us_per_delivery"] > 0
