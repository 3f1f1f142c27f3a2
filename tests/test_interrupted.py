"""A run interrupted while it records leaves its previous trace (or none) at the path,
and a partial file that every reader calls incomplete; a finished run is complete."""

from __future__ import annotations

import pytest

from wsan_nav.bus import runtime as runtime_module
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.trace import partial_trace_path
from wsan_nav.tools.navigate import run_navigation
from wsan_nav.tools.trace.records import load
from wsan_nav.ugv.plant.deployment import random_deployment


def _deployment():
    return random_deployment(60, 300, 200, density=10, seed=2, resample=True)


def test_an_interrupted_run_keeps_the_previous_trace_and_leaves_a_partial(tmp_path, monkeypatch):
    trace = tmp_path / "run.log"
    trace.write_text("the previous run's trace\n")
    calls = []
    real_run = runtime_module.CooperativeScheduler.run

    def interrupted(self, until, time_limit_ms):
        calls.append(1)
        if len(calls) == 2:  # Algorithm 1 done, the UGV under way: Ctrl-C
            raise KeyboardInterrupt
        return real_run(self, until, time_limit_ms)

    monkeypatch.setattr(runtime_module.CooperativeScheduler, "run", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_navigation(_deployment(), resolve_bus_config(), "sched", 2, trace_path=trace)
    assert trace.read_text() == "the previous run's trace\n"
    partial = partial_trace_path(trace)
    records, problems = load(partial)
    assert records and any(p.message.startswith("incomplete trace") for p in problems)


def test_a_finished_run_leaves_a_complete_trace_and_no_partial(tmp_path):
    trace = tmp_path / "run.log"
    result = run_navigation(_deployment(), resolve_bus_config(), "sched", 2, trace_path=trace)
    records, problems = load(trace)
    assert result.reached and problems == [] and len(records) == result.frames
    assert not partial_trace_path(trace).exists()
