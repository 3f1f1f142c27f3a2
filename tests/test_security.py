"""Security: a sinkhole drags the UGV; a replayer keeps a dead node alive; the
authenticated mode (truncated MAC + freshness) stops both, in every run."""

from __future__ import annotations

import json

import pytest

from tests.conftest import ListHal
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.tools.faults import parse_fault
from wsan_nav.tools.levels import bfs_levels, run_levels
from wsan_nav.tools.navigate import run_navigation
from wsan_nav.tools.security import parse_attack
from wsan_nav.ugv.plant.deployment import random_deployment


@pytest.mark.parametrize("seed", range(3))
def test_sinkhole_drags_the_ugv_unless_levels_are_authenticated(seed):
    deployment = random_deployment(100, 400, 300, density=10, seed=seed, resample=True)
    attack = [parse_attack("sinkhole@200,150")]
    paper = run_navigation(deployment, resolve_bus_config(), "sched", seed, attacks=attack)
    assert paper.hijacked and paper.target not in deployment.targets
    assert paper.outcome == "hijacked" and not paper.reached  # never "reached" an attacker
    assert not paper.levels.levels_match_bfs
    secure = run_navigation(
        deployment, resolve_bus_config(), "sched", seed, attacks=attack, auth=True
    )
    assert secure.reached and not secure.hijacked and secure.target in deployment.targets
    assert secure.levels.levels_match_bfs
    assert secure.levels.dropped["bad_mac"] > 0 and secure.levels.dropped["unauthenticated"] > 0


def _critical_node(deployment):
    """A node whose death changes other nodes' levels (from geometry, in the test)."""
    before = bfs_levels(deployment)
    for node in sorted(before, key=before.get):
        if node in deployment.targets:
            continue
        graph = deployment.graph.copy()
        graph.remove_node(node)
        after = bfs_levels(deployment, graph)
        if any(after.get(n) != before[n] for n in before if n != node):
            return node
    pytest.skip("no critical node in this field")


@pytest.mark.parametrize("seed", range(3))
def test_replayed_frames_keep_a_dead_node_alive_unless_authenticated(seed):
    deployment = random_deployment(100, 400, 300, density=10, seed=seed, resample=True)
    victim = _critical_node(deployment)
    kwargs = {
        "hardened": True,
        "attacks": [parse_attack(f"replay:{victim}")],
        "node_faults": [parse_fault(f"crash:{victim}@1500ms")],
    }
    honest = run_levels(
        deployment,
        resolve_bus_config(),
        "sched",
        seed,
        hardened=True,
        node_faults=kwargs["node_faults"],
    )
    assert honest.levels_match_bfs  # without the attacker, soft state forgets the dead node
    attacked = run_levels(deployment, resolve_bus_config(), "sched", seed, **kwargs)
    assert not attacked.levels_match_bfs
    secure = run_levels(deployment, resolve_bus_config(), "sched", seed, auth=True, **kwargs)
    assert secure.levels_match_bfs and secure.dropped["stale"] > 0


def test_spoofed_level_frames_mislead_the_paper_protocol_only():
    deployment = random_deployment(100, 400, 300, density=10, seed=1, resample=True)
    attack = [parse_attack("spoof:5")]
    paper = run_levels(deployment, resolve_bus_config(), "sched", 1, attacks=attack)
    assert not paper.levels_match_bfs and paper.dropped["wrong_length"] > 0
    healed = run_levels(deployment, resolve_bus_config(), "sched", 1, attacks=attack, hardened=True)
    assert healed.levels_match_bfs  # soft state: the real owners' refreshes win afterwards
    secure = run_levels(deployment, resolve_bus_config(), "sched", 1, attacks=attack, auth=True)
    assert secure.levels_match_bfs and secure.dropped["unauthenticated"] > 0


def test_a_frame_claiming_to_be_from_the_receiver_itself():
    from wsan_nav.firmware.frames import Codec
    from wsan_nav.firmware.node import NodeConfig, NodeFirmware

    codec = Codec()

    for hardened, expected in ((False, 1), (True, 65535)):
        hal = ListHal([codec.encode("LEVEL", 4, Level=0)])
        node = NodeFirmware(4, False, hal, codec, NodeConfig(hardened=hardened))
        node.setup()
        node.loop()
        assert node.level == expected
        assert node.dropped["spoofed_self"] == (1 if hardened else 0)


def test_a_hijacked_mission_prints_hijacked_and_exits_non_zero(capsys):
    from wsan_nav.tools.cli import main

    args = ["navigate", "--nodes", "100", "--area", "400x300", "--seed", "0", "--resample"]
    assert main([*args, "--attack", "sinkhole@200,150"]) == 1
    out = capsys.readouterr().out
    assert "outcome           hijacked (B = node 100, an attacker, not a target)" in out
    assert "reached" not in out.split("outcome", 1)[1].splitlines()[0]
    assert main([*args, "--attack", "sinkhole@200,150", "--auth"]) == 0


def test_an_attacked_run_saves_plots_and_verifies(tmp_path, capsys):
    from wsan_nav.tools.cli import main

    files = {name: tmp_path / name for name in ("run.log", "run.json", "run.png")}
    args = ["navigate", "--nodes", "100", "--area", "400x300", "--seed", "0", "--resample"]
    status = main(
        [*args, "--attack", "sinkhole@200,150", "--trace", str(files["run.log"])]
        + ["--scenario-out", str(files["run.json"]), "--plot", str(files["run.png"])]
    )
    assert status == 1 and "hijacked" in capsys.readouterr().out
    assert files["run.png"].read_bytes()[:4] == b"\x89PNG"
    attackers = json.loads(files["run.json"].read_text())["attackers"]
    assert [row["kind"] for row in attackers] == ["sinkhole"] and attackers[0]["id"] == 100
    verify = ["trace", "verify", str(files["run.log"]), "--scenario", str(files["run.json"])]
    assert main(verify) == 3  # no FAIL; not in full: an attacked run's actuators are unchecked
    assert "WARN  levels equal BFS" in capsys.readouterr().out
