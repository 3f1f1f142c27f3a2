"""What a rehearsal reports: its scenario file, and its comparison with the same
mission run in-process (``wsan hil --check``). The mission file itself is
``tools/mission.py``'s."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.firmware.node import ALGORITHM_1
from wsan_nav.tools.faults import NodeFault
from wsan_nav.tools.mission import Mission, run_mission, ugv_config
from wsan_nav.tools.navigate import controller_limits
from wsan_nav.tools.scenario import header
from wsan_nav.tools.timing import WALL_CLOCK
from wsan_nav.ugv.adc import frames_per_set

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
    "lemma1_field_violations",
    "lemma1_field_checked",
    "phases_not_fully_on",
)


def rehearsal_scenario(mission: Mission, summary: dict) -> dict:
    """The scenario of a rehearsal's result (what ``wsan trace verify`` checks against):
    the mission's field, each node's level and frames from its program's report, the
    controller's and the ADC's frames, on the wall clock (no delivery bound)."""
    document = {**header(), **mission.deployment.to_json()}
    reports = summary["reports"]
    by_node = {
        int(node): entry
        for name, report in reports.items()
        if report.get("program") == "nodes"
        for node, entry in report["nodes"].items()
    }
    rows = zip(document["nodes"], summary["levels"], summary["final_levels"], strict=True)
    for node, level, final in rows:
        entry = by_node[node["id"]]
        node.update(level=level, final_level=final, sent=entry["sent_by_type"])
        node["broadcasts"] = sum(entry["sent_by_type"].get(name, 0) for name in ALGORITHM_1)
        if entry.get("advertised") is not None:
            node["advertised"] = entry["advertised"]
    document["mode"] = {"runtime": "rehearsal", "hardened": mission.hardened, "auth": mission.auth}
    document["mode"].update(delay_ms=None, rehearsal=True)
    document["attackers"] = reports.get("attackers", {}).get("attackers", [])
    document["faults"] = {
        "channel": mission.channel.to_json(),
        "applied": summary["faults_applied"],
        "pending": summary["faults_pending"],
        **_link_counters(reports),
    }
    document["levels"] = {"levels_match_bfs": summary["levels_match_bfs"], "finished": True}
    params = mission.params
    controller = ugv_config(mission, WALL_CLOCK)
    document["navigation"] = {
        "params": {
            **asdict(params),
            "step": params.drive_step,
            "ra": params.ra or 2.0 * mission.deployment.rc,
            "tolerance": params.tolerance or params.rho / 100,
            "controller": controller_limits(controller),
        },
        "summary": _rehearsal_summary(mission, summary, by_node),
        "path": summary["path"],
        "minima": summary["minima"],
        "triplets": summary["triplets"],
        "ugv_sent": reports["ugv"]["frames_sent"],
        "adc_frames": reports["plant"]["adc_sets"] * frames_per_set(params.listeners),
    }
    return document


def _rehearsal_summary(mission: Mission, summary: dict, by_node: dict[int, dict]) -> dict:
    """The navigation summary of a rehearsal, as ``wsan navigate`` reports its own."""
    reports, params = summary["reports"], mission.params
    frames: Counter[str] = Counter()
    for entry in by_node.values():
        frames.update(entry["sent_by_type"])
    frames.update(reports["ugv"]["frames_sent"])
    frames["ADC_SAMPLE"] += reports["plant"]["adc_sets"] * frames_per_set(params.listeners)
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
        "never_applied": [_fault_text(entry) for entry in summary["faults_pending"]],
    }


def _link_counters(reports: dict[str, dict]) -> dict[str, int]:
    """What the channel faults did, summed over every program that has receivers."""
    keys = ("deliveries_lost", "deliveries_duplicated", "deliveries_reordered")
    keys += ("frames_missed_while_down",)
    return {key: sum(report.get(key, 0) for report in reports.values()) for key in keys}


def _fault_text(entry: dict) -> str:
    return str(NodeFault(**entry))


def compare_in_process(mission: Mission, summary: dict) -> dict[str, str]:
    """Run the same mission in one process (cooperative scheduler, same mode, faults
    and attacks) and compare it with a rehearsal's ``summary``: its levels at the end
    of Algorithm 1, triplets, path, outcome and the node faults applied. What differs,
    by aspect (empty when they are equal); ``expected_differences`` says which may."""
    reference = run_mission(mission, resolve_bus_config())
    applied = [(f["kind"], f["node"]) for f in reference.faults.get("applied", [])]
    aspects = {
        "levels": (summary["levels"], reference.levels.levels, "node"),
        "triplets": (summary["triplets"], reference.triplets, "phase"),
        "path": (summary["path"], [list(point) for point in reference.path], "step"),
        "outcome": ([summary["outcome"]], [reference.outcome], "outcome"),
        "faults": (
            [(f["kind"], f["node"]) for f in summary.get("faults_applied", [])],
            applied,
            "fault",
        ),
    }
    differences = {}
    for aspect, (rehearsed, in_process, unit) in aspects.items():
        detail = first_difference(rehearsed, in_process, unit)
        if detail is not None:
            differences[aspect] = detail
    return differences


_EVERYTHING = ("levels", "triplets", "path", "outcome", "faults")


def expected_differences(mission: Mission) -> dict[str, str]:
    """Aspects in which a rehearsal of ``mission`` may differ from the in-process run,
    and why: what depends on time, which the wall clock and the emulated clock
    measure differently. Every other difference is a fault of the rehearsal."""
    expected: dict[str, str] = {}

    def may_differ(aspects: tuple[str, ...], reason: str) -> None:
        for aspect in aspects:
            expected.setdefault(aspect, reason)

    if mission.params.adc.noise_lsb > 0:
        may_differ(
            ("triplets", "path", "outcome", "faults"),
            "ADC noise is drawn per sample set, and the plant samples on the wall clock",
        )
    if mission.channel.burst_enter > 0:
        may_differ(_EVERYTHING, "a loss burst follows the order in which frames reach a receiver")
    if any(fault.at_ms is not None for fault in mission.faults):
        may_differ(_EVERYTHING, "a fault at a time meets the mission at another point")
    if mission.attacks:
        kinds = ", ".join(sorted({attack.kind for attack in mission.attacks}))
        may_differ(_EVERYTHING, f"attackers ({kinds}) act on their own timers")
    return expected


def first_difference(rehearsed: list, in_process: list, unit: str) -> str | None:
    """Where two sequences first differ, in words (None if they are equal)."""
    if rehearsed == in_process:
        return None
    for index, (one, other) in enumerate(zip(rehearsed, in_process, strict=False)):
        if one != other:
            return f"{unit} {index}: rehearsal {one}, in-process {other}"
    return f"rehearsal has {len(rehearsed)} entries, in-process {len(in_process)}"
