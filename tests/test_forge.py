"""Forged Algorithm 2 commands: each one disrupts the paper's protocol, and the SecOC
layer (``--auth``) stops every one. A trace of every attacked run verifies."""

from __future__ import annotations

import json

import pytest

from tests.test_verify import failures
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.dbc import TYPE_MASK
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.experiments.faults import first_b
from wsan_nav.tools.navigate import run_navigation
from wsan_nav.tools.scenario import navigation_scenario
from wsan_nav.tools.security import parse_attack
from wsan_nav.ugv.plant.deployment import random_deployment

SEEDS = (0, 2)
FORGERIES = ("forge-actuate", "forge-off", "forge-nb-on", "forge-ids", "forge-reflood")

UGV_OFF_ID = Codec().frame_id("UGV_OFF", 0)


def _field(seed: int):
    return random_deployment(100, 400, 300, density=10, seed=seed, resample=True)


def _run(seed: int, kind: str | None = None, **mode):
    deployment = _field(seed)
    attacks = [] if kind is None else [parse_attack(f"{kind}:{first_b(deployment)}")]
    return run_navigation(deployment, resolve_bus_config(), "sched", seed, attacks=attacks, **mode)


@pytest.fixture(scope="module")
def clean():
    return {
        (seed, hardened): _run(seed, hardened=hardened)
        for seed in SEEDS
        for hardened in (False, True)
    }


def _undisturbed(result) -> bool:
    """What an honest run of this field shows: the target, and no actuator that the
    protocol did not switch on."""
    return (
        result.reached
        and not result.hijacked
        and result.frequency_conflicts == 0
        and result.actuators_on_at_end == 0
    )


def test_an_honest_run_has_no_stray_actuator(clean):
    assert all(_undisturbed(result) for result in clean.values())


@pytest.mark.parametrize("seed", SEEDS)
def test_a_forged_actuate_switches_the_victims_actuator_on(seed):
    paper = _run(seed, "forge-actuate")
    assert paper.frequency_conflicts > 0 and paper.actuators_on_at_end >= 1
    assert _undisturbed(_run(seed, "forge-actuate", auth=True))


@pytest.mark.parametrize("seed", SEEDS)
def test_a_forged_off_ends_phases_early(seed, clean):
    paper = _run(seed, "forge-off")
    assert not paper.reached or paper.phases > clean[(seed, False)].phases
    assert _undisturbed(_run(seed, "forge-off", auth=True))


@pytest.mark.parametrize("seed", SEEDS)
def test_a_forged_nb_on_makes_the_victim_act_as_b(seed, clean):
    """The victim acts as B for phases the UGV never began, and their numbers, later than
    the real phase's, tell the real triplet its phase has passed: it goes off under the
    UGV, which ends the mission without a signal."""
    paper = _run(seed, "forge-nb-on")
    assert not paper.reached and paper.outcome == "no_signal"
    assert paper.steps < clean[(seed, False)].steps
    assert _undisturbed(_run(seed, "forge-nb-on", auth=True))


@pytest.mark.parametrize("seed", SEEDS)
def test_forged_ids_jam_the_mission(seed):
    assert _run(seed, "forge-ids").outcome == "jammed"  # B "has no C"
    assert _undisturbed(_run(seed, "forge-ids", auth=True))


@pytest.mark.parametrize("seed", SEEDS)
def test_forged_refloods_cost_the_hardened_field_frames(seed, clean):
    """The paper's nodes know no re-flood; the hardened ones pay for every forged one
    (each node forwards it and re-advertises its level)."""

    def refloods(result) -> int:
        return result.frames_by_type.get("REFLOOD", 0) + result.frames_by_type.get(
            "REFLOOD_AUTH", 0
        )

    honest = clean[(seed, True)]
    attacked = _run(seed, "forge-reflood", hardened=True)
    assert attacked.frames > 1.1 * honest.frames and refloods(attacked) > 100
    secure = _run(seed, "forge-reflood", hardened=True, auth=True)
    assert _undisturbed(secure) and refloods(secure) == refloods(honest)


@pytest.mark.parametrize("auth", (False, True))
@pytest.mark.parametrize("kind", FORGERIES)
def test_the_trace_of_a_forged_run_verifies(tmp_path, kind, auth):
    deployment = _field(1)
    attack = parse_attack(f"{kind}:{first_b(deployment)}")
    trace = tmp_path / "run.log"
    result = run_navigation(
        deployment,
        resolve_bus_config(),
        "sched",
        1,
        attacks=[attack],
        auth=auth,
        hardened=kind == "forge-reflood",
        trace_path=trace,
    )
    scenario = json.loads(json.dumps(navigation_scenario(deployment, result)))
    assert failures(trace, scenario) == []


def _forged_run(tmp_path, kind="forge-off"):
    deployment = _field(1)
    trace = tmp_path / "run.log"
    result = run_navigation(
        deployment,
        resolve_bus_config(),
        "sched",
        1,
        attacks=[parse_attack(f"{kind}:{first_b(deployment)}")],
        trace_path=trace,
    )
    return trace, json.loads(json.dumps(navigation_scenario(deployment, result)))


def test_a_forgery_the_scenario_does_not_own_up_to_fails_the_trace(tmp_path):
    trace, scenario = _forged_run(tmp_path)
    frames = scenario["attackers"][0]["frames"]
    assert frames and failures(trace, scenario) == []
    # the scenario claims one forged UGV_OFF was sent 1 ms later than it was: the one
    # in the trace is then the UGV's, which never decided to end that phase
    off = next(i for i, (_, can_id, _) in enumerate(frames) if can_id & TYPE_MASK == UGV_OFF_ID)
    frames[off][0] += 1
    assert failures(trace, scenario) != []


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda row: row.pop("frames"), "lacks its 'frames'"),
        (lambda row: row["frames"].pop(), "lists"),
        (lambda row: row["frames"].append([0, 1, "zz"]), "bad data"),
        (lambda row: row["frames"].append("x"), "must be"),
    ],
)
def test_an_attackers_frames_are_checked_against_its_counts(tmp_path, change, message):
    from wsan_nav.tools.trace.verify.model import ScenarioError, load_scenario

    _, scenario = _forged_run(tmp_path)
    change(scenario["attackers"][0])
    with pytest.raises(ScenarioError, match=message):
        load_scenario(scenario)


def test_attack_specs():
    assert parse_attack("forge-off:3").victim == 3
    assert parse_attack(" forge-reflood:0 ").kind == "forge-reflood"
    assert parse_attack("sinkhole@1.5,2").x == 1.5
    for bad in ("forge-off@1,2", "sinkhole:3", "forge-foo:1", "forge-off:", "sinkhole@nan,1"):
        with pytest.raises(ValueError, match="bad attack"):
            parse_attack(bad)


def test_every_attack_is_offered_on_the_command_line(capsys):
    from wsan_nav.tools.cli import main
    from wsan_nav.tools.security import KINDS

    with pytest.raises(SystemExit):
        main(["navigate", "--help"])
    help_text = "".join(capsys.readouterr().out.split())  # argparse wraps at hyphens
    assert all(kind in help_text for kind in KINDS)
