"""The mission file: a deployment, the seed and the UGV's parameters, as JSON.

It is a scenario file (``wsan navigate --deployment`` reads it too) with one more
key, ``mission``; every program of a rehearsal reads the same file.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.firmware.node import ALGORITHM_1
from wsan_nav.tools.files import InputError, read_json, write_json
from wsan_nav.tools.levels import bfs_levels
from wsan_nav.tools.navigate import (
    NavigationParams,
    controller_config,
    controller_limits,
    default_start,
    run_navigation,
)
from wsan_nav.tools.provenance import provenance
from wsan_nav.tools.scenario import FORMAT
from wsan_nav.ugv.adc import AdcSpec, ParamError
from wsan_nav.ugv.plant.deployment import (
    Deployment,
    DeploymentError,
    check_seed,
    deployment_from_json,
)


@dataclass(frozen=True)
class Mission:
    """What every program of a rehearsal must agree on."""

    deployment: Deployment
    seed: int
    params: NavigationParams

    @property
    def start(self) -> tuple[float, float]:
        """The UGV's start (the mission file always has one)."""
        assert self.params.start is not None
        return self.params.start


def make_mission(deployment: Deployment, seed: int, params: NavigationParams) -> Mission:
    """A mission; without a given start, the one ``wsan navigate`` would choose."""
    if params.start is None:
        levels = bfs_levels(deployment)
        start = default_start(deployment, [levels.get(n) for n in range(deployment.n)])
        params = replace(params, start=start)
    return Mission(deployment, seed, params)


def write_mission(mission: Mission, path: str | Path) -> Path:
    """Write the mission file (atomically)."""
    document = mission.deployment.to_json()
    params = asdict(mission.params)
    params["start"] = list(mission.start)
    document["mission"] = {"seed": mission.seed, "params": params}
    write_json(path, document)
    return Path(path)


def load_mission(path: str | Path) -> Mission:
    """Read a mission file, checked exactly as the command line's options are (the
    deployment's checks, ``NavigationParams`` and ``check_against``), so that a bad
    value is refused before any program starts: ``DeploymentError`` naming the file
    and the key (``m.json: mission.params.adc.bits must be ...``)."""
    try:
        document = read_json(path, "mission file")
    except InputError as error:
        raise DeploymentError(str(error)) from None
    try:
        deployment = deployment_from_json(document)
        return Mission(deployment, *_mission_entry(document, deployment))
    except (DeploymentError, ParamError) as error:
        raise DeploymentError(f"{path}: {error}") from None


def _mission_entry(document: dict, deployment: Deployment) -> tuple[int, NavigationParams]:
    entry = _object(document.get("mission"), "mission")
    try:
        return check_seed(entry.get("seed")), _params(entry.get("params"), deployment)
    except ParamError as error:
        raise error.within("mission") from None


def _params(document: object, deployment: Deployment) -> NavigationParams:
    params = _keys_of(document, NavigationParams, "mission.params")
    adc = _keys_of(params["adc"], AdcSpec, "mission.params.adc")
    start = params["start"]
    try:
        try:
            spec = AdcSpec(**adc)
        except ParamError as error:
            raise error.within("adc") from None
        if start is None:
            raise ParamError("start", "is missing (a mission file always has one)")
        start = tuple(start) if isinstance(start, list) else start
        navigation = NavigationParams(**{**params, "adc": spec, "start": start})
        navigation.check_against(deployment)
    except ParamError as error:
        raise error.within("params") from None
    return navigation


def _object(value: object, key: str) -> dict:
    if not isinstance(value, dict):
        raise DeploymentError(f"not a mission file: '{key}' must be an object, got {value!r:.40}")
    return value


def _keys_of(value: object, kind: type, key: str) -> dict:
    """``value``, an object with exactly the fields of the dataclass ``kind``."""
    document = _object(value, key)
    expected = {f.name for f in fields(kind)}
    for problem, names in (
        ("lacks", expected - set(document)),
        ("has unknown", set(document) - expected),
    ):
        if names:
            raise DeploymentError(f"'{key}' {problem} keys: {', '.join(sorted(names))}")
    return document


SCENARIO_SUMMARY = (
    "reached",
    "outcome",
    "phases",
    "steps",
    "distance",
    "shortest",
    "R",
    "target",
    "lemma1_violations",
)


def rehearsal_scenario(mission: Mission, summary: dict) -> dict:
    """The scenario of a rehearsal's result (what ``wsan trace verify`` checks against):
    the mission's field, each node's level and frames from its program's report, the
    controller's and the ADC's frames, on the wall clock (no delivery bound)."""
    document = {"format": FORMAT, "provenance": provenance(), **mission.deployment.to_json()}
    reports = summary["reports"]
    by_node = {
        int(node): entry
        for name, report in reports.items()
        if report.get("program") == "nodes"
        for node, entry in report["nodes"].items()
    }
    for node, level in zip(document["nodes"], summary["levels"], strict=True):
        entry = by_node[node["id"]]
        node.update(level=level, final_level=level, sent=entry["sent_by_type"])
        node["broadcasts"] = sum(entry["sent_by_type"].get(name, 0) for name in ALGORITHM_1)
        if "advertised" in entry:
            node["advertised"] = entry["advertised"]
    document["mode"] = {"runtime": "rehearsal", "hardened": False, "auth": False}
    document["mode"].update(delay_ms=None, rehearsal=True)
    document["attackers"] = []
    document["faults"] = {"applied": [], "pending": []}
    document["levels"] = {"levels_match_bfs": summary["levels_match_bfs"], "finished": True}
    params = mission.params
    controller = controller_config(params, "threads", mission.seed)
    document["navigation"] = {
        "params": {
            **asdict(params),
            "step": params.step or params.rho,
            "ra": params.ra or 2.0 * mission.deployment.rc,
            "beacon": "single" if params.single_beacon else "triplet",
            "controller": controller_limits(controller),
        },
        "summary": _rehearsal_summary(mission, summary, by_node),
        "path": summary["path"],
        "minima": summary["minima"],
        "triplets": summary["triplets"],
        "ugv_sent": reports["ugv"]["frames_sent"],
        "adc_frames": reports["plant"]["adc_sets"] * (params.listeners + 1),
    }
    return document


def _rehearsal_summary(mission: Mission, summary: dict, by_node: dict[int, dict]) -> dict:
    """The navigation summary of a rehearsal, as ``wsan navigate`` reports its own."""
    reports, params = summary["reports"], mission.params
    frames: Counter[str] = Counter()
    for entry in by_node.values():
        frames.update(entry["sent_by_type"])
    frames.update(reports["ugv"]["frames_sent"])
    frames["ADC_SAMPLE"] += reports["plant"]["adc_sets"] * (params.listeners + 1)
    path, positions = summary["path"], mission.deployment.positions
    target = summary["target"]
    ends = (
        [positions[target]] if target is not None else positions[list(mission.deployment.targets)]
    )
    return {
        **{key: summary[key] for key in SCENARIO_SUMMARY},
        "hijacked": False,
        "start": list(path[0]),
        "end": list(path[-1]),
        "straight": min(math.dist(path[0], point) for point in ends),
        "frames": sum(frames.values()),
        "frames_by_type": dict(sorted(frames.items())),
        "levels_match_bfs": summary["levels_match_bfs"],
        "never_applied": [],
    }


def compare_in_process(mission: Mission, summary: dict) -> dict[str, str]:
    """Run the same mission in one process (cooperative scheduler) and compare its
    levels, triplets and path with a rehearsal's ``summary``: what differs, by aspect
    (empty when they are equal)."""
    reference = run_navigation(
        mission.deployment, resolve_bus_config(), "sched", mission.seed, mission.params
    )
    aspects = {
        "levels": (summary["levels"], reference.levels.levels, "node"),
        "triplets": (summary["triplets"], reference.triplets, "phase"),
        "path": (summary["path"], [list(point) for point in reference.path], "step"),
    }
    differences = {}
    for aspect, (rehearsed, in_process, unit) in aspects.items():
        detail = first_difference(rehearsed, in_process, unit)
        if detail is not None:
            differences[aspect] = detail
    return differences


def first_difference(rehearsed: list, in_process: list, unit: str) -> str | None:
    """Where two sequences first differ, in words (None if they are equal)."""
    if rehearsed == in_process:
        return None
    for index, (one, other) in enumerate(zip(rehearsed, in_process, strict=False)):
        if one != other:
            return f"{unit} {index}: rehearsal {one}, in-process {other}"
    return f"rehearsal has {len(rehearsed)} entries, in-process {len(in_process)}"
