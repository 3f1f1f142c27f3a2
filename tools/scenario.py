"""Scenario files: the deployment plus what a run produced, as JSON."""

from __future__ import annotations

from typing import TYPE_CHECKING

from wsan_nav.ugv.plant.deployment import Deployment

if TYPE_CHECKING:
    from wsan_nav.tools.levels import LevelsResult
    from wsan_nav.tools.navigate import NavigationResult


def levels_scenario(deployment: Deployment, result: LevelsResult) -> dict:
    """The deployment with each node's final level and broadcast count."""
    document = deployment.to_json()
    for node, level, broadcasts in zip(
        document["nodes"], result.levels, result.node_broadcasts, strict=True
    ):
        node["level"] = level
        node["broadcasts"] = broadcasts
    document["levels"] = result.summary()
    if result.faults:
        document["faults"] = result.faults
    return document


def navigation_scenario(deployment: Deployment, result: NavigationResult) -> dict:
    """The levels scenario plus the UGV's parameters, true path, minima and triplets.

    Node levels and broadcast counts are those at the end of the mission."""
    document = levels_scenario(deployment, result.final_levels or result.levels)
    document["levels"] = result.levels.summary()
    document["navigation"] = {
        "params": result.params,
        "summary": result.summary(),
        "path": [list(point) for point in result.path],
        "minima": result.minima,
        "triplets": result.triplets,
    }
    if result.faults:
        document["faults"] = result.faults
    return document
