"""Algorithm 1 end to end, against networkx shortest paths on a brute-force graph.

On ``radio``: the same frames as stock ``virtual`` by design (tests/test_radio.py
compares the two), in a fraction of the time at 400 nodes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import geometric_graph, reference_levels
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.tools.levels import run_levels
from wsan_nav.ugv.plant.deployment import lattice_deployment, random_deployment


def _check_against_reference(deployment, result):
    reference = reference_levels(deployment.positions, deployment.rc, deployment.targets)
    expected = [reference.get(node) for node in range(deployment.n)]
    assert result.finished, result.end_reason
    assert result.levels == expected
    assert result.levels_match_bfs
    n, k = deployment.n, len(deployment.targets)
    for node, broadcasts in enumerate(result.node_broadcasts):
        if expected[node] is None:
            assert broadcasts == 0
        else:
            assert 1 <= broadcasts <= max(1, n - k), "the paper's per-node bound n - k"
    assert result.broadcasts <= k + (n - k) ** 2


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    nodes=st.integers(2, 70),
    density=st.floats(3.0, 25.0),
    targets=st.integers(1, 3),
    seed=st.integers(0, 2**31),
)
def test_sched_levels_equal_shortest_paths(nodes, density, targets, seed):
    targets = min(targets, nodes)
    deployment = random_deployment(nodes, 300, 200, density=density, targets=targets, seed=seed)
    result = run_levels(deployment, resolve_bus_config("radio"), "sched", seed)
    _check_against_reference(deployment, result)


@pytest.mark.parametrize("seed, targets", [(3, 1), (4, 2), (5, 3)])
def test_threaded_levels_equal_shortest_paths(seed, targets):
    deployment = random_deployment(40, 300, 200, density=8, targets=targets, seed=seed)
    result = run_levels(deployment, resolve_bus_config("radio"), "threads", seed)
    _check_against_reference(deployment, result)


def test_lattice_levels_and_shape():
    deployment = lattice_deployment(120, 400, 300, seed=2)
    graph = geometric_graph(deployment.positions, deployment.rc)
    degrees = sorted(d for _, d in graph.degree())
    assert degrees[-1] == 6, "interior lattice nodes have six neighbours"
    result = run_levels(deployment, resolve_bus_config("radio"), "sched", 2)
    _check_against_reference(deployment, result)


def test_default_sized_field_at_paper_scale():
    deployment = random_deployment(400, 800, 600, density=10, seed=11)
    result = run_levels(deployment, resolve_bus_config("radio"), "sched", 11)
    _check_against_reference(deployment, result)
    assert result.max_level >= 10


def test_same_seed_same_run_and_asynchrony_is_real():
    deployment = random_deployment(80, 300, 200, density=12, seed=9)
    runs = [run_levels(deployment, resolve_bus_config("radio"), "sched", s) for s in (1, 1, 2)]
    first, again, other = runs
    assert first.node_broadcasts == again.node_broadcasts
    assert (first.frames, first.deliveries, first.clock_ms) == (
        again.frames,
        again.deliveries,
        again.clock_ms,
    )
    assert first.levels == other.levels
    reachable = sum(level is not None for level in first.levels)
    # delivery delays make some nodes hear a long path first: redundant broadcasts
    assert first.broadcasts > reachable
    assert first.node_broadcasts != other.node_broadcasts


def test_disconnected_deployment_is_reported():
    positions = np.array([[0, 0], [10, 0], [20, 0], [200, 0], [210, 0]], dtype=float)
    from wsan_nav.ugv.plant.deployment import Deployment

    deployment = Deployment(positions, 15.0, (0,), 300, 100)
    result = run_levels(deployment, resolve_bus_config("radio"), "sched", 1)
    assert result.levels == [0, 1, 2, None, None]
    assert result.unreachable == 2 and result.levels_match_bfs
    assert result.node_broadcasts[3:] == [0, 0]
