"""What a rehearsal reports: its scenario file, and its comparison with the same
mission run in-process (``wsan hil --check``). The mission file itself is
``tools/mission.py``'s."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.firmware.node import ALGORITHM_1
from wsan_nav.tools.mission import Mission, run_mission
from wsan_nav.tools.navigate import controller_config, controller_limits
from wsan_nav.tools.provenance import provenance
from wsan_nav.tools.scenario import FORMAT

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
    reference = run_mission(mission, resolve_bus_config())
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
