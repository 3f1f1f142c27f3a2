"""The mission file: a deployment, the seed and the UGV's parameters, as JSON.

It is a scenario file (``wsan navigate --deployment`` reads it too) with one more
key, ``mission``; every program of a rehearsal reads the same file.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.tools.levels import bfs_levels
from wsan_nav.tools.navigate import NavigationParams, default_start, run_navigation
from wsan_nav.ugv.adc import AdcSpec
from wsan_nav.ugv.plant.deployment import Deployment, DeploymentError, load_deployment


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
    """Write the mission file."""
    document = mission.deployment.to_json()
    params = asdict(mission.params)
    params["start"] = list(mission.start)
    document["mission"] = {"seed": mission.seed, "params": params}
    path = Path(path)
    path.write_text(json.dumps(document, indent=1))
    return path


def load_mission(path: str | Path) -> Mission:
    """Read a mission file (``DeploymentError`` if it is not one)."""
    deployment = load_deployment(path)
    document = json.loads(Path(path).read_text())
    try:
        entry = document["mission"]
        params = dict(entry["params"])
        params["adc"] = AdcSpec(**params["adc"])
        params["start"] = tuple(float(v) for v in params["start"])
        return Mission(deployment, int(entry["seed"]), NavigationParams(**params))
    except (KeyError, TypeError, ValueError) as error:
        raise DeploymentError(f"{path}: not a mission file ({error})") from None


SCENARIO_SUMMARY = ("reached", "outcome", "phases", "steps", "distance", "shortest", "R", "target")


def rehearsal_scenario(mission: Mission, summary: dict) -> dict:
    """The scenario of a rehearsal's result (what ``wsan trace verify`` checks against)."""
    document = mission.deployment.to_json()
    for node, level in zip(document["nodes"], summary["levels"], strict=True):
        node["level"] = level
    params = mission.params
    document["navigation"] = {
        "params": {
            **asdict(params),
            "step": params.step or params.rho,
            "ra": params.ra or 2.0 * mission.deployment.rc,
        },
        "summary": {key: summary[key] for key in SCENARIO_SUMMARY},
        "path": summary["path"],
        "minima": summary["minima"],
        "triplets": summary["triplets"],
    }
    return document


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
