"""Two UGVs in one field: each its own DBC id and frequencies, a node serves one of
them at a time, and each UGV waits its turn when another's triplet holds the nodes it
needs. Checked at the frame level (one node, one controller, the secured link) and
end to end against geometry and BFS, never against the code's own claims. End to end
on ``radio``: the same frames as stock ``virtual`` (tests/test_radio.py compares them)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tests.conftest import ListHal, rehearsal_programs_refuse, run_main
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.dbc import NONE_ID, UGV_ID
from wsan_nav.dbc.protocol import frequency_set, ugv_ids
from wsan_nav.firmware.frames import Codec
from wsan_nav.firmware.node import NodeConfig, NodeFirmware
from wsan_nav.firmware.secoc import SecuredLink
from wsan_nav.tools.levels import bfs_levels
from wsan_nav.tools.mission import load_mission, make_mission, write_mission
from wsan_nav.tools.navigate import NavigationParams, default_start, run_navigation
from wsan_nav.ugv.plant.deployment import Deployment, DeploymentError, random_deployment

CODEC = Codec()
UGV2 = ugv_ids()[1]
NODE = 5  # the node under test, level 3 (its neighbour 1 has level 2)


def _node(ugvs: int = 2, hardened: bool = False) -> tuple[NodeFirmware, ListHal]:
    hal = ListHal()
    node = NodeFirmware(NODE, False, hal, CODEC, NodeConfig(ugvs=ugvs, hardened=hardened))
    node.setup()
    _hear(node, hal, ("LEVEL", 1, {"Level": 2}))
    hal.sent.clear()
    return node, hal


def _hear(node, hal, *frames, until_ms: int | None = None) -> list[tuple[str, dict]]:
    """Deliver ``frames``; what the node sent in answer, decoded."""
    hal.inbox += [CODEC.encode(name, sender, **signals) for name, sender, signals in frames]
    while hal.inbox:
        node.loop()
    if until_ms is not None:
        hal.now = until_ms
        node.loop()
    sent = [CODEC.decode(frame) for frame in hal.sent]
    hal.sent.clear()
    return [(name, signals) for name, _, signals in sent]


def _request(ugv: int, phase: int = 1):
    return ("UGV_REQUEST", ugv, {"Phase": phase})


def _actuate(frequency: int, by: int = 1, phase: int = 1):
    return ("NB_ACTUATE", by, {"Dest": NODE, "Frequency": frequency, "Phase": phase})


def test_the_dbc_gives_each_ugv_three_frequencies_of_its_own():
    first, second = (frequency_set(ugv) for ugv in ugv_ids())
    assert ugv_ids()[0] == UGV_ID and len(set(first) | set(second)) == 6


def test_a_node_answers_the_ugv_that_asked():
    node, hal = _node()
    for ugv in ugv_ids():
        assert _hear(node, hal, _request(ugv)) == [
            ("LEVEL_REPLY", {"Dest": ugv, "Phase": 1, "Level": 3, "IsTarget": 0})
        ]


def test_a_node_in_one_ugvs_triplet_is_not_offered_to_the_other():
    node, hal = _node()
    _hear(node, hal, _actuate(frequency_set(UGV_ID)[0]))  # A of the first UGV
    assert node.actuating == frequency_set(UGV_ID)[0] and node.busy_with == UGV_ID
    assert _hear(node, hal, _request(UGV2)) == []  # no candidate B for the other UGV
    assert _hear(node, hal, ("UGV_NB_ON", UGV2, {"Dest": NODE, "Phase": 1, "Beacon": 0})) == []
    assert _hear(node, hal, ("NB_QUERY", 7, {"Phase": 2, "Level": 4})) == []  # B of whom?
    assert _hear(node, hal, _actuate(frequency_set(UGV2)[2], by=7)) == []
    assert node.dropped["busy"] == 1 and node.actuating == frequency_set(UGV_ID)[0]
    off = {"Phase": 1, "NodeA": NODE, "NodeB": 1, "NodeC": NONE_ID, "Reason": 0}
    _hear(node, hal, ("UGV_OFF", UGV2, off))  # the other UGV cannot switch it off
    assert node.actuating == frequency_set(UGV_ID)[0]
    assert _hear(node, hal, _request(UGV_ID, 2))[0][0] == "LEVEL_REPLY"  # its own UGV: yes
    _hear(node, hal, ("UGV_OFF", UGV_ID, off))
    assert node.actuating is None and node.busy_with is None
    assert _hear(node, hal, _request(UGV2, 3))[0][1]["Dest"] == UGV2  # free again


def test_with_one_ugv_a_busy_node_still_answers_b_as_the_paper_has_it():
    node, hal = _node(ugvs=1)
    _hear(node, hal, _actuate(frequency_set(UGV_ID)[0]))
    assert _names(_hear(node, hal, ("NB_QUERY", 7, {"Phase": 2, "Level": 4}))) == ["NB_REPLY"]


def test_a_field_of_one_ugv_refuses_frames_from_a_second():
    node, hal = _node(ugvs=1)
    assert _hear(node, hal, _request(UGV2)) == []
    assert node.dropped["bad_sender"] == 1
    assert _hear(node, hal, _actuate(frequency_set(UGV2)[0])) == []  # its frequencies too
    assert node.dropped["foreign_frequency"] == 1 and node.actuating is None
    assert _names(_hear(node, hal, _request(UGV_ID))) == ["LEVEL_REPLY"]  # not deaf


def test_a_hardened_b_tells_the_ugvs_phases_apart():
    """Each UGV counts its phases from 0: B of the first UGV's phase 4, asked by the
    second UGV for its phase 4, forms a new triplet instead of announcing the old one."""
    node, hal = _node(hardened=True)
    _hear(node, hal, ("UGV_NB_ON", UGV_ID, {"Dest": NODE, "Phase": 4, "Beacon": 0}))
    replies = [
        ("NB_REPLY", n, {"Dest": NODE, "Phase": 4, "Level": lv}) for n, lv in ((1, 2), (9, 3))
    ]
    _hear(node, hal, *replies, until_ms=hal.now + node.config.query_window_ms)
    off = {"Phase": 4, "NodeA": 9, "NodeB": NODE, "NodeC": 1, "Reason": 0}
    _hear(node, hal, ("UGV_OFF", UGV_ID, off))
    again = _hear(node, hal, ("UGV_NB_ON", UGV_ID, {"Dest": NODE, "Phase": 4, "Beacon": 0}))
    assert _names(again)[-1] == "NB_IDS" and again[-1][1]["Dest"] == UGV_ID  # a lost NB_IDS
    _hear(node, hal, ("UGV_OFF", UGV_ID, off))
    sent = _hear(node, hal, ("UGV_NB_ON", UGV2, {"Dest": NODE, "Phase": 4, "Beacon": 0}))
    assert _names(sent) == ["NB_QUERY"] and node.busy_with == UGV2


def _names(sent) -> list[str]:
    return [name for name, _ in sent]


def test_b_of_the_second_ugv_switches_its_triplet_on_at_the_second_set():
    node, hal = _node()
    f_a, f_b, f_c = frequency_set(UGV2)
    _hear(node, hal, ("UGV_NB_ON", UGV2, {"Dest": NODE, "Phase": 4, "Beacon": 0}))
    replies = [
        ("NB_REPLY", n, {"Dest": NODE, "Phase": 4, "Level": lv}) for n, lv in ((1, 2), (9, 3))
    ]
    sent = _hear(node, hal, *replies, until_ms=hal.now + node.config.query_window_ms)
    assert sent == [
        ("NB_ACTUATE", {"Dest": 9, "Frequency": f_a, "Phase": 4}),
        ("NB_ACTUATE", {"Dest": 1, "Frequency": f_c, "Phase": 4}),
        ("NB_IDS", {"Dest": UGV2, "Phase": 4, "NodeA": 9, "NodeC": 1}),
    ]
    assert node.actuating == f_b and node.busy_with == UGV2


def test_a_jammed_b_beside_other_ugvs_switches_nobody_on():
    node, hal = _node()
    _hear(node, hal, ("UGV_NB_ON", UGV_ID, {"Dest": NODE, "Phase": 4, "Beacon": 0}))
    higher = [("NB_REPLY", 9, {"Dest": NODE, "Phase": 4, "Level": 4})]
    sent = _hear(node, hal, *higher, until_ms=hal.now + node.config.query_window_ms)
    assert sent == [("NB_IDS", {"Dest": UGV_ID, "Phase": 4, "NodeA": NONE_ID, "NodeC": NONE_ID})]
    assert node.actuating is None and node.busy_with is None


def test_a_node_overhearing_a_secured_answer_does_not_check_it():
    """Only a device that asked takes an answer without ``Dest`` for its own: a node
    that overhears a neighbour's LEVEL_REPLY_AUTH passes it up unverified (ignored),
    not as a bad MAC."""
    key, clock = b"k" * 16, lambda: 5000
    ugv, node, neighbour = (SecuredLink(CODEC, key, i, clock) for i in (UGV_ID, NODE, 7))
    node.decode(ugv.encode("UGV_REQUEST", UGV_ID, Phase=1))
    answer = node.encode("LEVEL_REPLY", NODE, Dest=UGV_ID, Phase=1, Level=3, IsTarget=0)
    assert neighbour.decode(answer).signals["Dest"] != 7


def test_a_secured_answer_is_bound_to_the_ugv_that_asked():
    """Both UGVs ask at the same ms (the same freshness value); the MAC covers the
    asker, so neither takes the other's answer for its own."""
    key, clock = b"k" * 16, lambda: 5000
    ugvs = {ugv: SecuredLink(CODEC, key, ugv, clock) for ugv in ugv_ids()}
    node = SecuredLink(CODEC, key, NODE, clock)
    for ugv, link in ugvs.items():
        node.decode(link.encode("UGV_REQUEST", ugv, Phase=1))
    answer = node.encode("LEVEL_REPLY", NODE, Dest=UGV2, Phase=1, Level=3, IsTarget=0)
    assert ugvs[UGV2].decode(answer).signals["Dest"] == UGV2
    with pytest.raises(Exception, match="answers no request"):
        ugvs[UGV_ID].decode(answer)


def _field(seed: int) -> Deployment:
    return random_deployment(nodes=400, seed=seed, resample=True)


def _check_against_geometry(deployment: Deployment, result, wall_clock: bool = False) -> None:
    """Every UGV ends within r_c of a real target; its path is its steps; the field
    levels are BFS's; no two actuators shared a frequency; none is left on. On the wall
    clock (``wall_clock``) a loaded host may deliver a UGV_OFF later than the next
    triplet switches on (seen in CI: frames 0.5 s late, one conflict; 5746bcd had 1 to 8
    a run on a host loaded so), so only the end is checked there."""
    bfs = bfs_levels(deployment)
    assert result.levels.levels == [bfs.get(n) for n in range(deployment.n)]
    assert [row["ugv_id"] for row in result.ugvs] == list(ugv_ids())
    for row in result.ugvs:
        assert row["reached"] and row["target"] in deployment.targets
        assert math.dist(row["end"], deployment.positions[row["target"]]) <= deployment.rc
        steps = np.diff(np.array(row["path"]), axis=0)
        assert np.allclose(np.linalg.norm(steps, axis=1), result.params["step"])
        assert len(steps) == row["steps"]
    assert result.actuators_on_at_end == 0
    assert wall_clock or result.frequency_conflicts == 0


@pytest.mark.parametrize("seed", [1, 3])
def test_two_ugvs_from_one_spot_take_turns_and_both_reach(seed):
    deployment = _field(seed)
    bfs = bfs_levels(deployment)
    start = default_start(deployment, [bfs.get(n) for n in range(deployment.n)])
    params = NavigationParams(ugvs=2, start=start, other_starts=(start,))
    result = run_navigation(deployment, resolve_bus_config("radio"), "sched", seed, params)
    _check_against_geometry(deployment, result)
    assert result.reached and result.outcome == "reached"
    waits = [t for row in result.ugvs for t in row["triplets"] if t["end"].startswith("recovery")]
    assert waits, "the UGVs never contended: the test shows nothing"


def test_two_hardened_ugvs_from_one_spot_leave_no_stray_actuator():
    """The hostile pass's case: same start, hardened, the phases of the two UGVs
    numbered alike (a B must not re-announce the other UGV's triplet)."""
    deployment = random_deployment(nodes=200, seed=1)
    params = NavigationParams(ugvs=2, start=(796.9, 145.9), other_starts=((796.9, 145.9),))
    result = run_navigation(
        deployment, resolve_bus_config("radio"), "sched", 1, params, hardened=True
    )
    _check_against_geometry(deployment, result)


def test_two_authenticated_ugvs_drop_no_honest_frame_as_forged():
    deployment = random_deployment(nodes=200, seed=6, resample=True)
    params = NavigationParams(ugvs=2)
    result = run_navigation(deployment, resolve_bus_config("radio"), "sched", 6, params, auth=True)
    _check_against_geometry(deployment, result)
    assert "bad_mac" not in result.final_levels.dropped


def test_two_ugvs_hardened_and_authenticated_reach():
    deployment = _field(1)
    params = NavigationParams(ugvs=2)
    result = run_navigation(
        deployment, resolve_bus_config("radio"), "sched", 1, params, hardened=True, auth=True
    )
    _check_against_geometry(deployment, result)
    starts = [row["start"] for row in result.ugvs]
    assert math.dist(*starts) > 2 * deployment.rc  # spread apart by default


def test_a_run_of_two_ugvs_is_reproducible():
    deployment = _field(2)
    runs = [
        run_navigation(
            deployment, resolve_bus_config("radio"), "sched", 2, NavigationParams(ugvs=2)
        )
        for _ in range(2)
    ]
    first, second = ({k: v for k, v in r.summary().items() if "wall" not in k} for r in runs)
    assert first == second and [r.ugvs for r in runs][0] == runs[1].ugvs


def _line_field() -> Deployment:
    """Nodes 0-5 in a row (target 0) and node 6 far off, on its own: no level."""
    points = [(10.0 + 40 * i, 50.0) for i in range(6)] + [(390.0, 290.0)]
    return Deployment(np.array(points), 50.0, (0,), 400.0, 300.0, kind="file")


def test_navigate_fails_unless_every_ugv_reaches(tmp_path, capsys):
    path = tmp_path / "line.json"
    path.write_text(json.dumps(_line_field().to_json()))
    argv = ["navigate", "--deployment", path, "--ugvs", "2", "--json"]
    status, out, err = run_main([*argv, "--start", "200,50", "--start", "390,280"], capsys)
    summary = json.loads(out)
    assert status == 1 and not summary["reached"] and summary["outcome"] == "unreachable"
    assert [row["outcome"] for row in summary["ugvs"]] == ["reached", "unreachable"]
    status, out, err = run_main([*argv, "--start", "200,50", "--start", "100,50"], capsys)
    assert status == 0 and json.loads(out)["reached"]


@pytest.mark.parametrize(
    "argv, names",
    [
        (["navigate", "--ugvs", "3"], ["--ugvs", "1..2"]),
        (["navigate", "--ugvs", "0"], ["--ugvs"]),
        (
            ["navigate", "--ugvs", "2", "--start", "1,1", "--start", "2,2", "--start", "3,3"],
            ["--start", "3 starts"],
        ),
        (["navigate", "--start", "1,1", "--start", "2,2"], ["--start", "1 UGV"]),
        (
            ["navigate", "--ugvs", "2", "--start", "1,1", "--start", "9999,2"],
            ["--start", "outside"],
        ),
        (["navigate", "--ugvs", "2", "--trace", "{tmp}/t.asc"], ["--trace", "--ugvs 1"]),
        (["hil", "--ugvs", "2"], ["--ugvs 2", "a rehearsal runs one"]),
    ],
)
def test_bad_ugv_options_are_one_line_naming_the_option(argv, names, tmp_path, capsys):
    argv = [arg.replace("{tmp}", str(tmp_path)) for arg in argv]
    status, out, err = run_main([*argv, "--nodes", "100", "--area", "400x300"], capsys)
    assert status == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    assert all(name in err for name in names), err
    assert not (tmp_path / "t.asc").exists()


@pytest.mark.parametrize("others", [5, None, "10,10", {"a": 1}, [[1, 2, 3]], [["x", 1]]])
def test_a_bad_list_of_starts_in_a_mission_file_is_one_line(others, tmp_path):
    deployment = random_deployment(nodes=100, width=400, height=300, seed=1, resample=True)
    path = write_mission(make_mission(deployment, 1, NavigationParams(ugvs=2)), tmp_path / "m.json")
    document = json.loads(path.read_text())
    document["mission"]["params"]["other_starts"] = others
    path.write_text(json.dumps(document))
    with pytest.raises(DeploymentError, match="other_starts") as error:
        load_mission(path)
    assert str(path) in str(error.value) and "\n" not in str(error.value)


def test_a_mission_file_keeps_every_start_and_an_old_one_has_one_ugv(tmp_path):
    deployment = random_deployment(nodes=100, width=400, height=300, seed=1, resample=True)
    mission = make_mission(deployment, 1, NavigationParams(ugvs=2))
    assert len(mission.params.other_starts) == 1
    path = write_mission(mission, tmp_path / "m.json")
    assert load_mission(path).params == mission.params
    document = json.loads(path.read_text())
    for key in ("ugvs", "other_starts"):
        del document["mission"]["params"][key]
    path.write_text(json.dumps(document))
    assert load_mission(path).params.ugvs == 1


def test_a_rehearsal_program_refuses_a_mission_of_two_ugvs(tmp_path, capsys):
    deployment = random_deployment(nodes=100, width=400, height=300, seed=1, resample=True)
    path = write_mission(make_mission(deployment, 1, NavigationParams(ugvs=2)), tmp_path / "m.json")
    rehearsal_programs_refuse(path, capsys, "a rehearsal runs one")


def test_two_ugvs_reach_on_the_threaded_runtime():
    deployment = random_deployment(nodes=100, width=400, height=300, seed=1, resample=True)
    params = NavigationParams(ugvs=2)
    result = run_navigation(deployment, resolve_bus_config("radio"), "threads", 1, params)
    _check_against_geometry(deployment, result, wall_clock=True)
