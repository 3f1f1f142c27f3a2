"""Algorithm 2 end to end; Lemma 1 and R checked from geometry in the test.

On ``radio``: the same frames as stock ``virtual`` by design (tests/test_radio.py
compares the two), quicker over the many navigations here."""

from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.tools.navigate import NavigationParams, run_navigation
from wsan_nav.ugv.plant.deployment import Deployment, lattice_deployment, random_deployment


def _navigate(deployment, seed=1, runtime="sched", **params):
    return run_navigation(
        deployment, resolve_bus_config("radio"), runtime, seed, NavigationParams(**params)
    )


def _check_geometry(deployment, result):
    """Lemma 1 at every local minimum, R >= 1, and d recomputed from the true path."""
    positions, rc = deployment.positions, deployment.rc
    path = np.array(result.path)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert result.distance == pytest.approx(steps.sum())
    if len(steps):
        assert np.allclose(steps, result.params["step"])
    waypoints = [path[0]]
    for triplet, minimum in zip(result.triplets, result.minima, strict=True):
        point = path[minimum["step"]]
        waypoints.append(point)
        for role in ("A", "B", "C"):
            node = triplet[role]
            if node is not None:
                assert math.dist(point, positions[node]) <= rc + 1e-9, (role, triplet)
        # B's partners are its neighbours, C below it
        for role in ("A", "C"):
            if triplet[role] is not None:
                assert math.dist(positions[triplet["B"]], positions[triplet[role]]) <= rc + 1e-9
        assert result.levels.levels[triplet["C"]] < result.levels.levels[triplet["B"]]
    shortest = sum(math.dist(p, q) for p, q in zip(waypoints, waypoints[1:], strict=False))
    assert result.shortest == pytest.approx(shortest)
    assert result.R is None or result.R >= 1 - 1e-12
    assert result.lemma1_violations == 0
    assert result.frequency_conflicts == 0 and result.actuators_on_at_end == 0


@pytest.mark.parametrize("density", [6, 10, 20])
@pytest.mark.parametrize("seed", range(5))
def test_reaches_the_target_on_random_connected_fields(density, seed):
    deployment = random_deployment(100, 400, 300, density=density, seed=seed, resample=True)
    result = _navigate(deployment, seed)
    assert result.reached, result.outcome
    assert result.target in deployment.targets
    assert math.dist(result.end, deployment.positions[result.target]) <= deployment.rc
    assert result.phases >= 1 and result.steps >= 1
    _check_geometry(deployment, result)


def test_reaches_the_target_on_the_lattice():
    deployment = lattice_deployment(150, 400, 300, seed=3)
    result = _navigate(deployment, 3)
    assert result.reached
    _check_geometry(deployment, result)


def test_more_listeners_give_a_lower_mean_r():
    ratios = {4: [], 16: []}
    for seed in range(6):
        deployment = random_deployment(80, 400, 300, density=10, seed=seed, resample=True)
        for listeners in ratios:
            result = _navigate(deployment, seed, listeners=listeners)
            assert result.reached
            ratios[listeners].append(result.R)
    assert statistics.mean(ratios[16]) < statistics.mean(ratios[4])


def test_same_seed_same_run():
    deployment = random_deployment(80, 400, 300, density=10, seed=7, resample=True)
    first, again = _navigate(deployment, 7), _navigate(deployment, 7)
    assert first.path == again.path and first.triplets == again.triplets
    assert first.frames_by_type == again.frames_by_type
    noisy = [_navigate(deployment, 7, adc=_noisy()) for _ in range(2)]
    assert noisy[0].path == noisy[1].path


def _noisy():
    from wsan_nav.ugv.adc import AdcSpec

    return AdcSpec(noise_lsb=4.0)


def test_threaded_runtime_reaches_the_target():
    deployment = random_deployment(40, 300, 200, density=10, seed=2, resample=True)
    result = _navigate(deployment, 2, runtime="threads", rho=10.0)
    assert result.reached, result.outcome
    _check_geometry(deployment, result)


def test_unreachable_start_is_reported_not_a_hang():
    positions = np.array([[0, 0], [20, 0], [40, 0], [300, 0], [320, 0], [340, 0]], dtype=float)
    deployment = Deployment(positions, 25.0, (0,), 400, 100)
    cut_off = _navigate(deployment, start=(330.0, 5.0))
    assert not cut_off.reached and cut_off.outcome == "unreachable"
    nowhere = _navigate(deployment, start=(170.0, 80.0))
    assert not nowhere.reached and nowhere.outcome == "no_nodes_in_range"


def test_nodes_in_range_that_never_answer_are_not_reported_as_absent():
    from wsan_nav.bus.faults import ChannelFaults

    deployment = random_deployment(40, 300, 200, density=10, seed=2, resample=True)
    lost = run_navigation(
        deployment, resolve_bus_config(), "sched", 2, faults=ChannelFaults(loss=1.0)
    )
    # every delivery is lost: nodes are within r_c of the UGV, but no reply arrives
    start = np.array(lost.start)
    in_range = np.linalg.norm(deployment.positions - start, axis=1) <= deployment.rc
    assert in_range.any() and lost.outcome == "no_reply" and not lost.reached


def test_b_with_a_single_neighbour_at_the_start():
    # a path 0-1-2-3-4: node 4 has one neighbour; the UGV starts next to it alone
    positions = np.array([[0, 0], [20, 0], [40, 0], [60, 0], [80, 0]], dtype=float)
    deployment = Deployment(positions, 25.0, (0,), 100, 40)
    result = _navigate(deployment, start=(95.0, 0.0), rho=2.0)
    assert result.triplets[0]["B"] == 4
    assert result.triplets[0]["A"] is None and result.triplets[0]["C"] == 3
    assert result.reached
    _check_geometry(deployment, result)


def test_single_beacon_baseline_uses_b_alone():
    deployment = random_deployment(100, 400, 300, density=14, seed=3, resample=True)
    result = _navigate(deployment, 3, beacon="single")
    assert result.params["beacon"] == "single"
    assert all(t["A"] is None and t["C"] is None for t in result.triplets)
    assert "NB_ACTUATE" not in result.frames_by_type and "NB_QUERY" not in result.frames_by_type
    assert result.outcome in ("reached", "stuck")
    assert result.frequency_conflicts == 0 and result.actuators_on_at_end == 0
