"""Faults and defences: each defence has a test that fails without it (paper mode)."""

from __future__ import annotations

import json
import random

import can
import pytest

from tests.conftest import ListHal, geometric_graph, run_main
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.faults import ChannelFaults, LinkFaults
from wsan_nav.bus.trace import LOG_NAMES
from wsan_nav.dbc import SIM_SENDER, UGV_ID
from wsan_nav.firmware.frames import Codec
from wsan_nav.firmware.hal import Frame
from wsan_nav.firmware.node import NodeConfig, NodeFirmware
from wsan_nav.tools.faults import parse_fault
from wsan_nav.tools.levels import bfs_levels, run_levels
from wsan_nav.tools.navigate import run_navigation
from wsan_nav.ugv.controller.controller import ControllerConfig, UgvController
from wsan_nav.ugv.plant.deployment import random_deployment

CODEC = Codec()


def _surviving_reference(deployment, down):
    graph = geometric_graph(deployment.positions, deployment.rc)
    graph.remove_nodes_from(down)
    graph.add_edges_from(("super", t) for t in deployment.targets if t not in down)
    import networkx as nx

    lengths = nx.single_source_shortest_path_length(graph, "super")
    return [
        None if n in down else (lengths[n] - 1 if n in lengths else None)
        for n in range(deployment.n)
    ]


def test_link_fault_statistics():
    link = LinkFaults(ChannelFaults(loss=0.2), 1, "n1")
    delivered = sum(len(link.deliveries(10, 0x123)) for _ in range(20_000))
    assert 0.78 < delivered / 20_000 < 0.82 and link.lost == 20_000 - delivered
    bursty = LinkFaults(ChannelFaults(burst_enter=0.02, burst_exit=0.2), 2, "n2")
    outcomes = [bool(bursty.deliveries(10, 0x123)) for _ in range(20_000)]
    runs = [
        len(run) for run in "".join("x" if not ok else "." for ok in outcomes).split(".") if run
    ]
    assert max(runs) >= 15, "bad states lose frames in bursts"
    odd = LinkFaults(ChannelFaults(duplicate=0.5, reorder=0.5, jitter_ms=5), 3, "n3")
    times = [odd.deliveries(10, 0x123) for _ in range(1000)]
    assert odd.duplicated > 400 and odd.reordered > 400
    assert all(all(10 <= t <= 10 + 5 + 25 + 6 for t in ts) for ts in times)


def test_the_same_frames_are_lost_however_senders_interleave():
    """A rehearsal's receiver is offered the frames of its senders in another order
    than the in-process run's: the k-th frame of each id must meet the same fate."""
    ids = [0x100 + sender for sender in range(8)] * 50
    one, other = (LinkFaults(ChannelFaults(loss=0.3), 7, 42) for _ in range(2))
    fate_one = {}
    for k, can_id in enumerate(ids):
        fate_one.setdefault(can_id, []).append(bool(one.deliveries(k, can_id)))
    fate_other = {}
    for k, can_id in enumerate(sorted(ids)):
        fate_other.setdefault(can_id, []).append(bool(other.deliveries(k, can_id)))
    assert fate_one == fate_other and one.lost == other.lost > 0
    elsewhere = LinkFaults(ChannelFaults(loss=0.3), 7, 43)
    assert [bool(elsewhere.deliveries(0, 0x100)) for _ in range(50)] != fate_one[0x100]


def test_the_same_frames_are_lost_as_in_the_first_layout():
    """A frame's fate is keyed on its id as wsan-nav 1 wrote it (15 sender bits), so a
    seed's lossy run stays the same run: the fates of the UGV's, a node's and a SIM
    frame, pinned from the code of that layout."""
    link = LinkFaults(ChannelFaults(loss=0.5), 7, "n1")
    ids = [CODEC.frame_id("UGV_OFF", UGV_ID), CODEC.frame_id("LEVEL", 5)]
    ids.append(CODEC.frame_id("SIM_RANGE", SIM_SENDER))
    fates = "".join(str(len(link.deliveries(0, ids[i % 3]))) for i in range(48))
    assert fates == "110000001010100011110100101110110000011110101011"


def test_a_loss_probability_above_one_is_refused():
    with pytest.raises(ValueError):
        ChannelFaults(loss=1.5)


@pytest.mark.parametrize("loss, burst", [(0.1, None), (0.2, None), (0.0, (0.05, 0.3))])
def test_hardened_levels_converge_under_loss_where_the_paper_does_not(loss, burst):
    faults = ChannelFaults(
        loss=loss, **({"burst_enter": burst[0], "burst_exit": burst[1]} if burst else {})
    )
    paper_ok = 0
    for seed in range(4):
        deployment = random_deployment(80, 400, 300, density=10, seed=seed, resample=True)
        hardened = run_levels(
            deployment, resolve_bus_config(), "sched", seed, faults=faults, hardened=True
        )
        assert hardened.levels == _surviving_reference(deployment, set()), seed
        paper = run_levels(deployment, resolve_bus_config(), "sched", seed, faults=faults)
        paper_ok += paper.levels == _surviving_reference(deployment, set())
    assert paper_ok < 4, "without soft state, lost frames leave wrong levels"


def test_hardened_levels_reconverge_after_crash_removal_and_reboot():
    deployment = random_deployment(100, 400, 300, density=10, seed=5, resample=True)
    faults = [
        parse_fault("crash:random5%@400ms"),
        parse_fault("remove:3@600ms"),
        parse_fault("reboot:11@900ms"),
    ]
    result = run_levels(
        deployment,
        resolve_bus_config(),
        "sched",
        5,
        node_faults=faults,
        faults=ChannelFaults(loss=0.05),
        hardened=True,
    )
    applied = result.faults["applied"]
    down = {e["node"] for e in applied if e["kind"] != "reboot"} - {11}
    assert len(applied) == 7 and result.levels_match_bfs
    expected = _surviving_reference(deployment, down)
    assert [lvl for n, lvl in enumerate(result.levels) if n not in down] == [
        lvl for n, lvl in enumerate(expected) if n not in down
    ]
    # the paper's protocol keeps stale levels (and a rebooted node never relearns)
    paper = run_levels(deployment, resolve_bus_config(), "sched", 5, node_faults=faults)
    assert not paper.levels_match_bfs


def test_navigation_survives_loss_and_a_failing_triplet():
    faults = ChannelFaults(loss=0.1)
    plan = [parse_fault("crash:B@step20"), parse_fault("crash:random5%@step20")]
    reached = {"hardened": 0, "paper": 0}
    for seed in range(8):
        deployment = random_deployment(100, 400, 300, density=10, seed=seed, resample=True)
        hardened = run_navigation(
            deployment,
            resolve_bus_config(),
            "sched",
            seed,
            faults=faults,
            node_faults=plan,
            hardened=True,
        )
        assert hardened.faults["applied"][0]["kind"] == "crash"
        reached["hardened"] += hardened.reached
        paper = run_navigation(
            deployment, resolve_bus_config(), "sched", seed, faults=faults, node_faults=plan
        )
        reached["paper"] += paper.reached
    assert reached["hardened"] == 8
    assert reached["paper"] < 8


def test_a_cut_off_target_ends_with_a_clear_outcome():
    deployment = random_deployment(80, 400, 300, density=10, seed=2, resample=True)
    target = deployment.targets[0]
    result = run_navigation(
        deployment,
        resolve_bus_config(),
        "sched",
        2,
        hardened=True,
        node_faults=[parse_fault(f"remove:{target}@step5")],
    )
    assert not result.reached and result.outcome == "unreachable"


def _deliver(node, hal, at_ms, name, sender, **signals):
    hal.now = at_ms
    hal.inbox.append(CODEC.encode(name, sender, **signals))
    node.loop()


def test_reflood_forgets_a_dead_neighbour_long_before_it_expires():
    hal = _ClockHal()
    node = NodeFirmware(5, False, hal, CODEC, NodeConfig(hardened=True))
    node.setup()
    _deliver(node, hal, 10, "LEVEL", 7, Level=2)  # 7 will die
    _deliver(node, hal, 12, "LEVEL", 8, Level=3)
    assert node.level == 3
    _deliver(node, hal, 100, "REFLOOD", UGV_ID, Epoch=4)
    assert [d.name for d in hal.sent].count("REFLOOD") == 1  # passed on once
    _deliver(node, hal, 110, "LEVEL", 8, Level=3)  # 8 is alive and re-advertises
    _deliver(node, hal, 120, "REFLOOD", 8, Epoch=4)  # the flood coming back: no echo
    assert node.dropped["rate_limited"] == 0 and node.frames_ignored == 1
    hal.now = 100 + node.config.reflood_window_ms
    node.loop()
    assert node.level == 4  # 7's level is forgotten: expiry alone would take 1,200 ms
    assert [d.signals["Level"] for d in hal.sent if d.name == "LEVEL"][-1] == 4
    _deliver(node, hal, 300, "REFLOOD", 9, Epoch=5)  # a new epoch too soon: bounded
    assert node.dropped["rate_limited"] == 1
    assert [d.name for d in hal.sent].count("REFLOOD") == 1


def test_paper_nodes_ignore_a_reflood():
    hal = _ClockHal()
    node = NodeFirmware(5, False, hal, CODEC, NodeConfig())
    node.setup()
    _deliver(node, hal, 10, "LEVEL", 7, Level=2)
    _deliver(node, hal, 100, "REFLOOD", UGV_ID, Epoch=0)
    assert node.frames_ignored == 1 and not hal.sent[1:] and node.level == 3


def test_a_jammed_ugv_asks_for_a_reflood_and_gets_going_sooner(monkeypatch):
    # C dies; in the next phase B finds no lower neighbour: the paper's "jammed" UGV
    # (seed 12: found by trying seeds; with separate jitter streams seed 3 no longer jams)
    deployment = random_deployment(100, 400, 300, density=10, seed=12, resample=True)

    def mission():
        return run_navigation(
            deployment,
            resolve_bus_config(),
            "sched",
            12,
            hardened=True,
            node_faults=[parse_fault("crash:C@step10")],
        )

    asked = mission()
    assert asked.reached and "recovery:jammed" in [t["end"] for t in asked.triplets]
    assert asked.frames_by_type["REFLOOD"] >= deployment.n // 2  # it went across the field
    monkeypatch.setattr(UgvController, "request_reflood", lambda self: None)
    waited = mission()
    assert waited.reached and "REFLOOD" not in waited.frames_by_type
    assert asked.mission_ms < waited.mission_ms - 300


def _flood(bus_config, sender, count):
    rogue = bus_config.open()
    # high priority (the second-highest id type), valid, addressed to somebody else
    frame = CODEC.encode("NB_ACTUATE", sender, Dest=32000, Frequency=0, Phase=0)
    for _ in range(count):
        rogue.send(can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=True))
    return rogue


def test_rate_limit_stops_a_babbling_node():
    drops = {}
    for hardened in (False, True):
        deployment = random_deployment(40, 300, 200, density=10, seed=1, resample=True)
        config = resolve_bus_config()
        from wsan_nav.tools.levels import assign_levels
        from wsan_nav.tools.network import build_network, default_node_config

        network = build_network(
            deployment, config, "sched", 1, default_node_config(deployment, "sched", 1, hardened)
        )
        babbler = next(iter(deployment.graph.adj[0]))
        rogue = _flood(config, babbler, 500)
        try:
            assign_levels(network)
        finally:
            rogue.shutdown()
            network.shutdown()
        drops[hardened] = network.nodes[0].dropped["rate_limited"]
    assert drops[False] == 0 and drops[True] >= 400


class _ClockHal(ListHal):
    """A ``ListHal`` that keeps what was sent decoded."""

    def send(self, frame):
        self.sent.append(CODEC.decode(frame))


def _random_frames(rng, count, sender_pool):
    known = [m.frame_id for m in CODEC.database.messages]
    frames = []
    for _ in range(count):
        if rng.random() < 0.6:  # a known type: the decoder and handlers get exercised
            can_id = rng.choice(known) | rng.choice(sender_pool)
            length = CODEC.database.get_message_by_frame_id(can_id).length
            size = length if rng.random() < 0.8 else rng.randrange(9)
        else:
            can_id, size = rng.randrange(1 << 29), rng.randrange(9)
        frames.append(
            Frame(can_id, bytes(rng.randrange(256) for _ in range(size)), rng.random() < 0.95)
        )
    return frames


@pytest.mark.parametrize("hardened", [False, True])
def test_fuzz_node_firmware_accounts_for_every_frame(hardened):
    rng = random.Random(7 + hardened)
    frames = _random_frames(rng, 12_000, [0, 1, 2, 5, 9, UGV_ID])
    hal = ListHal(frames, tick_ms=1)
    node = NodeFirmware(5, False, hal, CODEC, NodeConfig(hardened=hardened, rate_per_s=1e9))
    node.setup()
    while hal.inbox:
        node.loop()
    for _ in range(10):
        node.loop()
    assert node.frames_received == 12_000
    assert node.frames_handled + node.frames_ignored + sum(node.dropped.values()) == 12_000
    assert node.frames_handled > 100 and sum(node.dropped.values()) > 1000


def test_fuzz_ugv_controller_accounts_for_every_frame():
    rng = random.Random(11)
    net = ListHal(_random_frames(rng, 6_000, [1, 2, 3, UGV_ID]), tick_ms=1)
    internal = ListHal(_random_frames(rng, 6_000, [0, 1, 2]), tick_ms=1)
    controller = UgvController(net, internal, CODEC, ControllerConfig(hardened=True))
    controller.setup()
    while net.inbox or internal.inbox:
        controller.loop()
    assert controller.frames_received == 12_000
    total = controller.frames_handled + controller.frames_ignored + sum(controller.dropped.values())
    assert total == 12_000


def test_faults_are_in_the_trace_and_the_scenario(tmp_path, capsys):
    trace, scenario = tmp_path / "f.log", tmp_path / "f.json"
    argv = ["navigate", "--nodes", "80", "--area", "400x300", "--resample", "--hardened"]
    argv += ["--loss", "0.05", "--fail", "crash:B@step10", "--json"]
    status, _, err = run_main([*argv, "--trace", trace, "--scenario-out", scenario], capsys)
    assert status == 0, err
    document = json.loads(scenario.read_text())
    assert document["faults"]["channel"]["loss"] == 0.05
    assert document["faults"]["applied"][0]["kind"] == "crash"
    sim_event = Codec().frame_id("SIM_EVENT", SIM_SENDER)  # simulation frames' sender
    assert f" {LOG_NAMES['sim']} {sim_event:08X}#" in trace.read_text()
    status, out, _ = run_main(["trace", "verify", trace, "--scenario", scenario], capsys)
    assert status == 3 and " 0 failed" in out, out  # no FAIL; a lossy run's actuators unchecked


@pytest.mark.parametrize(
    "spec", ["crash:17", "explode:3@5ms", "crash:random0%@5ms", "crash:Q@step3"]
)
def test_bad_fault_specs_are_one_line_errors(spec, capsys):
    status, _, err = run_main(["levels", "--nodes", "20", "--fail", spec], capsys)
    assert status == 2 and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize(
    "spec", ["crash:17@500ms", "remove:B@step40", "crash:random5%@step30", "reboot:12@0ms"]
)
def test_a_fault_reads_back_as_its_spec(spec):
    """Errors about a fault quote it as it was given."""
    assert str(parse_fault(spec)) == spec


def test_a_removed_node_never_comes_back_a_crashed_one_may():
    deployment = random_deployment(100, 400, 300, density=10, seed=5, resample=True)
    node = next(n for n in range(deployment.n) if n not in deployment.targets)
    outcomes = {}
    for kind in ("crash", "remove"):
        faults = [parse_fault(f"{kind}:{node}@300ms"), parse_fault(f"reboot:{node}@900ms")]
        result = run_levels(
            deployment, resolve_bus_config(), "sched", 5, node_faults=faults, hardened=True
        )
        outcomes[kind] = (
            [(e["kind"], e["node"]) for e in result.faults["applied"]],
            [f["kind"] for f in result.faults["pending"]],
            result.levels[node],
        )
    assert outcomes["crash"][:2] == ([("crash", node), ("reboot", node)], [])
    assert outcomes["crash"][2] == bfs_levels(deployment)[node]  # it relearned its level
    assert outcomes["remove"][:2] == ([("remove", node)], ["reboot"])  # never applied
