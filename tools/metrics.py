"""The results of a mission, computed one way for every way of running it (in process,
rehearsal): the UGV's path length d, the piecewise-straight d* through the local
minima, R = d / d*, Lemma 1 at every minimum, and the phases as rows.

``trace verify`` recomputes the same from the trace alone, on purpose apart: it is the
independent check of these numbers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from wsan_nav.ugv.controller.controller import PhaseRecord
from wsan_nav.ugv.plant.deployment import Deployment
from wsan_nav.ugv.plant.physics import potential_minimum
from wsan_nav.ugv.plant.world import on_at


@dataclass(frozen=True)
class PathMetrics:
    """d, d*, R and the minima of one mission, with Lemma 1 checked twice at each: at
    the UGV's stop (a property of the controller) and at the continuous minimum of the
    field the actuators really made (the lemma itself: phases whose triplet was not
    exactly on are counted apart)."""

    distance: float
    shortest: float
    minima: list[dict]
    lemma1_violations: int  # stops beyond r_c of a member
    field_violations: int = 0  # continuous minima beyond r_c of a member
    field_checked: int = 0  # minima whose members were exactly the actuators on
    not_fully_on: int = 0  # minima with a member off, or another actuator on

    @property
    def R(self) -> float | None:  # noqa: N802 - the paper's name
        return self.distance / self.shortest if self.shortest > 0 else None


@dataclass(frozen=True)
class Field:
    """What the continuous minimum needs: the actuators' switch log (ms, node, frequency
    or None), the UGV's frequencies (A's, B's, C's), the path-loss exponent, the beacon."""

    log: list[tuple[int, int, int | None]]
    frequencies: tuple[int, int, int]
    m: float = 2.0
    beacon: str = "triplet"


def path_metrics(
    start: Sequence[float],
    path: list[tuple[float, float]],
    phases: Iterable[PhaseRecord],
    deployment: Deployment,
    field: Field | None = None,
) -> PathMetrics:
    """The metrics of a path walked from ``start`` through the phases' minima."""
    minima = phase_minima(phases, path, deployment, field)
    waypoints = [tuple(start)] + [(m["x"], m["y"]) for m in minima]
    checked = [m for m in minima if m.get("fully_on")]
    return PathMetrics(
        _length(path),
        _length(waypoints),
        minima,
        sum(not m["lemma1"] for m in minima),
        sum(not m["field_lemma1"] for m in checked),
        len(checked),
        sum(m.get("fully_on") is False for m in minima),
    )


def _length(points: Sequence[Sequence[float]]) -> float:
    return sum(math.dist(p, q) for p, q in zip(points, points[1:], strict=False))


def phase_minima(
    phases: Iterable[PhaseRecord],
    path: list[tuple[float, float]],
    deployment: Deployment,
    field: Field | None = None,
) -> list[dict]:
    """Every phase's local minimum with its distances to A, B and C (Lemma 1: all
    within r_c) and, given the ``field``, the continuous minimum of the actuators that
    were on when the UGV stopped there."""
    positions, rc = deployment.positions, deployment.rc
    minima = []
    for record in phases:
        if record.step_at_minimum is None:
            continue
        point = np.array(path[record.step_at_minimum])
        distances = {
            role: float(np.linalg.norm(positions[node] - point))
            for role, node in (("A", record.a), ("B", record.b), ("C", record.c))
            if node is not None
        }
        roles = _ACTUATING[field.beacon if field else "triplet"]  # the lemma's members
        row = {
            "phase": record.phase,
            "step": record.step_at_minimum,
            "x": float(point[0]),
            "y": float(point[1]),
            "reason": record.end,
            "distances": distances,
            "lemma1": all(d <= rc * (1 + 1e-9) for r, d in distances.items() if r in roles),
        }
        if field is not None:
            row.update(_field_minimum(record, point, deployment, field))
        minima.append(row)
    return minima


#: the roles that actuate in each beacon mode (Lemma 1 at a stop is about them)
_ACTUATING = {"triplet": "ABC", "single": "B", "hop": "C"}


def actuating_members(record: PhaseRecord, frequencies: tuple[int, int, int], beacon: str):
    """node -> frequency of the phase's actuators as the beacon mode switches them on."""
    f_a, f_b, f_c = frequencies
    chosen = {
        "triplet": ((record.a, f_a), (record.b, f_b), (record.c, f_c)),
        "single": ((record.b, f_b),),
        "hop": ((record.c, f_c),),
    }[beacon]
    return {node: frequency for node, frequency in chosen if node is not None}


def _field_minimum(record: PhaseRecord, stop: np.ndarray, deployment: Deployment, field: Field):
    """Whether exactly the phase's members were on at the UGV's frequencies when it
    stopped, and if so where their potential is least and Lemma 1 there."""
    on = on_at(field.log, record.minimum_ms if record.minimum_ms is not None else -1)
    ours = {node: f for node, f in on.items() if f in field.frequencies}
    members = actuating_members(record, field.frequencies, field.beacon)
    if ours != members:
        return {"fully_on": False, "field_minimum": None, "field_lemma1": None}
    sources = deployment.positions[sorted(members)]
    point = potential_minimum(sources, field.m)
    reach = [float(np.linalg.norm(source - point)) for source in sources]
    return {
        "fully_on": True,
        "field_minimum": [float(point[0]), float(point[1])],
        "field_lemma1": all(d <= deployment.rc * (1 + 1e-9) for d in reach),
        "stop_to_minimum": float(np.linalg.norm(stop - point)),
    }


def triplet_rows(phases: Iterable[PhaseRecord]) -> list[dict]:
    """The phases as the scenario file's ``triplets``."""
    return [
        {
            "phase": r.phase,
            "A": r.a,
            "B": r.b,
            "C": r.c,
            "b_level": r.b_level,
            "steps": r.steps,
            "end": r.end,
        }
        for r in phases
    ]
