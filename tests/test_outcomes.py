"""Verdicts about faults: a fault planned for after the run's own time limit is applied
(the run waits for it), and one planned after the mission ended is reported, never
silently skipped under a "reached"."""

from __future__ import annotations

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.tools.cli import main
from wsan_nav.tools.faults import parse_fault
from wsan_nav.tools.levels import run_levels
from wsan_nav.ugv.plant.deployment import random_deployment

FIELD = ["--nodes", "100", "--area", "400x300", "--seed", "3", "--resample"]


def test_a_fault_after_the_levels_time_limit_is_applied_and_checked():
    deployment = random_deployment(100, 400, 300, density=10, seed=1)
    # 79 s is past the 78 s this field's Algorithm 1 would otherwise allow itself
    result = run_levels(
        deployment, resolve_bus_config(), "sched", 1, node_faults=[parse_fault("crash:17@79000ms")]
    )
    assert result.faults["applied"] == [
        {"kind": "crash", "node": 17, "at_ms": 79000, "at_step": 0}
    ]
    assert result.faults["pending"] == [] and result.finished
    assert result.levels_match_bfs == (result.mismatches == 0)


def test_a_fault_planned_after_the_mission_fails_the_run_and_says_why(capsys):
    assert main(["navigate", *FIELD]) == 0
    capsys.readouterr()
    assert main(["navigate", *FIELD, "--fail", "crash:B@step5000", "--json"]) == 1
    captured = capsys.readouterr()
    assert '"reached": true' in captured.out and '"never_applied": ["crash:B@step5000"]' in (
        captured.out
    )
    assert "planned faults never applied: crash:B@step5000 (the mission ended first" in (
        captured.err
    )
