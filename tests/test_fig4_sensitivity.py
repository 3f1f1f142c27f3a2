"""Fig. 4 as a sensitivity study: the delivery delays as part of the one mission model
(option, mission file, scenario, ``trace verify``), and the sweep of one series per
delivery model (plan, keys, summary with confidence intervals, determinism)."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace

import pytest

from tests.conftest import (
    mission_file_refusal,
    reference_levels,
    rehearsal_programs_refuse,
    run_main,
)
from wsan_nav.bus.delays import DEFAULT_DELAYS, check_delays, parse_delays
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.dbc import SENDER_MASK, TYPE_MASK, load_database
from wsan_nav.tools.cli import main
from wsan_nav.tools.experiments import fig4
from wsan_nav.tools.experiments.planning import mean_ci, t_quantile
from wsan_nav.tools.mission import (
    Mission,
    load_mission,
    make_mission,
    run_mission_levels,
    write_mission,
)
from wsan_nav.tools.navigate import NavigationParams
from wsan_nav.tools.trace.records import load
from wsan_nav.tools.trace.verify import FAIL, verify
from wsan_nav.ugv.plant.deployment import random_deployment

SMALL = ["--nodes", "100", "--area", "400x300", "--interface", "radio"]
BAD_DELAYS = ["0-5", "5-1", "a-b", "1-", "-5", "1-99999999999", "1-" + "9" * 5000, "-3-5", ""]


def _one_line_error(status: int, err: str, *words: str) -> None:
    assert status == 2 and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    for word in words:
        assert word in err, err


# --- the option ----------------------------------------------------------------------


@pytest.mark.parametrize("command", ["levels", "navigate"])
@pytest.mark.parametrize("bad", BAD_DELAYS)
def test_bad_delays_are_one_line_naming_the_option(command, bad, capsys):
    status, out, err = run_main([command, *SMALL, f"--delays={bad}"], capsys)
    _one_line_error(status, err, "--delays")
    assert out == ""


@pytest.mark.parametrize(
    "text, delays", [("1-10", (1, 10)), ("1-1", (1, 1)), (" 01-30 ", (1, 30)), ("7-7", (7, 7))]
)
def test_delays_read_as_min_max_milliseconds(text, delays):
    assert parse_delays(text) == delays


@pytest.mark.parametrize("bad", [(0, 5), (5, 1), (1, 60_001), (True, 2), (1.0, 2), (1,), [1, 2]])
def test_delays_outside_one_to_a_minute_are_refused(bad):
    with pytest.raises(ValueError, match="delays must be MIN-MAX ms with 1 <= MIN <= MAX"):
        check_delays(bad)
    with pytest.raises(ValueError, match="delays must be"):
        Mission(random_deployment(10, 100, 100, seed=1), 1, NavigationParams(), delays=bad)


def test_threads_refuse_delays_other_than_the_default(capsys):
    status, _, err = run_main(
        ["levels", *SMALL, "--runtime", "threads", "--delays", "1-30"], capsys
    )
    _one_line_error(status, err, "--delays 1-30", "wall clock")
    small = ["--nodes", "30", "--area", "200x150", "--interface", "radio"]
    status, out, err = run_main(
        ["levels", *small, "--runtime", "threads", "--delays", "1-10"], capsys
    )
    assert status in (0, 1) and "runtime           threads" in out, err


def test_a_mission_with_algorithm_2_refuses_other_delays_for_now(capsys):
    status, _, err = run_main(["navigate", *SMALL, "--delays", "1-30"], capsys)
    _one_line_error(status, err, "--delays 1-30", "wsan levels --delays")
    status, out, err = run_main(["navigate", *SMALL, "--delays", "1-10", "--seed", "2"], capsys)
    assert status == 0 and "outcome           reached" in out, err


# --- what the delays do to Algorithm 1 -----------------------------------------------


def _levels(delays: tuple[int, int], seed: int = 4):
    deployment = random_deployment(100, 400, 300, density=8, seed=seed)
    mission = Mission(deployment, seed, NavigationParams(), delays=delays)
    return deployment, run_mission_levels(mission, resolve_bus_config("radio"))


@pytest.mark.parametrize("delays", [(1, 1), (7, 7)])
def test_equal_delays_flood_as_synchronous_bfs_one_broadcast_per_reachable_node(delays):
    deployment, result = _levels(delays)
    reference = reference_levels(deployment.positions, deployment.rc, deployment.targets)
    assert result.unreachable > 0  # a sparse field: nodes that hear no level stay silent
    assert result.levels == [reference.get(node) for node in range(deployment.n)]
    assert result.node_broadcasts == [int(node in reference) for node in range(deployment.n)]
    assert result.broadcasts / len(reference) == 1.0
    assert result.mode["delay_ms"] == list(delays)


def test_unequal_delays_make_levels_change_more_than_once():
    _, equal = _levels((1, 1))
    for delays in ((1, 10), (1, 30)):
        _, result = _levels(delays)
        assert result.levels_match_bfs and result.levels == equal.levels
        assert result.broadcasts > equal.broadcasts


def test_the_cli_runs_and_reports_the_delays_it_was_given(tmp_path, capsys):
    scenario = tmp_path / "s.json"
    argv = ["levels", *SMALL, "--delays", "1-1", "--scenario-out", scenario, "--json"]
    status, out, err = run_main(argv, capsys)
    summary = json.loads(out)
    assert status == 0 and summary["mode"]["delay_ms"] == [1, 1], err
    assert summary["messages_per_node"]["max"] == 1.0
    assert json.loads(scenario.read_text())["mode"]["delay_ms"] == [1, 1]


# --- the mission file ----------------------------------------------------------------


def _mission(**mode) -> Mission:
    deployment = random_deployment(40, 200, 150, density=10, seed=3, resample=True)
    return make_mission(deployment, 3, NavigationParams(), **mode)


def test_the_mission_file_keeps_the_delays_and_a_default_one_says_none(tmp_path):
    path = write_mission(_mission(delays=(1, 30)), tmp_path / "m.json")
    assert json.loads(path.read_text())["mission"]["delays"] == [1, 30]
    loaded = load_mission(path)
    assert loaded.delays == (1, 30)
    assert replace(loaded, deployment=None) == replace(_mission(delays=(1, 30)), deployment=None)
    plain = write_mission(_mission(), tmp_path / "plain.json")
    assert "delays" not in json.loads(plain.read_text())["mission"]  # as before delays
    assert load_mission(plain).delays == DEFAULT_DELAYS


@pytest.mark.parametrize(
    "bad", [[0, 5], [5, 1], [1, 60_001], "1-10", [1], [1.5, 3], [True, 2], None, {"min": 1}]
)
def test_bad_delays_in_a_mission_file_are_one_line_naming_the_key(bad, tmp_path):
    message = mission_file_refusal(_mission(), tmp_path / "m.json", "delays", bad)
    assert "'mission.delays' must be" in message


def test_a_rehearsal_refuses_a_mission_of_other_delays(tmp_path, capsys):
    path = write_mission(_mission(delays=(1, 2)), tmp_path / "m.json")
    status, _, err = run_main(["hil", "--mission", path], capsys)
    _one_line_error(status, err, str(path), "delays 1-2 ms", "rehearsal")
    rehearsal_programs_refuse(path, capsys, "delays 1-2 ms")


# --- the scenario and trace verify ---------------------------------------------------


@pytest.fixture(scope="module")
def slow_trace(tmp_path_factory):
    """A trace of Algorithm 1 at 1-30 ms delays, and its scenario, as the CLI writes them."""
    folder = tmp_path_factory.mktemp("slow")
    trace, scenario = folder / "t.log", folder / "t.json"
    argv = ["levels", *SMALL, "--delays", "1-30", "--seed", "2", "--trace", str(trace)]
    assert main([*argv, "--scenario-out", str(scenario)]) == 0
    return trace, json.loads(scenario.read_text())


def _failed(trace, scenario) -> dict[str, str]:
    records, problems = load(trace)
    return {c.name: c.detail for c in verify(records, problems, scenario) if c.status == FAIL}


def test_a_trace_at_1_to_30_ms_verifies_with_its_recorded_delays(slow_trace, capsys):
    trace, scenario = slow_trace
    assert scenario["mode"]["delay_ms"] == [1, 30]
    status, out, _ = run_main(
        ["trace", "verify", trace, "--scenario", trace.with_suffix(".json")], capsys
    )
    assert status == 0 and " 0 failed" in out, out
    assert "within 30 ms" in out


def test_the_windows_are_the_recorded_delays_not_the_default(slow_trace):
    trace, scenario = slow_trace
    claimed = json.loads(json.dumps(scenario))
    claimed["mode"]["delay_ms"] = [1, 10]  # what the verifier would assume without them
    assert "level frames explained" in _failed(trace, claimed)


LEVEL_TYPE = load_database().get_message_by_name("LEVEL").frame_id & TYPE_MASK


def test_a_tampered_trace_at_1_to_30_ms_still_fails(slow_trace, tmp_path):
    """A node far from the target claims level 1 in one of its LEVEL frames."""
    trace, scenario = slow_trace
    far = {n for n, entry in enumerate(scenario["nodes"]) if (entry["level"] or 0) >= 3}
    lines = trace.read_text().splitlines()
    for index, line in enumerate(lines):
        stamp, channel, frame, *rest = line.split()
        can_id = int(frame.partition("#")[0], 16)
        if can_id & TYPE_MASK == LEVEL_TYPE and can_id & SENDER_MASK in far:
            lines[index] = " ".join([stamp, channel, f"{can_id:08X}#0100", *rest])
            break
    else:
        raise AssertionError("no LEVEL frame of a node at level 3 or more")
    tampered = tmp_path / "tampered.log"
    tampered.write_text("\n".join(lines) + "\n")
    assert "level frames explained" in _failed(tampered, scenario)


@pytest.mark.parametrize("bad", [[0, 5], [5, 1], [1.5, 3], [True, 2], "x", [1], 7])
def test_a_scenario_with_impossible_delays_is_refused(slow_trace, bad):
    trace, scenario = slow_trace
    claimed = json.loads(json.dumps(scenario))
    claimed["mode"]["delay_ms"] = bad
    assert "mode.delay_ms must be [MIN, MAX] ms" in _failed(trace, claimed)["scenario"]


def _recorded(tmp_path, *options: str) -> tuple:
    trace, scenario = tmp_path / "a.log", tmp_path / "a.json"
    argv = ["levels", *SMALL, "--seed", "2", "--trace", str(trace), "--scenario-out", str(scenario)]
    main([*argv, *options])
    return trace, json.loads(scenario.read_text())


@pytest.mark.parametrize("options", [["--delays", "1-3000"], ["--jitter", "1000"]])
def test_authenticated_frames_delivered_too_late_for_secoc_are_no_tampering(tmp_path, options):
    """SecOC drops a frame older than its window as stale: an honest run then misses
    levels (as it reports), which the verifier must not call tampering."""
    trace, scenario = _recorded(tmp_path, "--auth", *options)
    assert scenario["levels"]["levels_match_bfs"] is False  # frames were dropped
    records, problems = load(trace)
    checks = {c.name: c for c in verify(records, problems, scenario)}
    assert [c.name for c in checks.values() if c.status == FAIL] == []
    assert "dropped as stale" in checks["levels equal BFS"].detail
    forged = scenario["nodes"][5]["level"]
    scenario["nodes"][5]["level"] = (forged or 0) + 1  # a claim the trace does not carry
    assert _failed(trace, scenario)


def test_authenticated_frames_within_secocs_windows_still_promise_bfs(tmp_path):
    trace, scenario = _recorded(tmp_path, "--auth", "--delays", "1-30")
    records, problems = load(trace)
    statuses = {c.name: c.status for c in verify(records, problems, scenario)}
    assert statuses["levels heard in time"] == statuses["levels equal BFS"] == "PASS"


# --- the sweep -----------------------------------------------------------------------


def test_the_plan_has_one_series_per_delivery_model():
    trials = fig4.plan((6.0, 10.0), trials=3)
    assert [t.series for t in trials[::6]] == ["1-1", "1-2", "1-10", "1-30", "threads"]
    assert len(trials) == 5 * 2 * 3 == len({t.key for t in trials})
    threads = fig4.plan((6.0,), trials=3, series=("threads", "1-10"), threads_trials=1)
    assert [(t.series, t.seed) for t in threads] == [
        ("threads", 0),
        *[("1-10", s) for s in range(3)],
    ]
    assert {t.runtime for t in threads} == {"threads", "sched"}


def test_keys_of_the_default_delays_are_those_of_the_sweep_before_series():
    assert fig4.Trial(6.0, 0).key == "fig4|d=6|s=0|L=0|b=triplet"
    assert fig4.Trial(6.0, 0, "1-10").key == fig4.Trial(6.0, 0).key
    assert fig4.Trial(6.0, 0, "1-30").key == "fig4|d=6|s=0|L=0|b=triplet|delays=1-30"
    assert fig4.Trial(6.0, 0, "threads").key == "fig4|d=6|s=0|L=0|b=triplet|runtime=threads"


def test_series_are_named_once_whatever_their_spelling():
    assert fig4.series_of(["equal", "1-1", "01-01", "threads", "1-10", "threads"]) == [
        "1-1",
        "threads",
        "1-10",
    ]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--delays", "1-30,fast"], "--delays: delays must be MIN-MAX ms like 1-10, got 'fast'"),
        (["--delays", "0-5"], "--delays: delays must be MIN-MAX ms with 1 <= MIN"),
        (["--delays", ","], "--delays: delays must be MIN-MAX ms like 1-10, got ''"),
        (["--delays", "1-10", "--threads-trials", "5"], "--threads-trials: no threads series"),
        (["--threads-trials", "0"], "--threads-trials must be at least 1, got 0"),
        (["--threads-trials", "100000000"], "--threads-trials: 100000000 per point make"),
    ],
)
def test_bad_series_are_refused_before_anything_is_made(tmp_path, capsys, args, message):
    out = tmp_path / "new"
    status, _, err = run_main(["sweep", "fig4", "--trials", "1", "--out", out, *args], capsys)
    _one_line_error(status, err, message)
    assert not out.exists()


@pytest.mark.parametrize(
    "df, t", [(1, 12.7062), (2, 4.3027), (4, 2.7764), (9, 2.2622), (29, 2.0452), (99, 1.9842)]
)
def test_t_quantiles_are_those_of_the_tables(df, t):
    assert t_quantile(0.95, df) == pytest.approx(t, abs=5e-5)


def test_mean_ci_is_the_t_interval_of_the_trials():
    mean, low, high = mean_ci([1.0, 2.0, 3.0, 4.0])
    half = 3.1824 * math.sqrt(5 / 3) / 2  # t(0.975, 3) * s / sqrt(n)
    assert mean == 2.5 and (low, high) == pytest.approx((2.5 - half, 2.5 + half), abs=1e-4)
    assert mean_ci([2.0, 2.0, 2.0]) == (2.0, 2.0, 2.0)
    single = mean_ci([3.0])
    assert single[0] == 3.0 and math.isnan(single[1]) and math.isnan(single[2])


def _row(series: str, density: float, messages: float) -> dict:
    return {
        "series": series,
        "density": str(density),
        "messages_per_node": str(messages),
        "levels_match_bfs": str(messages < 5),
        "wall_s": "0.5",
        "reproducible": str(series != "threads"),
    }


def test_the_summary_has_a_row_per_series_and_density_in_the_order_of_the_delays():
    rows = [
        _row("threads", 6, 5.0),
        _row("threads", 6, 3.0),
        _row("1-30", 6, 3.0),
        _row("1-1", 6, 1.0),
        _row("1-1", 6, 1.0),
        _row("1-1", 8, 1.0),
    ]
    summary = fig4.summarize(rows)
    assert [(s["series"], s["density"], s["trials"]) for s in summary] == [
        ("1-1", 6.0, 2),
        ("1-1", 8.0, 1),
        ("1-30", 6.0, 1),
        ("threads", 6.0, 2),
    ]
    threads = summary[-1]
    assert (threads["mean"], threads["max"], threads["match_bfs"]) == (4.0, 5.0, 1)
    assert threads["ci95_low"] == pytest.approx(4.0 - 12.7062, abs=1e-3)
    assert [s["reproducible"] for s in summary] == [True, True, True, False]


@pytest.mark.parametrize(
    "change",
    [
        {"series": "fast"},
        {"series": "01-30"},  # not as a trial names it
        {"reproducible": "maybe"},
        {"reproducible": "False"},  # a scheduler's row is reproducible
        {"levels_match_bfs": "yes"},
        {"messages_per_node": "many"},
    ],
)
def test_a_row_the_summary_cannot_trust_is_refused(change):
    with pytest.raises(ValueError):
        fig4.summarize([{**_row("1-30", 6, 2.0), **change}])
    with pytest.raises(ValueError):
        fig4.summarize([{**_row("threads", 6, 2.0), "reproducible": "True"}])


def test_a_sweep_of_two_series_is_reproducible_from_its_seeds(tmp_path, capsys):
    """The same seeds give the same rows (but for the wall time), on one worker or two;
    the equal-delays series is the BFS floor."""
    argv = ["sweep", "fig4", "--densities", "8", "--trials", "2", "--delays", "equal,1-30"]
    folders = tmp_path / "one", tmp_path / "two"
    assert run_main([*argv, "--out", folders[0], "--no-progress"], capsys)[0] == 0
    argv += ["--workers", "2", "--no-progress"]
    assert run_main([*argv, "--out", folders[1]], capsys)[0] == 0
    one, two = ({r["key"]: r for r in _csv(f / "results.csv")} for f in folders)
    for rows in (one, two):
        for row in rows.values():
            del row["wall_s"]
    assert one == two and len(one) == 4
    summary = {s["series"]: s for s in _csv(folders[0] / "summary.csv")}
    assert float(summary["1-1"]["mean"]) == 1.0 == float(summary["1-1"]["max"])
    assert float(summary["1-30"]["mean"]) > 1.0
    assert (folders[0] / "fig4.png").read_bytes()[:4] == b"\x89PNG"


def test_a_threaded_row_says_it_is_not_reproducible():
    row = fig4.run(fig4.Trial(20.0, 0, "threads"))
    assert (row["runtime"], row["reproducible"], row["levels_match_bfs"]) == (
        "threads",
        False,
        True,
    )
    assert row["messages_per_node"] >= 1.0


def _csv(path) -> list[dict]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))
