"""Scenario files: the deployment plus what a run produced, as JSON.

A scenario is what ``wsan trace verify`` checks a trace against, so it holds every
claim a run makes (levels, outcome, path, frames each device sent, faults applied,
attackers) next to the geometry the claims are checked with. ``wsan levels
--deployment`` and ``wsan navigate --deployment`` read one back as a deployment.

Per node: ``level`` at the end of Algorithm 1 (what ``levels.levels_match_bfs`` is
about), ``final_level`` at the end of the run, ``advertised`` (the level of its last
``LEVEL`` frame), ``broadcasts`` and ``sent`` (its frames by message name, over all
its reboots).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from wsan_nav.dbc import dbc_version
from wsan_nav.tools.provenance import provenance
from wsan_nav.ugv.plant.deployment import Deployment

if TYPE_CHECKING:
    from wsan_nav.tools.levels import LevelsResult
    from wsan_nav.tools.navigate import NavigationResult

#: version 3: the document names the DBC whose frame ids its trace carries ("dbc")
FORMAT = {"name": "wsan-nav scenario", "version": 3}


def header() -> dict:
    """What every scenario document starts with: its format, the DBC's ``VERSION`` (the
    frame-id layout of the run's trace) and where it came from."""
    return {"format": FORMAT, "dbc": dbc_version(), "provenance": provenance()}


def levels_scenario(
    deployment: Deployment, result: LevelsResult, final: LevelsResult | None = None
) -> dict:
    """The deployment with each node's levels and frames, the mode, the attackers,
    the faults and the levels summary (``final``: the state at the end of the run,
    when it differs from that at the end of Algorithm 1)."""
    final = final or result
    document = {**header(), **deployment.to_json()}
    rows = zip(
        document["nodes"],
        result.levels,
        final.levels,
        final.node_advertised,
        final.node_broadcasts,
        final.node_sent,
        strict=True,
    )
    for node, level, final_level, advertised, broadcasts, sent in rows:
        node.update(
            level=level,
            final_level=final_level,
            advertised=advertised,
            broadcasts=broadcasts,
            sent=sent,
        )
    document["mode"] = {"runtime": result.runtime, **result.mode}
    document["attackers"] = final.attackers
    document["faults"] = final.faults
    document["levels"] = result.summary()
    document["end_ms"] = final.clock_ms
    return document


def navigation_scenario(deployment: Deployment, result: NavigationResult) -> dict:
    """The levels scenario plus the UGV: its parameters, true path, minima, triplets,
    the frames the controller and the ADC sent, and the summary."""
    document = levels_scenario(deployment, result.levels, result.final_levels)
    document["faults"] = result.faults
    document["end_ms"] = result.end_ms
    document["navigation"] = {
        "params": result.params,
        "summary": result.summary(),
        "path": [list(point) for point in result.path],
        "minima": result.minima,
        "triplets": result.triplets,
        "ugv_sent": result.ugv_sent,
        "adc_frames": result.adc_frames,
    }
    if result.bus:  # bit-timed: each channel's load, and the frames never sent
        document["bus"] = result.bus
    return document
