"""``wsan trace verify``: no false failure on a clean trace of any mode, and tampering
caught: the attacks named in the issue one by one, then a seeded mutation score."""

from __future__ import annotations

import json
import random
import struct
from pathlib import Path

import pytest

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.bus.trace import LOG_NAMES
from wsan_nav.dbc import SENDER_MASK, TYPE_MASK, UGV_ID, load_database
from wsan_nav.tools.cli import main
from wsan_nav.tools.faults import parse_fault
from wsan_nav.tools.levels import run_levels
from wsan_nav.tools.navigate import NavigationParams, run_navigation
from wsan_nav.tools.scenario import levels_scenario, navigation_scenario
from wsan_nav.tools.security import parse_attack
from wsan_nav.tools.trace.records import load
from wsan_nav.tools.trace.verify import FAIL, WARN, verify
from wsan_nav.ugv.plant.deployment import random_deployment

_DB = load_database()
ADC_TYPE = _DB.get_message_by_name("ADC_SAMPLE").frame_id & TYPE_MASK
END_TYPE = _DB.get_message_by_name("SIM_TRACE_END").frame_id & TYPE_MASK
SIM_EVENT_ID = _DB.get_message_by_name("SIM_EVENT").frame_id & 0x1FFFFFFF
F, A = parse_fault, parse_attack

MODES = {
    "paper": {},
    "paper, 4 listeners": {"params": NavigationParams(listeners=4)},
    "paper, single beacon": {"params": NavigationParams(beacon="single")},
    "paper, next-hop beacon": {"params": NavigationParams(beacon="hop")},
    "paper, adaptive step": {"params": NavigationParams(stepping="adaptive")},
    "paper, 10 % loss": {"faults": ChannelFaults(loss=0.1)},
    "paper, jitter, duplicates, reordering": {
        "faults": ChannelFaults(jitter_ms=20, duplicate=0.05, reorder=0.1)
    },
    "paper, B crashes": {"node_faults": [F("crash:B@step10")]},
    "hardened, loss, crashes": {
        "hardened": True,
        "faults": ChannelFaults(loss=0.1),
        "node_faults": [F("crash:B@step20"), F("crash:random5%@step20")],
    },
    "hardened, reboot and removal": {
        "hardened": True,
        "node_faults": [F("reboot:12@900ms"), F("remove:17@400ms")],
    },
    "auth": {"auth": True},
    "hardened + auth, loss": {"hardened": True, "auth": True, "faults": ChannelFaults(loss=0.1)},
    "sinkhole": {"attacks": [A("sinkhole@200,150")]},
    "sinkhole, hardened": {"attacks": [A("sinkhole@200,150")], "hardened": True},
    "sinkhole, auth": {"attacks": [A("sinkhole@200,150")], "auth": True},
    "replay": {"attacks": [A("replay:5")]},
    "replay of a dead node, hardened": {
        "attacks": [A("replay:5")],
        "hardened": True,
        "node_faults": [F("crash:5@2000ms")],
    },
    "replay, hardened + auth": {"attacks": [A("replay:5")], "hardened": True, "auth": True},
    "babble": {"attacks": [A("babble:5")]},
    "babble, hardened": {"attacks": [A("babble:5")], "hardened": True},
    "spoof": {"attacks": [A("spoof:5")]},
    "spoof, hardened": {"attacks": [A("spoof:5")], "hardened": True},
    "spoof, auth": {"attacks": [A("spoof:5")], "auth": True},
    "hardened, 20 % crash while levels settle": {
        "hardened": True,
        "node_faults": [F("crash:random20%@20ms")],
    },
    "hardened, jitter, reordering, duplicates, crashes": {
        "hardened": True,
        "faults": ChannelFaults(jitter_ms=50, reorder=0.3, duplicate=0.3),
        "node_faults": [F("crash:random20%@step5")],
    },
    "threads runtime": {"runtime": "threads", "nodes": 40},
    "threads runtime, hardened, auth, 10 % loss, jitter, B crashes": {
        "runtime": "threads",
        "nodes": 40,
        "hardened": True,
        "auth": True,
        "faults": ChannelFaults(loss=0.1, jitter_ms=5),
        "node_faults": [F("crash:B@step5")],
    },
    "levels only": {"levels_only": True},
    "levels only, hardened, 20 % loss": {
        "levels_only": True,
        "hardened": True,
        "faults": ChannelFaults(loss=0.2),
    },
    "levels only, a crash at 5 s": {"levels_only": True, "node_faults": [F("crash:17@5000ms")]},
}


def record_run(
    tmp_path: Path, seed: int, nodes=100, levels_only=False, runtime="sched", params=None, **kw
) -> tuple[Path, dict]:
    """A run's trace and scenario, as ``--trace`` and ``--scenario-out`` write them."""
    scale = (nodes / 100) ** 0.5
    deployment = random_deployment(
        nodes, 400 * scale, 300 * scale, density=10, seed=seed, resample=True
    )
    trace = tmp_path / f"run-{seed}.log"
    if levels_only:
        result = run_levels(deployment, resolve_bus_config(), runtime, seed, trace_path=trace, **kw)
        scenario = levels_scenario(deployment, result)
    else:
        result = run_navigation(
            deployment, resolve_bus_config(), runtime, seed, params, trace_path=trace, **kw
        )
        scenario = navigation_scenario(deployment, result)
    return trace, json.loads(json.dumps(scenario))


def failures(trace: Path, scenario: dict) -> list:
    records, problems = load(trace)
    return [c for c in verify(records, problems, scenario) if c.status == FAIL]


def statuses(trace: Path, scenario: dict) -> dict[str, str]:
    records, problems = load(trace)
    return {c.name: c.status for c in verify(records, problems, scenario)}


@pytest.mark.parametrize("mode", sorted(MODES))
@pytest.mark.parametrize("seed", (1, 2))
def test_a_clean_trace_of_every_mode_verifies(tmp_path, mode, seed):
    trace, scenario = record_run(tmp_path, seed, **MODES[mode])
    assert failures(trace, scenario) == []


def test_facts_the_run_reported_are_warnings_not_passes(tmp_path):
    trace, scenario = record_run(tmp_path, 1, **MODES["sinkhole"])
    assert scenario["navigation"]["summary"]["outcome"] == "hijacked"
    assert statuses(trace, scenario)["levels equal BFS"] == WARN


@pytest.fixture(scope="module")
def paper(tmp_path_factory) -> tuple[Path, dict]:
    return record_run(tmp_path_factory.mktemp("paper"), 3)


def _lines(trace: Path) -> list[str]:
    return trace.read_text().splitlines()


def _write(tmp_path: Path, lines: list[str], name: str = "tampered.log") -> Path:
    """A tampered copy, its end-of-trace record's count made to agree (a careful
    tamperer), so only the checks of meaning can catch it."""
    end = [i for i, line in enumerate(lines) if _frame(line)[0] & TYPE_MASK == END_TYPE]
    if end:
        can_id, _ = _frame(lines[end[0]])
        lines = [*lines[: end[0]], *lines[end[0] + 1 :]]
        count = struct.pack("<I", len(lines)).hex().upper()
        lines.append(f"{lines[-1].split(')')[0]}) sim {can_id:08X}#{count} R")
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def _frame(line: str) -> tuple[int, bytes]:
    can_id, _, data = line.split()[2].partition("#")
    return int(can_id, 16), bytes.fromhex(data)


def _with(line: str, can_id: int | None = None, data: bytes | None = None) -> str:
    old_id, old_data = _frame(line)
    stamp, channel, _, *rest = line.split()
    can_id = old_id if can_id is None else can_id
    data = old_data if data is None else data
    return " ".join([stamp, channel, f"{can_id:08X}#{data.hex().upper()}", *rest])


def _type_name(line: str) -> str:
    return _DB.get_message_by_frame_id(_frame(line)[0] | 0x80000000).name


def test_a_superseded_level_changed_is_caught(tmp_path, paper):
    trace, scenario = paper
    lines = _lines(trace)
    senders: dict[int, list[int]] = {}
    for index, line in enumerate(lines):
        if _type_name(line) == "LEVEL":
            senders.setdefault(_frame(line)[0] & SENDER_MASK, []).append(index)
    node, indexes = next((n, i) for n, i in senders.items() if len(i) >= 2)
    first = indexes[0]
    level = int.from_bytes(_frame(lines[first])[1], "little")
    lines[first] = _with(lines[first], data=(level + 1).to_bytes(2, "little"))
    assert failures(_write(tmp_path, lines), scenario), f"node {node}'s first LEVEL"


def test_a_forged_fault_cannot_explain_a_level(tmp_path, paper):
    trace, scenario = paper
    lines = _lines(trace)
    # a node's last LEVEL raised, and a SIM_EVENT "crash" of its parent put before it
    index = max(i for i, line in enumerate(lines) if _type_name(line) == "LEVEL")
    sender = _frame(lines[index])[0] & SENDER_MASK
    level = int.from_bytes(_frame(lines[index])[1], "little")
    lines[index] = _with(lines[index], data=(level + 1).to_bytes(2, "little"))
    stamp = lines[index].split()[0]
    event = struct.pack("<BHH", 0, sender, 0).hex().upper()
    lines.insert(index, f"{stamp} sim {SIM_EVENT_ID:08X}#{event} R")
    failed = {c.name for c in failures(_write(tmp_path, lines), scenario)}
    assert "faults as recorded" in failed


def test_a_scenario_that_hides_a_success_is_caught(paper):
    trace, scenario = paper
    assert scenario["navigation"]["summary"]["reached"]
    lied = json.loads(json.dumps(scenario))
    lied["navigation"]["summary"].update(reached=False, outcome="stuck")
    assert "outcome as reported" in {c.name for c in failures(trace, lied)}


def test_frames_on_the_wrong_channel_and_time_jumps_are_caught(tmp_path, paper):
    trace, scenario = paper
    lines = _lines(trace)
    net, ugv = (f" {LOG_NAMES[channel]} " for channel in ("net", "ugv"))
    index = next(i for i, line in enumerate(lines) if net in line)
    moved = [*lines]
    moved[index] = moved[index].replace(net, ugv, 1)
    failed = {c.name for c in failures(_write(tmp_path, moved), scenario)}
    assert "frames on their channels" in failed
    jumped = [*lines]
    jumped[index] = "(99999999.000000)" + jumped[index].split(")", 1)[1]
    failed = {c.name for c in failures(_write(tmp_path, jumped, "jumped.log"), scenario)}
    assert "time order" in failed


def _mutate(lines: list[str], rng: random.Random, field_nodes: int) -> tuple[list[str], str]:
    """One seeded single-frame tampering: a data byte changed, a frame deleted,
    duplicated, or re-attributed to another sender (ADC samples and the end record
    aside, timestamps untouched)."""
    candidates = [
        i for i, line in enumerate(lines) if _frame(line)[0] & TYPE_MASK not in (ADC_TYPE, END_TYPE)
    ]
    index = rng.choice(candidates)
    line, kind = lines[index], rng.choice(("byte", "delete", "duplicate", "sender"))
    can_id, data = _frame(line)
    out = [*lines]
    if kind == "byte" and data:
        position = rng.randrange(len(data))
        value = rng.choice([v for v in range(256) if v != data[position]])
        out[index] = _with(line, data=data[:position] + bytes([value]) + data[position + 1 :])
    elif kind == "delete" or kind == "byte":
        del out[index]
        kind = "delete"
    elif kind == "duplicate":
        out.insert(index, line)
    else:
        sender = can_id & SENDER_MASK
        others = [n for n in [*range(field_nodes), UGV_ID] if n != sender]
        out[index] = _with(line, can_id=(can_id & ~SENDER_MASK) | rng.choice(others))
    return out, f"{kind} at line {index + 1} ({_type_name(line)})"


def mutation_score(trace: Path, scenario: dict, tmp_path: Path, count: int, seed: int = 0):
    """Caught tamperings / all, and the ones that escaped."""
    rng, lines, escaped = random.Random(seed), _lines(trace), []
    for _ in range(count):
        tampered, what = _mutate(lines, rng, len(scenario["nodes"]))
        if not failures(_write(tmp_path, tampered), scenario):
            escaped.append(what)
    return (count - len(escaped)) / count, escaped


def test_at_least_95_percent_of_single_frame_tamperings_are_caught(tmp_path, paper):
    trace, scenario = paper
    score, escaped = mutation_score(trace, scenario, tmp_path, count=120)
    print(f"verify mutation score: {score:.1%} of 120 caught; escaped: {escaped}")
    assert score >= 0.95, escaped


def test_a_reply_from_out_of_range_is_caught(tmp_path, paper):
    trace, scenario = paper
    start = scenario["navigation"]["path"][0]
    far = max(scenario["nodes"], key=lambda n: (n["x"] - start[0]) ** 2 + (n["y"] - start[1]) ** 2)[
        "id"
    ]
    lines = _lines(trace)
    index = next(i for i, line in enumerate(lines) if _type_name(line) == "UGV_REQUEST")
    reply_id = _DB.get_message_by_name("LEVEL_REPLY").frame_id & 0x1FFFFFFF | far
    reply = _DB.get_message_by_name("LEVEL_REPLY").encode(
        {"Dest": UGV_ID, "Phase": 0, "Level": 9, "IsTarget": 0}
    )
    lines.insert(index + 1, f"{lines[index].split()[0]} net {reply_id:08X}#{reply.hex()} R")
    failed = {c.name for c in failures(_write(tmp_path, lines), scenario)}
    assert "replies: from within r_c, the replier's own level" in failed


def test_a_moved_node_and_a_swapped_triplet_are_caught(paper):
    trace, scenario = paper
    moved = json.loads(json.dumps(scenario))
    node = moved["navigation"]["triplets"][0]["B"]
    moved["nodes"][node]["x"] += 5 * moved["rc"]
    assert failures(trace, moved)
    swapped = json.loads(json.dumps(scenario))
    first = swapped["navigation"]["triplets"][0]
    first["A"], first["C"] = first["C"], first["A"]
    assert "scenario triplets equal the trace's" in {c.name for c in failures(trace, swapped)}


def test_a_lattice_run_verifies_and_its_levels_are_networkx_bfs(tmp_path):
    import networkx as nx

    from tests.conftest import geometric_graph
    from wsan_nav.ugv.plant.deployment import lattice_deployment

    deployment = lattice_deployment(seed=1)
    trace = tmp_path / "lattice.log"
    result = run_navigation(deployment, resolve_bus_config(), "sched", 1, trace_path=trace)
    scenario = json.loads(json.dumps(navigation_scenario(deployment, result)))
    assert failures(trace, scenario) == []
    graph = geometric_graph(deployment.positions, deployment.rc)
    reference = nx.multi_source_dijkstra_path_length(graph, set(deployment.targets))
    assert result.levels.levels == [reference.get(n) for n in range(deployment.n)]


def test_a_spoofer_under_the_targets_own_id_is_no_failure_of_the_target(tmp_path):
    deployment = random_deployment(100, 400, 300, density=10, seed=1, resample=True)
    (target,) = deployment.targets
    trace = tmp_path / "spoof.log"
    attack = [A(f"spoof:{target}")]
    result = run_navigation(
        deployment, resolve_bus_config(), "sched", 1, attacks=attack, trace_path=trace
    )
    assert failures(trace, json.loads(json.dumps(navigation_scenario(deployment, result)))) == []


def _failed_names(trace, scenario) -> set[str]:
    return {c.name for c in failures(trace, scenario)}


def _edited(scenario: dict, edit) -> dict:
    copy = json.loads(json.dumps(scenario))
    edit(copy)
    return copy


def _without_reply(tmp_path, trace, scenario) -> tuple[Path, dict]:
    """A LEVEL_REPLY deleted, and the scenario's counts lowered to match."""
    lines = _lines(trace)
    index = next(i for i, line in enumerate(lines) if _type_name(line) == "LEVEL_REPLY")
    sender = _frame(lines[index])[0] & SENDER_MASK
    del lines[index]
    lowered = json.loads(json.dumps(scenario))
    lowered["nodes"][sender]["sent"]["LEVEL_REPLY"] -= 1
    by_type = lowered["navigation"]["summary"]["frames_by_type"]
    by_type["LEVEL_REPLY"] -= 1
    lowered["navigation"]["summary"]["frames"] -= 1
    return _write(tmp_path, lines, "no-reply.log"), lowered


@pytest.mark.parametrize(
    "claim",
    [
        lambda s: s["faults"]["channel"].update(loss=0.01),
        lambda s: s["faults"]["pending"].append(
            {"kind": "crash", "target": "3", "at_ms": 9, "at_step": None, "share": 0.0}
        ),
        lambda s: s["mode"].update(hardened=True),
        lambda s: s["mode"].update(delay_ms=None),
    ],
    ids=["claims loss", "claims a planned fault", "claims hardened", "claims the wall clock"],
)
def test_a_scenario_cannot_switch_checks_off_to_hide_a_deleted_reply(tmp_path, paper, claim):
    trace, scenario = _without_reply(tmp_path, *paper)
    assert failures(trace, scenario)
    assert failures(trace, _edited(scenario, claim))


def test_a_scenario_of_another_format_or_without_frame_counts_is_refused(paper):
    trace, scenario = paper
    assert _failed_names(trace, _edited(scenario, lambda s: s["format"].update(version=99)))
    no_counts = _edited(scenario, lambda s: [node.pop("sent") for node in s["nodes"]])
    assert "scenario" in _failed_names(trace, no_counts)


def _of_the_former_layout(scenario: dict) -> None:
    """A scenario as the code of the DBC "wsan-nav 1" wrote it: format 2, no "dbc"."""
    scenario["format"]["version"] = 2
    del scenario["dbc"]


@pytest.mark.parametrize(
    "edit",
    [_of_the_former_layout, lambda s: s.update(dbc="wsan-nav 1"), lambda s: s.update(dbc="x")],
)
def test_a_scenario_of_another_frame_id_layout_is_refused_naming_it(tmp_path, paper, edit, capsys):
    """Its trace's ids name other messages and senders: no verdict on it, from the
    library (one FAIL, "scenario") or the command line (one line naming the file)."""
    trace, scenario = paper
    assert scenario["dbc"] == "wsan-nav 2" and failures(trace, scenario) == []
    old = _edited(scenario, edit)
    records, problems = load(trace)
    checks = verify(records, problems, old)
    assert [(c.name, c.status) for c in checks] == [("scenario", FAIL)]
    assert "not this DBC's wsan-nav 2 (17 sender bits)" in checks[0].detail
    path = tmp_path / "old.json"
    path.write_text(json.dumps(old))
    status = main(["trace", "verify", str(trace), "--scenario", str(path)])
    out, err = capsys.readouterr()
    assert (status, out) == (2, "") and len(err.splitlines()) == 1
    assert f"{path}: written with the frame ids of " in err
    if edit is _of_the_former_layout:
        assert "wsan-nav 1 (15 sender bits)" in err


def test_a_node_called_a_target_must_have_advertised_level_zero(paper):
    trace, scenario = paper
    node = next(n for n in scenario["nodes"] if not n["target"])["id"]
    fake = _edited(scenario, lambda s: s["nodes"][node].update(target=True))
    assert "targets at level 0" in _failed_names(trace, fake)


def test_swapped_moves_are_caught_by_the_listeners_readings(tmp_path, paper):
    """Two moves' headings exchanged, and the scenario's path redrawn to match."""
    import math

    trace, scenario = paper
    lines = _lines(trace)
    moves = [i for i, line in enumerate(lines) if _type_name(line) == "MOVE_CMD"]
    first, second = next(
        (a, b)
        for a, b in zip(moves, moves[1:], strict=False)
        if _frame(lines[a])[1][1:3] != _frame(lines[b])[1][1:3]
    )
    data_a, data_b = _frame(lines[first])[1], _frame(lines[second])[1]
    lines[first] = _with(lines[first], data=data_a[:1] + data_b[1:3] + data_a[3:])
    lines[second] = _with(lines[second], data=data_b[:1] + data_a[1:3] + data_b[3:])
    redrawn = json.loads(json.dumps(scenario))
    path, step = [redrawn["navigation"]["path"][0]], redrawn["navigation"]["params"]["step"]
    for index in moves:
        data = _frame(lines[index])[1]
        angle = 2 * math.pi * int.from_bytes(data[1:3], "little") / 65536  # Heading
        length = step * int.from_bytes(data[3:5], "little") / 1024  # Distance
        x, y = path[-1]
        path.append([x + length * math.cos(angle), y + length * math.sin(angle)])
    redrawn["navigation"]["path"] = path
    failed = _failed_names(_write(tmp_path, lines), redrawn)
    assert "steered by the listeners" in failed and "path follows MOVE_CMD" not in failed


@pytest.mark.parametrize(
    "edit",
    [
        lambda s: s["navigation"]["summary"].update(hijacked=True),
        lambda s: s["navigation"]["summary"].update(never_applied=["crash:B@step9"]),
        lambda s: s["navigation"]["summary"].update(straight=1.0),
        lambda s: s["navigation"]["minima"][0].update(lemma1=False),
        lambda s: s["navigation"]["triplets"][0].update(b_level=99),
        lambda s: s["levels"].update(unreachable=7),
        lambda s: s["nodes"][0].update(broadcasts=99),
    ],
    ids=["hijacked", "never applied", "straight", "minimum", "b_level", "unreachable", "node"],
)
def test_summary_claims_the_trace_determines_are_checked(paper, edit):
    trace, scenario = paper
    assert failures(trace, _edited(scenario, edit))


def test_a_bad_mac_under_a_nodes_id_is_tampering(tmp_path):
    trace, scenario = record_run(tmp_path, 3, auth=True)
    lines = _lines(trace)
    index = next(i for i, line in enumerate(lines) if _type_name(line) == "LEVEL_AUTH")
    data = _frame(lines[index])[1]
    lines[index] = _with(lines[index], data=data[:-1] + bytes([data[-1] ^ 1]))
    assert "frames of the mode" in _failed_names(_write(tmp_path, lines), scenario)


# --- issue 14: the adaptive step, B's relay, Lemma 1 at the field's minimum ------------


@pytest.fixture(scope="module")
def adaptive(tmp_path_factory) -> tuple[Path, dict]:
    params = NavigationParams(stepping="adaptive")
    return record_run(tmp_path_factory.mktemp("adaptive"), 3, params=params)


def test_an_adaptive_move_made_longer_is_caught_by_the_listeners_readings(tmp_path, adaptive):
    """One adaptive move's Distance doubled, and the scenario's path redrawn to match:
    the path replays, but the readings asked for the shorter move."""
    import math

    trace, scenario = adaptive
    lines = _lines(trace)
    moves = [i for i, line in enumerate(lines) if _type_name(line) == "MOVE_CMD"]
    index = moves[1]
    data = _frame(lines[index])[1]
    distance = int.from_bytes(data[3:5], "little")
    lines[index] = _with(lines[index], data=data[:3] + (2 * distance).to_bytes(2, "little"))
    redrawn = json.loads(json.dumps(scenario))
    path, step = [redrawn["navigation"]["path"][0]], redrawn["navigation"]["params"]["step"]
    for move in moves:
        frame = _frame(lines[move])[1]
        angle = 2 * math.pi * int.from_bytes(frame[1:3], "little") / 65536
        length = step * int.from_bytes(frame[3:5], "little") / 1024
        x, y = path[-1]
        path.append([x + length * math.cos(angle), y + length * math.sin(angle)])
    redrawn["navigation"]["path"] = path
    failed = _failed_names(_write(tmp_path, lines), redrawn)
    assert "steered by the listeners" in failed and "path follows MOVE_CMD" not in failed


def test_the_adaptive_run_verifies_with_every_decision_checked(adaptive):
    trace, scenario = adaptive
    assert failures(trace, scenario) == []
    steering = statuses(trace, scenario)["steered by the listeners"]
    assert steering == "PASS"


@pytest.mark.parametrize(
    "key, value", [("fully_on", False), ("field_lemma1", False), ("field_minimum", [1.0, 2.0])]
)
def test_a_false_claim_about_the_field_s_minimum_fails(paper, key, value):
    trace, scenario = paper

    def edit(document):
        minimum = document["navigation"]["minima"][0]
        minimum[key] = value
        if key == "fully_on":
            minimum.update(field_minimum=None, field_lemma1=None)
            minimum.pop("stop_to_minimum")

    assert "summary as the trace gives it" in _failed_names(trace, _edited(scenario, edit))


def test_a_relay_from_a_node_that_was_not_b_fails(tmp_path, paper):
    """An NB_OFF re-attributed to another node, and the scenario's accounting made to
    agree (node 0 says it sent one more): the phase had another B."""
    trace, scenario = paper
    lines = _lines(trace)
    index = next(i for i, line in enumerate(lines) if _type_name(line) == "NB_OFF")
    can_id, _ = _frame(lines[index])
    sender = can_id & SENDER_MASK
    other = next(n for n in range(100) if n != sender)
    lines[index] = _with(lines[index], can_id=(can_id & ~SENDER_MASK) | other)

    def edit(document):
        for entry, delta in ((document["nodes"][sender], -1), (document["nodes"][other], 1)):
            sent = entry["sent"]
            sent["NB_OFF"] = sent.get("NB_OFF", 0) + delta
            if not sent["NB_OFF"]:
                del sent["NB_OFF"]

    failed = _failed_names(_write(tmp_path, lines), _edited(scenario, edit))
    assert "each phase ended with its own triplet" in failed
