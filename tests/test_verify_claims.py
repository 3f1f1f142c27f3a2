"""Scenario claims in ``wsan trace verify``: every key a scenario writer writes has a
decision (checked by a named check, or listed as not checkable, and why); every claim
checked is caught when tampered; claims this trace cannot check, or that verify does
not know, keep the run from being called verified in full."""

from __future__ import annotations

import copy

import pytest

from tests.test_verify import MODES, record_run
from wsan_nav.bus.wire import Bitrates
from wsan_nav.dbc.protocol import ugv_ids
from wsan_nav.tools.trace.records import load
from wsan_nav.tools.trace.verify import FAIL, PASS, UNCHECKED, verify
from wsan_nav.tools.trace.verify import claims as claims_module
from wsan_nav.tools.trace.verify.checks import VERIFIED, exit_status
from wsan_nav.tools.trace.verify.claims import (
    ACCOUNTED,
    CLAIMS,
    Checked,
    NotCheckable,
    decide,
    keys,
)
from wsan_nav.tools.trace.verify.model import load_scenario

#: scenarios of the writers' every section: navigation, Algorithm 1 alone, attackers,
#: faults, a bit-timed bus (its "bus" reports), soft state, authentication
KINDS = {
    "paper": {},
    "levels only": {"levels_only": True},
    "sinkhole": {"attacks": MODES["sinkhole"]["attacks"]},
    "hardened, reboot and removal": MODES["hardened, reboot and removal"],
    "auth": {"auth": True},
    "bit-timed": {"bitrates": Bitrates(125_000, 125_000)},
    "adaptive": MODES["paper, adaptive step"],
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, tuple[list, list, dict]]:
    """Each kind's records, problems and scenario (40 nodes: a short mission)."""
    made = {}
    for kind, options in KINDS.items():
        trace, scenario = record_run(tmp_path_factory.mktemp("claims"), 3, nodes=40, **options)
        made[kind] = (*load(trace), scenario)
    return made


def _checks(run, scenario=None) -> dict[str, object]:
    records, problems, clean = run
    return {c.name: c for c in verify(records, problems, clean if scenario is None else scenario)}


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_every_key_of_a_real_scenario_has_a_decision(runs, kind):
    """A claim a writer adds later without a decision in ``CLAIMS`` fails here."""
    document = runs[kind][2]
    undecided = [".".join(path) for path, pattern in keys(document) if pattern is None]
    assert undecided == []
    scenario = load_scenario(document)
    for path, pattern in keys(document):
        decision = decide(scenario, path, pattern)
        assert isinstance(decision, Checked | NotCheckable | claims_module.Unchecked)
        if isinstance(decision, NotCheckable):
            assert len(decision.why) > 20  # a reason, not a placeholder


def test_the_decisions_cover_the_keys_the_writers_write_and_no_more(runs):
    """Every entry of the table is met by some real scenario (none is dead), but the
    rehearsal's own (``tools/hil/mission.py``: its parameters as the mission has them)."""
    rehearsal = {
        "mode.rehearsal",
        "navigation.params.start",
        "navigation.params.other_starts",
        "navigation.params.ugv_channel",
    }
    met = {pattern for *_, document in runs.values() for _, pattern in keys(document)}
    assert set(CLAIMS) - met == rehearsal


@pytest.mark.parametrize("kind", ["paper", "levels only", "auth", "adaptive"])
def test_a_clean_run_where_every_claim_is_checked_verifies_in_full(runs, kind):
    checks = _checks(runs[kind])
    assert checks[ACCOUNTED].status == PASS, checks[ACCOUNTED].detail
    assert exit_status(list(checks.values())) == VERIFIED
    for named in ("wall_s", "provenance", "deliveries", "faults.channel"):
        assert named in checks[ACCOUNTED].detail  # listed as not checkable, with why


@pytest.mark.parametrize("kind", ["sinkhole", "hardened, reboot and removal", "bit-timed"])
def test_claims_a_mode_does_not_let_verify_check_are_named_unchecked(runs, kind):
    checks = _checks(runs[kind])
    assert [c for c in checks.values() if c.status == FAIL] == []
    assert checks[ACCOUNTED].status == UNCHECKED
    assert exit_status(list(checks.values())) == 3


def _tampered(value, path: tuple[str, ...], document: dict):
    """The value changed as a hand would: a flag flipped, a count one more, a figure
    half as big again, a word changed, a list or an object with one more entry. The
    mission's length moves by more than an ADC period: the trace gives it to a period."""
    if path[-1] == "mission_ms":
        return value + document["navigation"]["params"]["adc_period_ms"] + 1
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 1.5 + 1
    if isinstance(value, str):
        return value + "x"
    if isinstance(value, list):
        return [*value, value[-1]] if value else [{}]
    return {**value, "tampered": 1}


def _with(document: dict, path: tuple[str, ...], change) -> dict:
    copied = copy.deepcopy(document)
    where = copied
    for key in path[:-1]:
        where = where[int(key)] if isinstance(where, list) else where[key]
    last = int(path[-1]) if isinstance(where, list) else path[-1]
    where[last] = change(where[last])
    return copied


@pytest.mark.parametrize("kind", ["paper", "levels only", "sinkhole", "bit-timed"])
def test_every_claim_checked_is_caught_when_tampered(runs, kind):
    """One tampering per decided key (its first occurrence): a claim the run counts as
    checked must FAIL; any other must at least keep the run from exit 0."""
    document = runs[kind][2]
    scenario = load_scenario(document)
    clean = _checks(runs[kind])
    verdicts = {name: check.status for name, check in clean.items()}
    first: dict[str, tuple[str, ...]] = {}
    for path, pattern in keys(document):
        first.setdefault(pattern, path)
    missed, tried = [], 0
    for pattern, path in first.items():
        decision = decide(scenario, path, pattern)
        if isinstance(decision, NotCheckable):
            continue
        tried += 1
        tampered = _with(document, path, lambda v, p=path: _tampered(v, p, document))
        checks = list(_checks(runs[kind], tampered).values())
        checked = isinstance(decision, Checked) and not claims_module._not_given(
            decision, verdicts
        )
        caught = exit_status(checks) == 1 if checked else exit_status(checks) != VERIFIED
        if not caught:
            missed.append(pattern)
    assert missed == [] and tried > 20


def _ugv_rows(scenario: dict) -> list:
    return scenario["navigation"]["summary"]["ugvs"]


@pytest.mark.parametrize(
    ("edit", "failing"),
    [
        (lambda s: s["navigation"]["params"].update(ugv_id=ugv_ids()[1]), "UGV as"),
        (lambda s: _ugv_rows(s).append(dict(_ugv_rows(s)[0])), "UGV as"),
        (lambda s: _ugv_rows(s)[0].update(outcome="stuck", reached=False), "UGV as"),
        (lambda s: _ugv_rows(s)[0].update(ugv_id=ugv_ids()[1]), "UGV as"),
        (lambda s: _ugv_rows(s).clear(), "UGV as"),
        (lambda s: s["navigation"]["summary"].update(mission_ms=1), "mission time"),
        (lambda s: s["levels"].update(clock_ms=s["levels"]["clock_ms"] + 1), "mission time"),
        (lambda s: s["navigation"]["params"].update(adc_period_ms=25), "mission time"),
        (
            lambda s: s["navigation"]["summary"]["alg2_messages_per_node"].update(
                max=s["navigation"]["summary"]["alg2_messages_per_node"]["max"] + 1
            ),
            "Algorithm 2 frames",
        ),
        (lambda s: s["navigation"]["summary"].update(zero_readings=3), "ADC readings"),
        (lambda s: s["navigation"]["summary"].update(saturated_readings=0), "ADC readings"),
        (lambda s: s["levels"].update(edges=s["levels"]["edges"] - 1), "Algorithm 1 figures"),
        (lambda s: s["levels"]["messages_per_node"].update(max=9.0), "Algorithm 1 figures"),
        (lambda s: s["levels"].update(seed=99), "settings as"),
        (lambda s: s["navigation"]["summary"].update(density=1.0), "settings as"),
        (lambda s: s["navigation"]["summary"].update(frequency_conflicts=2), "actuators as"),
        (lambda s: s["navigation"]["params"].update(beacon="single"), "triplets (C below B"),
    ],
    ids=[
        "UGV id",
        "an extra UGV row",
        "a per-UGV outcome against the summary's",
        "a row of another UGV",
        "no UGV row",
        "mission time",
        "mission start",
        "ADC period",
        "Alg. 2 max per node",
        "zero readings",
        "saturated readings",
        "edges",
        "Alg. 1 max per node",
        "levels seed",
        "density",
        "frequency conflicts",
        "beacon mode",
    ],
)
def test_the_claims_named_in_the_issue_are_compared_with_the_trace(runs, edit, failing):
    records, problems, scenario = runs["paper"]
    assert scenario["navigation"]["summary"]["saturated_readings"] > 0  # what is tampered
    edited = copy.deepcopy(scenario)
    edit(edited)
    failed = [c.name for c in verify(records, problems, edited) if c.status == FAIL]
    assert any(name.startswith(failing) for name in failed), failed


def test_a_claim_verify_does_not_know_is_unchecked_and_named(runs):
    records, problems, scenario = runs["paper"]
    edited = copy.deepcopy(scenario)
    edited["navigation"]["summary"]["energy_j"] = 12.5
    edited["levels"]["extra"] = {"a": 1}
    checks = verify(records, problems, edited)
    accounted = next(c for c in checks if c.name == ACCOUNTED)
    assert accounted.status == UNCHECKED
    assert "navigation.summary.energy_j: a claim verify does not know" in accounted.detail
    assert "levels.extra.a" in accounted.detail
    assert exit_status(checks) == 3


def test_a_claim_is_not_taken_as_checked_when_its_check_gave_no_verdict(runs):
    """The coverage follows the verdicts: a check that SKIPs (here: left out) leaves
    the claims it checks unchecked, named with the check."""
    records, problems, scenario = runs["paper"]
    checks = [c for c in verify(records, problems, scenario) if c.name != "outcome as reported"]
    accounted = claims_module.accounted_for(load_scenario(scenario), checks[:-1])
    assert accounted.status == UNCHECKED
    assert "navigation.summary.outcome: 'outcome as reported' did not run" in accounted.detail


def test_a_scenario_of_two_ugvs_is_refused(runs):
    records, problems, scenario = runs["paper"]
    two = copy.deepcopy(scenario)
    two["navigation"]["params"]["ugvs"] = 2
    assert [(c.name, c.status) for c in verify(records, problems, two)] == [("scenario", FAIL)]
