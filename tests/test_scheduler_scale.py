"""The cooperative scheduler on large fields, against references it does not compute.

With equal delivery delays (``1-1``) Algorithm 1 floods as synchronous BFS: a node at
hop distance d hears only level d - 1 at ms d, takes level d then and broadcasts once,
and every broadcast reaches each neighbour. So the levels, the broadcasts, the
deliveries and the end of the run all follow from the brute-force unit-disk graph.
"""

from __future__ import annotations

import gc

from tests.conftest import geometric_graph, reference_levels
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.runtime import CooperativeScheduler
from wsan_nav.tools.levels import run_levels
from wsan_nav.tools.network import default_node_config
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


def test_a_run_leaves_the_garbage_collector_as_it_found_it():
    deployment = random_deployment(60, 300, 200, density=10, seed=3)
    seen = []
    original = CooperativeScheduler._pop_ready

    def spy(self, limit):
        seen.append(gc.get_freeze_count())
        return original(self, limit)

    CooperativeScheduler._pop_ready = spy
    try:
        assert gc.get_freeze_count() == 0
        result = run_levels(deployment, resolve_bus_config("radio"), "sched", 3)
        assert gc.get_freeze_count() == 0, "nothing left frozen after the run"
        assert seen and min(seen) > 0, "the field was out of the collector's reach"
        gc.freeze()
        again = run_levels(deployment, resolve_bus_config("radio"), "sched", 3)
        assert gc.get_freeze_count() > 0, "someone else's freeze is kept"
    finally:
        CooperativeScheduler._pop_ready = original
        gc.unfreeze()
    assert result.levels == again.levels and result.deliveries == again.deliveries
