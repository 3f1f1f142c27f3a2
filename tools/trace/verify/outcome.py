"""How the mission ended, derived from the UGV's own frames (never from the summary):
the last thing the controller did tells which decision ended it."""

from __future__ import annotations

import math

from wsan_nav.dbc import UGV_ID, UNASSIGNED_LEVEL
from wsan_nav.dbc.protocol import meaning
from wsan_nav.tools.trace.verify.checks import Check, check
from wsan_nav.tools.trace.verify.navigation import RECOVERY, Navigation, Phase

_UGV_NETWORK = frozenset({"UGV_REQUEST", "UGV_NB_ON", "UGV_OFF", "REFLOOD"})


def last_ugv_frame(nav: Navigation) -> str | None:
    """The name of the last frame the controller sent (None: it sent nothing); frames
    an attacker sent under the UGV's id are not its, and nor is a decision the UGV's
    ``UGV_OFF`` of an earlier phase, sent again once the mission was over."""
    forged = {event.line for event in nav.events if event.hostile}
    last_phase = nav.phases[-1].number if nav.phases else None
    for record in reversed(nav.records):
        if record.line in forged:
            continue
        name = meaning(record.name)
        if name == "UGV_OFF" and record.signals["Phase"] != last_phase:
            continue
        if name == "MOVE_CMD" or (name in _UGV_NETWORK and record.sender == UGV_ID):
            return name
    return None


def derive(nav: Navigation) -> tuple[set[str], set[int]]:
    """The outcomes the trace allows, and the targets B may be for reached/hijacked."""
    last = last_ugv_frame(nav)
    if last is None or not nav.phases:
        return {"unfinished"}, set()
    phase = nav.phases[-1]
    lossy = nav.scenario.mode.lossy
    if last == "UGV_REQUEST":
        return _after_request(nav, phase, lossy)
    if last == "UGV_NB_ON":
        return ({"b_silent"} if len(phase.nb_on) >= _retries(nav) else {"unfinished"}), set()
    if last == "UGV_OFF" and phase.silenced and not phase.offs:
        return {"b_silent"}, set()  # the UGV switched the silent B off and gave up
    if last == "UGV_OFF":
        return _after_off(nav, phase), set()
    return {"unfinished"}, set()


def _retries(nav: Navigation) -> int:
    return int(nav.params.get("controller", {}).get("retries", 3))


def _after_request(nav: Navigation, phase: Phase, lossy: bool) -> tuple[set[str], set[int]]:
    replies = phase.replies
    known = {n: e for n, e in replies.items() if e.signals["Level"] != UNASSIGNED_LEVEL}
    possible: set[str] = set()
    if not replies or lossy:
        if len(phase.requests) >= _retries(nav):
            possible |= _nobody(nav, phase)
    if (replies and not known) or (lossy and replies):
        possible.add("unreachable")
    if not known:
        return possible or {"unfinished"}, set()
    lowest = min(e.signals["Level"] for e in known.values())
    claiming = {
        n
        for n, e in known.items()
        if e.signals["IsTarget"] and (lossy or e.signals["Level"] == lowest)
    }
    targets = nav.scenario.geometry.targets
    if claiming & targets:
        possible.add("reached")
    if claiming - targets:
        possible.add("hijacked")
    if not claiming or lossy:
        possible.add("stuck")
    return possible, claiming


def _nobody(nav: Navigation, phase: Phase) -> set[str]:
    """No reply: were there live nodes within r_c to give one?"""
    request = phase.requests[-1]
    point = nav.pose.at(request.line)
    if point is None:
        return {"no_reply", "no_nodes_in_range"}
    geometry = nav.scenario.geometry
    down = nav.faults.down_at(request.line)
    near = geometry.in_range(point, lambda node: node not in down)
    edge = geometry.rc * (1 - 1e-9)
    inner = [n for n in near if math.dist(geometry.positions[n], point) <= edge]
    if inner:
        return {"no_reply"}
    return {"no_nodes_in_range", "no_reply"} if near else {"no_nodes_in_range"}


def _after_off(nav: Navigation, phase: Phase) -> set[str]:
    reason = phase.offs[-1].signals["Reason"] if phase.offs else None
    triplet = phase.triplet
    single = nav.params.get("beacon") == "single"
    if reason == RECOVERY:
        jammed = triplet is not None and triplet[2] is None and not single
        return {"jammed"} if jammed else {"no_signal"}
    limit = int(nav.params.get("controller", {}).get("max_phases", 500))
    recorded = sum(1 for p in nav.phases if p.triplet is not None)
    return {"phase_limit"} if recorded >= limit else {"unfinished"}


def outcome(nav: Navigation) -> Check:
    """The summary's outcome, reached flag and target, against what the trace allows."""
    possible, targets = derive(nav)
    claimed, summary = nav.summary.get("outcome"), nav.summary
    faults = []
    if claimed not in possible:
        faults.append(f"reported {claimed}, the trace shows {' or '.join(sorted(possible))}")
    if bool(summary.get("reached")) != (claimed == "reached"):
        faults.append(f"reached {summary.get('reached')} with outcome {claimed}")
    if claimed in ("reached", "hijacked") and summary.get("target") not in targets:
        faults.append(f"target {summary.get('target')} is not one that answered as a target")
    if claimed in ("reached", "hijacked"):
        claimed = f"{claimed} ({summary.get('target')})"
    return check("outcome as reported", faults, f"{claimed}, re-derived from the UGV's frames")
