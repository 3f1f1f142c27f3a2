"""Deployments: geometry, density, lattice, files, connectivity."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import geometric_graph
from wsan_nav.ugv.adc import ParamError
from wsan_nav.ugv.plant.deployment import (
    Deployment,
    DeploymentError,
    lattice_deployment,
    load_deployment,
    random_deployment,
    rc_for_density,
    unit_disk_edges,
)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 120), rc=st.floats(1.0, 200.0), seed=st.integers(0, 1000))
def test_unit_disk_edges_equal_brute_force(n, rc, seed):
    positions = np.random.default_rng(seed).uniform(0, 300, size=(n, 2))
    edges = {tuple(sorted(e)) for e in unit_disk_edges(positions, rc)}
    expected = {tuple(sorted(e)) for e in geometric_graph(positions, rc).edges()}
    assert edges == expected


def test_density_formula_matches_the_paper():
    # the paper: r_c = 35 on the 400-node 800x600 field gives sigma ~ 3.2
    deployment = random_deployment(400, 800, 600, rc=35, seed=1)
    assert deployment.density == pytest.approx(400 * math.pi * 35**2 / (800 * 600))
    assert round(deployment.density, 1) == 3.2
    assert rc_for_density(400, 800, 600, deployment.density) == pytest.approx(35)


def test_seeded_and_reproducible():
    a, b = random_deployment(50, seed=4), random_deployment(50, seed=4)
    assert np.array_equal(a.positions, b.positions) and a.targets == b.targets
    assert not np.array_equal(a.positions, random_deployment(50, seed=5).positions)


def test_resample_gives_a_connected_deployment():
    sparse = [random_deployment(60, density=6, seed=s) for s in range(10)]
    assert any(d.unreachable() for d in sparse), "sparse fields are often disconnected"
    for seed in range(10):
        assert random_deployment(60, density=6, seed=seed, resample=True).unreachable() == []


def test_json_round_trip(tmp_path):
    deployment = random_deployment(30, targets=2, seed=8)
    path = tmp_path / "d.json"
    path.write_text(json.dumps(deployment.to_json()))
    loaded = load_deployment(path)
    assert np.allclose(loaded.positions, deployment.positions)
    assert loaded.targets == deployment.targets and loaded.rc == deployment.rc


@pytest.mark.parametrize(
    "text",
    [
        "",
        "{}",
        "[1,2]",
        '{"rc": 5, "nodes": [{"id": 1, "x": 0, "y": 0}]}',
        '{"rc": -1, "nodes": [{"id": 0, "x": 0, "y": 0, "target": true}]}',
        '{"rc": 5, "nodes": [{"id": 0, "x": "a", "y": 0, "target": true}]}',
    ],
)
def test_bad_files_raise_deployment_error(tmp_path, text):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(DeploymentError):
        load_deployment(path)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"nodes": 0},
        {"nodes": -3},
        {"nodes": 2.5},
        {"rc": 0.0},
        {"rc": 1e-320},
        {"rc": float("nan")},
        {"density": -1.0},
        {"density": float("inf")},
        {"targets": 0},
        {"width": 0.0},
        {"height": float("-inf")},
        {"seed": -1},
        {"seed": 2**32},
        {"seed": True},
    ],
)
def test_bad_parameters_raise_a_param_error_naming_the_parameter(kwargs):
    with pytest.raises(ParamError) as error:
        random_deployment(**kwargs)
    assert error.value.name == next(iter(kwargs))


@pytest.mark.parametrize("seed", (1, 2, 4))
def test_the_lattice_graph_has_every_edge_brute_force_finds(seed):
    # float error makes the lattice's edges a hair longer than r_c: a grid of exactly
    # r_c cells missed some of them (and the run then called wrong levels right)
    deployment = lattice_deployment(seed=seed)
    reference = geometric_graph(deployment.positions, deployment.rc)
    assert set(map(frozenset, deployment.graph.edges())) == set(
        map(frozenset, reference.edges())
    )


def test_a_pair_a_hair_beyond_a_cell_boundary_is_linked():
    rc = 37.22580645161291
    positions = np.array([[558.3629032258064, 0.0], [595.5887096774194, 0.0]])
    deployment = Deployment(positions, rc, (0,), 700, 10)
    assert list(deployment.graph.edges()) == [(0, 1)]
