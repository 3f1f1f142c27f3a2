"""``wsan trace verify`` checks the ADC's feed as it checks every device's frames:
sender, sets whole and in turn, Seq as the moves made, the readings the run counts,
and (without noise) every code as the field equations give it; in every mode."""

from __future__ import annotations

import copy

import pytest

from tests.runs import MODES, Run, setting
from wsan_nav.dbc import ADC_ID

FEED, COUNTED, CODES = (
    "ADC feed: sender, sets, sequence",
    "ADC readings as counted",
    "ADC codes as the field gives them",
)


@pytest.fixture(scope="module", params=sorted(MODES))
def run(request, tmp_path_factory) -> Run:
    return Run(tmp_path_factory.mktemp("feed"), MODES[request.param])


def test_the_feed_of_a_clean_run_is_checked_and_holds(run):
    """On the wall clock a decision may have weighed any of several sets: its counts are
    bounded, not exact, and said so (UNCHECKED); on the scheduler's clock they are exact."""
    statuses = {c.name: c.status for c in run.checks()}
    counted = {"PASS", "UNCHECKED"} if run.scenario["mode"]["runtime"] == "threads" else {"PASS"}
    assert [statuses.get(name) for name in (FEED, CODES)] == ["PASS", "PASS"]
    assert statuses.get(COUNTED) in counted  # bounds that meet (all sets alike) are exact
    assert [name for name, status in statuses.items() if status == "FAIL"] == []


def test_an_adc_frame_under_another_sender_fails(run):
    first = run.indices("ADC_SAMPLE")[len(run.indices("ADC_SAMPLE")) // 2]
    failed = run.failed(run.with_edit(first, sender=ADC_ID + 1))
    assert FEED in failed and "frames accounted for" in failed


def test_a_code_set_to_full_scale_fails(run):
    """The first set is taken before any actuator is on: every code is 0, and one at
    full scale is a field no actuator made (no decision used that set: only the
    re-derived codes can tell)."""
    first = run.indices("ADC_SAMPLE")[0]
    top = (1 << run.scenario["navigation"]["params"]["adc"]["bits"]) - 1
    assert CODES in run.failed(run.with_edit(first, setting("Code2", top)))


@pytest.mark.parametrize("key", ["saturated_readings", "zero_readings"])
def test_a_count_of_readings_the_sets_do_not_hold_fails(run, key):
    scenario = copy.deepcopy(run.scenario)
    summary = scenario["navigation"]["summary"]
    summary[key] += 1000
    assert COUNTED in run.failed(scenario=scenario)


@pytest.mark.parametrize(
    ("signal", "value"),
    [
        ("Seq", lambda seq: (seq + 2) % 256),  # two moves between two sets
        ("Set", lambda number: (number + 1) % 4),  # sets out of turn
        ("Part", lambda part: part + 1 if part < 6 else 0),  # a part twice, one missing
    ],
)
def test_a_set_out_of_turn_or_incomplete_fails(run, signal, value):
    frames = run.indices("ADC_SAMPLE")
    middle = frames[len(frames) // 2]
    assert FEED in run.failed(run.with_edit(middle, setting(signal, value)))
