"""The ``Field`` of a view from the files that know where the devices stand: a run's
scenario (``--scenario-out``, for a trace) or a rehearsal's mission file (for a live
view, before any frame has been sent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wsan_nav.tools.files import read_json
from wsan_nav.tools.mission import Mission, load_mission
from wsan_nav.tools.security import with_sinkholes
from wsan_nav.tools.trace.verify.model import ScenarioError, load_scenario
from wsan_nav.tools.view.state import Field


class FieldError(ValueError):
    """A scenario or mission file a view cannot be drawn from (the message names it)."""


def field_of_scenario(path: str | Path) -> Field:
    """The field of a run's scenario file: positions, targets, attackers, and, if the
    run navigated, the UGV's start, step and listeners."""
    document = read_json(path, "scenario")  # InputError names the file
    try:
        scenario = load_scenario(document)
    except ScenarioError as error:
        raise FieldError(f"{path}: {error}") from None
    geometry, navigation = scenario.geometry, scenario.navigation or {}
    params = navigation.get("params", {})
    path_points = navigation.get("path") or []
    levels = [node.get("level") for node in scenario.nodes]
    attackers, attack_frames = {}, {}
    for attacker in scenario.attackers:
        key = attacker.node if attacker.node is not None else attacker.victim
        attackers[key] = attacker.kind
        if scenario.mode.delay_ms is not None:  # stamped when sent: told apart exactly
            attack_frames.update(dict.fromkeys(attacker.frames, key))
    return Field(
        positions=np.asarray(geometry.positions, dtype=float),
        field_nodes=scenario.field_nodes,
        rc=geometry.rc,
        width=float(scenario.document.get("width", geometry.positions[:, 0].max())),
        height=float(scenario.document.get("height", geometry.positions[:, 1].max())),
        targets=geometry.targets,
        attackers=attackers,
        start=tuple(path_points[0]) if path_points else None,
        step=float(params.get("step", 1.0)),
        listeners=int(params.get("listeners", 8)),
        bitrates=dict(scenario.mode.bitrates),
        attack_frames=attack_frames,
        max_level=max((level for level in levels if isinstance(level, int)), default=None),
        code_max=(1 << int(params.get("adc", {}).get("bits", 12))) - 1,
    )


def field_of_mission(path: str | Path) -> Field:
    """The field of a rehearsal's mission file (``wsan hil --mission-out``)."""
    try:
        mission = load_mission(path)
    except ValueError as error:
        raise FieldError(str(error)) from None
    return field_of(mission)


def field_of(mission: Mission) -> Field:
    """The field of a mission, sinkholes included, before any frame is sent."""
    deployment, sinkholes = with_sinkholes(mission.deployment, list(mission.attacks))
    n = mission.deployment.n
    attackers = {node: "sinkhole" for node in sinkholes}
    attackers.update(
        {attack.victim: attack.kind for attack in mission.attacks if attack.kind != "sinkhole"}
    )
    targets = frozenset(int(t) for t in mission.deployment.targets)
    depth = _hops(mission.deployment.graph, targets)  # the levels a flood gives
    return Field(
        positions=np.asarray(deployment.positions, dtype=float),
        field_nodes=n,
        rc=mission.deployment.rc,
        width=float(mission.deployment.width),
        height=float(mission.deployment.height),
        targets=targets,
        attackers=attackers,
        start=mission.params.start,  # None: chosen once the levels are known (start_at)
        step=float(mission.params.drive_step),
        listeners=int(mission.params.listeners),
        bitrates={c: rate for c, rate in mission.bitrates.to_json().items() if rate is not None},
        max_level=max(depth.values(), default=None),
        code_max=(1 << mission.params.adc.bits) - 1,
    )


def _hops(graph, targets: frozenset[int]) -> dict[int, int]:
    """Hop counts to the nearest target: the colour scale's top before any frame."""
    import networkx as nx

    return dict(nx.multi_source_dijkstra_path_length(graph, set(targets), weight=None))
