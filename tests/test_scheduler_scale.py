"""The cooperative scheduler on large fields, against references it does not compute.

With equal delivery delays (``1-1``) Algorithm 1 floods as synchronous BFS: a node at
hop distance d hears only level d - 1 at ms d, takes level d then and broadcasts once,
and every broadcast reaches each neighbour. So the levels, the broadcasts, the
deliveries and the end of the run all follow from the brute-force unit-disk graph.
"""

from __future__ import annotations

import gc

import pytest

from tests.conftest import geometric_graph, reference_levels
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.bus.runtime import CooperativeScheduler, ThreadedRuntime, collector_paused
from wsan_nav.bus.wire import Bitrates
from wsan_nav.tools.faults import parse_fault
from wsan_nav.tools.levels import run_levels
from wsan_nav.tools.mission import Mission, run_mission
from wsan_nav.tools.navigate import NavigationParams
from wsan_nav.tools.network import default_node_config
from wsan_nav.tools.security import parse_attack
from wsan_nav.ugv.plant.deployment import random_deployment


def test_equal_delays_flood_a_large_field_as_synchronous_bfs():
    deployment = random_deployment(1_200, 1_400, 1_050, density=10, targets=2, seed=21)
    result = run_levels(deployment, resolve_bus_config("radio"), "sched", 21, delays=(1, 1))
    reference = reference_levels(deployment.positions, deployment.rc, deployment.targets)
    graph = geometric_graph(deployment.positions, deployment.rc)
    reached = sorted(reference)
    assert result.finished and result.end_reason == "quiescent"
    assert result.levels == [reference.get(node) for node in range(deployment.n)]
    assert result.node_broadcasts == [int(node in reference) for node in range(deployment.n)]
    assert result.deliveries == sum(graph.degree(node) for node in reached)
    settle = default_node_config(deployment, "sched", 21).settle_ms
    assert result.clock_ms == max(reference.values()) + settle


@pytest.fixture
def cycles_per_run(monkeypatch):
    """Wrap the scheduler's ``run``: the collector's state during it, and the reference
    cycles left unreachable by it (found by a collection just before and just after)."""
    seen: dict[str, list] = {"during": [], "cycles": []}
    run, pop_ready = CooperativeScheduler.run, CooperativeScheduler._pop_ready

    def spied_run(self, until, time_limit_ms):
        gc.collect()
        try:
            return run(self, until, time_limit_ms)
        finally:
            seen["cycles"].append(gc.collect())

    def spied_pop_ready(self, time_limit_ms):
        seen["during"].append(gc.isenabled())
        return pop_ready(self, time_limit_ms)

    monkeypatch.setattr(CooperativeScheduler, "run", spied_run)
    monkeypatch.setattr(CooperativeScheduler, "_pop_ready", spied_pop_ready)
    return seen


def test_a_run_makes_no_reference_cycles_in_any_mode(cycles_per_run, tmp_path):
    """The collector is off during a run: that loses nothing only while runs make no
    cycles, in every mode (faults, hardening, SecOC, attacks, traces, bit timing, UGVs)."""
    deployment = random_deployment(150, 500, 375, density=10, seed=4, resample=True)
    small = random_deployment(60, 300, 220, density=10, seed=4, resample=True)
    radio = resolve_bus_config("radio")
    run_levels(deployment, radio, "sched", 4, trace_path=tmp_path / "levels.log")
    run_levels(deployment, radio, "sched", 4, bitrates=Bitrates.parse("500k"))
    run_levels(
        small,
        radio,
        "sched",
        4,
        faults=ChannelFaults(loss=0.05, jitter_ms=3, duplicate=0.05, reorder=0.05),
        node_faults=[parse_fault("crash:17@300ms"), parse_fault("reboot:30@500ms")],
        hardened=True,
        auth=True,
        attacks=[parse_attack("replay:5"), parse_attack("babble:9")],
    )
    mission = Mission(
        deployment,
        5,
        NavigationParams(ugvs=2),
        auth=True,
        faults=(parse_fault("crash:B@step3"),),
        attacks=(parse_attack("forge-off:40"),),
    )
    run_mission(mission, radio)
    assert len(cycles_per_run["cycles"]) >= 5
    assert cycles_per_run["cycles"] == [0] * len(cycles_per_run["cycles"])
    assert cycles_per_run["during"] and not any(cycles_per_run["during"])
    assert gc.isenabled(), "the collector is on again after a run"


def test_a_run_leaves_a_disabled_collector_disabled():
    deployment = random_deployment(60, 300, 200, density=10, seed=3)
    gc.disable()
    try:
        result = run_levels(deployment, resolve_bus_config("radio"), "sched", 3)
        assert not gc.isenabled()
    finally:
        gc.enable()
    assert result.levels_match_bfs


def test_overlapping_runs_keep_the_collector_off_until_the_last_ends():
    """Two runs in one process (a Dask worker's two threads): the first to end must not
    switch the collector on under the other, and a threaded run holds it off too (with
    it on, Dask's profiler could hang a threaded run's thread starts under Python 3.11)."""
    small = random_deployment(40, 250, 180, density=10, seed=2, resample=True)
    radio = resolve_bus_config("radio")
    seen = []
    with collector_paused():  # the other run, still going
        run_levels(small, radio, "sched", 2)
        seen.append(gc.isenabled())
        run_levels(small, radio, "threads", 2)
        seen.append(gc.isenabled())
    assert seen == [False, False] and gc.isenabled()


def test_a_threaded_run_keeps_the_collector_off_while_it_runs(monkeypatch):
    during = []
    run = ThreadedRuntime._run

    def spied_run(self, until, time_limit_ms):
        during.append(gc.isenabled())
        return run(self, until, time_limit_ms)

    monkeypatch.setattr(ThreadedRuntime, "_run", spied_run)
    small = random_deployment(40, 250, 180, density=10, seed=2, resample=True)
    assert run_levels(small, resolve_bus_config("radio"), "threads", 2).levels_match_bfs
    assert during and not any(during) and gc.isenabled()
