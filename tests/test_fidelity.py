"""Fidelity to the paper (issue 14): the adaptive step, B's relay of UGV_OFF, Lemma 1 at
the field's continuous minimum, the next-hop baseline, and Fig. 5's p_i, each checked
against an independent reference (geometry, a grid search, arithmetic by hand)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tests.conftest import ListHal
from tests.test_repairs import _hear
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.dbc import NONE_ID, UGV_ID
from wsan_nav.dbc.protocol import frequency_set, ugv_ids
from wsan_nav.firmware.frames import Codec
from wsan_nav.firmware.node import NodeConfig, NodeFirmware
from wsan_nav.tools.cli import main
from wsan_nav.tools.experiments import fig5
from wsan_nav.tools.mission import Mission, make_mission, run_mission
from wsan_nav.tools.navigate import NavigationParams
from wsan_nav.ugv.controller.controller import ControllerConfig
from wsan_nav.ugv.controller.stepping import MINIMUM, AdaptiveStep, Move, ring_newton
from wsan_nav.ugv.move import ONE_STEP, displacement, toward_listener
from wsan_nav.ugv.plant.deployment import random_deployment
from wsan_nav.ugv.plant.physics import potential_minimum

F1, F2, F3 = frequency_set(UGV_ID)
CODEC = Codec()
RADIO = resolve_bus_config("radio")


def _ring(centre, listeners: int, rho: float, potential) -> list[float]:
    """The potential at the centre listener and at each ring listener."""
    angles = [2 * math.pi * j / listeners for j in range(listeners)]
    points = [centre] + [
        (centre[0] + rho * math.cos(t), centre[1] + rho * math.sin(t)) for t in angles
    ]
    return [potential(np.array(p)) for p in points]


def _sum_of_powers(sources: np.ndarray, m: float):
    return lambda p: float(np.sum(np.linalg.norm(sources - p, axis=1) ** m))


SOURCES = np.array([[0.0, 0.0], [30.0, 4.0], [9.0, 25.0]])


@pytest.mark.parametrize("listeners", [3, 4, 5, 8, 16])
def test_the_ring_fit_finds_the_centroid_of_a_paraboloid(listeners):
    """m = 2: the potential is a paraboloid whose minimum is the sources' centroid (the
    geometric reference); Newton's step from the fit lands on it from anywhere."""
    rho, here = 5.0, (40.0, -12.0)
    step = ring_newton(_ring(here, listeners, rho, _sum_of_powers(SOURCES, 2.0)))
    landed = np.array(here) + rho * np.array(step)
    assert np.allclose(landed, SOURCES.mean(axis=0), atol=1e-9)


def test_the_ring_fit_approaches_the_minimum_for_other_exponents():
    """m = 3 is no paraboloid: Newton's steps, each fitted afresh, converge to the
    minimum that a brute-force grid finds."""
    rho, here, potential = 5.0, np.array([25.0, 20.0]), _sum_of_powers(SOURCES, 3.0)
    for _ in range(12):
        here = here + rho * np.array(ring_newton(_ring(tuple(here), 8, rho, potential)))
    xs, ys = np.meshgrid(np.arange(5, 20, 0.01), np.arange(2, 17, 0.01))
    grid = np.column_stack((xs.ravel(), ys.ravel()))
    values = (np.linalg.norm(grid[:, None] - SOURCES[None], axis=2) ** 3).sum(axis=1)
    assert np.linalg.norm(here - grid[np.argmin(values)]) < 0.02


def test_a_saddle_or_a_ridge_is_not_fitted():
    saddle = lambda p: float(p[0] ** 2 - p[1] ** 2)  # noqa: E731
    assert ring_newton(_ring((1.0, 2.0), 8, 5.0, saddle)) is None
    assert ring_newton([0.0] + [-1.0] * 8) is None  # the centre highest: a peak


@pytest.mark.parametrize("m", [1.0, 1.5, 2.0, 3.0, 4.0])
def test_potential_minimum_matches_a_grid_search(m):
    xs, ys = np.meshgrid(np.arange(-2, 32, 0.02), np.arange(-2, 27, 0.02))
    grid = np.column_stack((xs.ravel(), ys.ravel()))
    values = (np.linalg.norm(grid[:, None] - SOURCES[None], axis=2) ** m).sum(axis=1)
    assert np.linalg.norm(potential_minimum(SOURCES, m) - grid[np.argmin(values)]) < 0.03


def test_the_adaptive_step_stops_at_the_minimum_and_strides_far_from_it():
    config = ControllerConfig(listeners=8, stepping="adaptive", tolerance=0.05, max_step=4.0)
    stepping, potential = AdaptiveStep(config), _sum_of_powers(SOURCES, 2.0)
    centroid = tuple(SOURCES.mean(axis=0))
    assert stepping.decide(_ring(centroid, 8, 5.0, potential), True) == MINIMUM
    far = stepping.decide(_ring((200.0, 150.0), 8, 5.0, potential), True)
    assert isinstance(far, Move) and far.distance == 4 * ONE_STEP  # clamped to max_step
    dx, dy = displacement(far.heading, far.distance, 5.0)
    towards = np.array(centroid) - np.array([200.0, 150.0])
    assert np.dot([dx, dy], towards) / (20.0 * np.linalg.norm(towards)) > 0.9999
    # no bowl to fit (a reading at zero): the paper's step toward the lowest listener
    readings = _ring((200.0, 150.0), 8, 5.0, potential)
    paper = stepping.decide(readings, False)
    lowest = min(range(1, 9), key=lambda j: readings[j]) if readings[0] > min(readings) else 0
    assert paper == Move(toward_listener(lowest, 8), ONE_STEP)


def _sparse(seed: int, listeners: int = 8, **params) -> Mission:
    deployment = random_deployment(400, 800, 600, density=6, seed=seed)
    return make_mission(deployment, seed, NavigationParams(listeners=listeners, **params))


@pytest.mark.parametrize("seed", [55, 74])
def test_the_issues_lemma_1_cases_stop_within_r_c_with_the_adaptive_step(seed):
    """`wsan navigate --density 6 --seed 55` and `--seed 74`: the paper's step stops once
    beyond r_c of a member (a property of the step, not a counter-example: the field's
    own minimum holds Lemma 1 in every phase); the adaptive step stops within r_c, far
    nearer the minimum, in fewer steps. Either way B's relay switches off the member the
    UGV no longer hears: no conflict, nothing left on."""
    fixed = run_mission(_sparse(seed), RADIO)
    adaptive = run_mission(_sparse(seed, stepping="adaptive"), RADIO)
    assert fixed.lemma1_violations == 1 and adaptive.lemma1_violations == 0
    for result in (fixed, adaptive):
        assert result.reached and result.phases_not_fully_on == 0
        assert result.lemma1_field_violations == 0
        assert result.lemma1_field_checked == result.lemma1_checked
        assert result.frequency_conflicts == 0 and result.actuators_on_at_end == 0
    far = max(m["stop_to_minimum"] for m in fixed.minima)
    near = max(m["stop_to_minimum"] for m in adaptive.minima)
    assert near < 0.5 < far and adaptive.steps < fixed.steps / 2


def test_four_listeners_no_longer_end_stuck_with_a_stale_actuator():
    """`--density 6 --seed 7 --listeners 4` ended `stuck`, an actuator on."""
    result = run_mission(_sparse(7, listeners=4, stepping="adaptive"), RADIO)
    assert result.reached and result.lemma1_violations == 0
    assert result.frequency_conflicts == 0 and result.actuators_on_at_end == 0


def _b_serving(beacon: int = 0, hardened: bool = False) -> tuple[NodeFirmware, ListHal]:
    """Node 5 (level 3) as B of phase 4 with lower neighbour 1 and neighbour 9."""
    hal = ListHal()
    node = NodeFirmware(5, False, hal, CODEC, NodeConfig(hardened=hardened))
    node.setup()
    _hear(node, hal, ("LEVEL", 1, {"Level": 2}))
    _hear(node, hal, ("UGV_NB_ON", UGV_ID, {"Dest": 5, "Phase": 4, "Beacon": beacon}))
    replies = [("NB_REPLY", n, {"Dest": 5, "Phase": 4, "Level": lv}) for n, lv in ((1, 2), (9, 3))]
    _hear(node, hal, *replies, until_ms=hal.now + node.config.query_window_ms)
    hal.sent.clear()
    return node, hal


OFF = ("UGV_OFF", UGV_ID, {"Phase": 4, "NodeA": 9, "NodeB": 5, "NodeC": 1, "Reason": 0})


def test_b_relays_the_ugv_off_once_to_the_nodes_it_switched_on():
    node, hal = _b_serving()
    _hear(node, hal, OFF, OFF)  # the UGV's off, and a copy of it
    sent = [CODEC.decode(frame) for frame in hal.sent]
    assert [(d.name, d.signals) for d in sent] == [("NB_OFF", {"Phase": 4})]
    assert node.actuating is None


def _relays(hal: ListHal) -> list[tuple[str, dict]]:
    sent = [CODEC.decode(frame) for frame in hal.sent]
    hal.sent.clear()
    return [(d.name, d.signals) for d in sent]


@pytest.mark.parametrize("hardened", [False, True])
def test_b_that_lost_the_ugv_off_and_the_next_request_relays_at_the_next_nb_on(hardened):
    """`wsan navigate --nodes 400 --area 800x600 --density 10 --seed 3 --resample
    --hardened --loss 0.1`: B lost both copies of UGV_OFF and the next UGV_REQUEST, and
    stayed on for ten phases. The UGV_NB_ON of the next phase, to another node, ends it."""
    node, hal = _b_serving(hardened=hardened)
    nb_on = {"Dest": 77, "Phase": 5, "Beacon": 0}
    _hear(node, hal, ("UGV_NB_ON", UGV_ID, {**nb_on, "Phase": 4}))  # a copy: this phase
    assert node.actuating == F2 and _relays(hal) == []
    _hear(node, hal, ("UGV_NB_ON", UGV_ID, nb_on), ("UGV_NB_ON", UGV_ID, nb_on))
    assert node.actuating is None
    repeats = node.config.repeats if hardened else 1
    assert _relays(hal) == [("NB_OFF", {"Phase": 4})] * repeats  # for one phase, once


def test_b_switched_off_by_the_next_request_relays_at_its_ugv_off_or_the_next_nb_on():
    """The next request may overtake the UGV_OFF it follows (random delivery delays): B
    goes off at once and relays when the UGV_OFF arrives; if that was lost, at the next
    phase's UGV_NB_ON."""
    for late in (OFF, ("UGV_NB_ON", UGV_ID, {"Dest": 77, "Phase": 5, "Beacon": 0})):
        node, hal = _b_serving()
        _hear(node, hal, ("UGV_REQUEST", UGV_ID, {"Phase": 5}))
        assert node.actuating is None and [name for name, _ in _relays(hal)] == ["LEVEL_REPLY"]
        _hear(node, hal, late)
        assert _relays(hal) == [("NB_OFF", {"Phase": 4})]


def test_b_the_ugv_no_longer_reaches_goes_off_at_a_later_b_s_nb_actuate():
    """B lost everything the UGV sent while in range, and the UGV moved on: a later
    phase's B, a neighbour, switching its own A on at the UGV's frequency ends it."""
    node, hal = _b_serving()
    _hear(node, hal, ("NB_ACTUATE", 40, {"Dest": 41, "Frequency": F1, "Phase": 3}))
    assert node.actuating == F2  # an earlier phase's: a late copy
    _hear(node, hal, ("NB_ACTUATE", 40, {"Dest": 41, "Frequency": F1, "Phase": 6}))
    assert node.actuating is None and _relays(hal) == [("NB_OFF", {"Phase": 4})]


def test_a_late_frame_of_an_earlier_phase_switches_nothing_off():
    """A copy of phase 3's UGV_REQUEST or UGV_NB_ON delivered late (a `late` fault) while
    phase 4's triplet actuates: the phase number runs backwards, it is not a new phase."""
    node, hal = _b_serving()
    stale = ("UGV_NB_ON", UGV_ID, {"Dest": 77, "Phase": 3, "Beacon": 0})
    _hear(node, hal, ("UGV_REQUEST", UGV_ID, {"Phase": 3}), stale)
    assert node.actuating == F2


def test_another_ugvs_later_phase_leaves_this_ugvs_triplet_on():
    """Phases are numbered per UGV: UGV2's phase 9 says nothing about UGV1's phase 4."""
    ugv2 = ugv_ids()[1]
    hal = ListHal()
    node = NodeFirmware(5, False, hal, CODEC, NodeConfig(ugvs=2))
    node.setup()
    _hear(node, hal, ("NB_ACTUATE", 1, {"Dest": 5, "Frequency": F1, "Phase": 4}))
    _hear(node, hal, ("UGV_NB_ON", ugv2, {"Dest": 77, "Phase": 9, "Beacon": 0}))
    off = {"Phase": 9, "NodeA": 70, "NodeB": 77, "NodeC": 71, "Reason": 0}
    _hear(node, hal, ("UGV_OFF", ugv2, off))
    assert node.actuating == F1
    _hear(node, hal, ("UGV_NB_ON", UGV_ID, {"Dest": 77, "Phase": 5, "Beacon": 0}))
    assert node.actuating is None


def test_a_member_switches_off_on_its_b_s_relay_only():
    hal = ListHal()
    member = NodeFirmware(9, False, hal, CODEC, NodeConfig())
    member.setup()
    _hear(member, hal, ("NB_ACTUATE", 5, {"Dest": 9, "Frequency": F1, "Phase": 4}))
    assert member.actuating == F1
    _hear(member, hal, ("NB_OFF", 6, {"Phase": 4}))  # another node's relay
    _hear(member, hal, ("NB_OFF", 5, {"Phase": 3}))  # B's relay of another phase
    assert member.actuating == F1
    _hear(member, hal, ("NB_OFF", 5, {"Phase": 4}))
    assert member.actuating is None and hal.sent == []


def test_a_hop_phase_recruits_the_next_hop_only():
    hal = ListHal()
    node = NodeFirmware(5, False, hal, CODEC, NodeConfig())
    node.setup()
    _hear(node, hal, ("LEVEL", 1, {"Level": 2}))
    _hear(node, hal, ("UGV_NB_ON", UGV_ID, {"Dest": 5, "Phase": 4, "Beacon": 2}))
    replies = [("NB_REPLY", n, {"Dest": 5, "Phase": 4, "Level": lv}) for n, lv in ((1, 2), (9, 3))]
    hal.sent.clear()
    _hear(node, hal, *replies, until_ms=hal.now + node.config.query_window_ms)
    sent = [(d.name, d.signals) for d in (CODEC.decode(frame) for frame in hal.sent)]
    assert sent == [
        ("NB_ACTUATE", {"Dest": 1, "Frequency": F3, "Phase": 4}),
        ("NB_IDS", {"Dest": UGV_ID, "Phase": 4, "NodeA": NONE_ID, "NodeC": 1}),
    ]
    assert node.actuating is None


def test_the_hop_baseline_follows_the_next_hops_to_the_target():
    result = run_mission(_sparse(3, beacon="hop"), RADIO)
    assert result.reached
    assert all(t["A"] is None and t["C"] is not None for t in result.triplets)
    assert result.frequency_conflicts == 0 and result.actuators_on_at_end == 0
    assert result.phases_not_fully_on == 0


def _rows(distances: dict[tuple[int, float], float], reached=lambda seed, d: True) -> list[dict]:
    rows = []
    for (seed, density), distance in distances.items():
        rows.append(
            {
                "beacon": "triplet",
                "stepping": "fixed",
                "listeners": "8",
                "density": str(density),
                "seed": str(seed),
                "reached": str(reached(seed, density)),
                "R": "1.1",
                "distance_to_target": str(distance),
                "end_to_target": "1.0",
                "steps": "10",
                **dict.fromkeys(fig5.FIELDS[fig5.FIELDS.index("lemma1_checked") : -3], "0"),
            }
        )
    return rows


def test_p_i_is_a_ratio_of_total_distances_over_complete_seeds():
    """By hand: seeds 0 and 1 reach at both densities, seed 2 only at one (left out)."""
    distances = {(0, 6.0): 300, (0, 12.0): 100, (1, 6.0): 500, (1, 12.0): 100, (2, 6.0): 999}
    distances[(2, 12.0)] = 1
    rows = _rows(distances, reached=lambda seed, d: not (seed == 2 and d == 12.0))
    summary = {row["density"]: row for row in fig5.summarize(rows)}
    assert summary[6.0]["p_i"] == pytest.approx(800 / 1000)
    assert summary[12.0]["p_i"] == pytest.approx(200 / 1000)
    assert summary[6.0]["p_i_seeds"] == 2
    assert summary[6.0]["p_i_low"] <= 0.8 <= summary[6.0]["p_i_high"]
    assert summary[12.0]["reached"] == pytest.approx(2 / 3)
    # the mean of per-seed shares, which the paper does not use, would be (0.75+0.833)/2
    assert summary[6.0]["p_i"] != pytest.approx((0.75 + 5 / 6) / 2)


def test_wilson_interval_against_known_values():
    assert fig5.wilson(0, 10) == pytest.approx((0.0, 0.0, 0.2775), abs=1e-4)
    assert fig5.wilson(10, 10) == pytest.approx((1.0, 0.7225, 1.0), abs=1e-4)
    assert fig5.wilson(5, 10) == pytest.approx((0.5, 0.2366, 0.7634), abs=1e-4)


def test_fig5_plans_every_stepping_and_baseline():
    trials = fig5.plan([6, 12], 2, [4, 8], ["hop"], 0, ["fixed", "adaptive"])
    series = {(t.beacon, t.stepping, t.listeners) for t in trials}
    assert series == {
        ("triplet", "fixed", 4),
        ("triplet", "fixed", 8),
        ("triplet", "adaptive", 4),
        ("triplet", "adaptive", 8),
        ("hop", "fixed", 8),
    }
    assert len({t.key for t in trials}) == len(trials) == 20
    with pytest.raises(ValueError, match="stepping"):
        fig5.plan([6], 1, [8], [], 0, ["fast"])
    with pytest.raises(ValueError, match="baselines"):
        fig5.plan([6], 1, [8], ["triplet"], 0)


def test_a_fig5_row_records_conflicts_and_the_distance_to_the_target():
    row = fig5.run(fig5.Trial(12.0, 1, 8, "triplet", 12.0, "adaptive"))
    assert row["frequency_conflicts"] == 0 and row["actuators_on_at_end"] == 0
    assert row["distance_to_target"] == pytest.approx(row["distance"] + row["end_to_target"])
    assert 0 < row["end_to_target"] <= math.sqrt(12 * 800 * 600 / (400 * math.pi))


@pytest.mark.parametrize(
    "argv, option",
    [
        (["--stepping", "fast"], "--stepping"),
        (["--beacon", "pair"], "--beacon"),
        (["--tolerance", "0"], "--tolerance"),
        (["--tolerance", "nan"], "--tolerance"),
    ],
)
def test_bad_stepping_options_are_one_line_errors(argv, option, capsys):
    try:
        status = main(["navigate", "--nodes", "60", *argv])
    except SystemExit as exit:  # argparse's own errors
        status = exit.code
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and option in err[-1] and "Traceback" not in "\n".join(err)


def test_the_scenario_reports_both_lemma_1_checks(tmp_path):
    out = tmp_path / "s.json"
    assert main(["navigate", "--stepping", "adaptive", "--scenario-out", str(out)]) == 0
    minima = json.loads(out.read_text())["navigation"]["minima"]
    assert minima and all(m["fully_on"] and m["field_lemma1"] for m in minima)
    assert all(m["stop_to_minimum"] < 0.5 for m in minima)
