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


@dataclass(frozen=True)
class PathMetrics:
    """d, d*, R and the minima (Lemma 1 checked at each) of one mission."""

    distance: float
    shortest: float
    minima: list[dict]
    lemma1_violations: int

    @property
    def R(self) -> float | None:  # noqa: N802 - the paper's name
        return self.distance / self.shortest if self.shortest > 0 else None


def path_metrics(
    start: Sequence[float],
    path: list[tuple[float, float]],
    phases: Iterable[PhaseRecord],
    deployment: Deployment,
) -> PathMetrics:
    """The metrics of a path walked from ``start`` through the phases' minima."""
    minima, violations = phase_minima(phases, path, deployment)
    waypoints = [tuple(start)] + [(m["x"], m["y"]) for m in minima]
    return PathMetrics(_length(path), _length(waypoints), minima, violations)


def _length(points: Sequence[Sequence[float]]) -> float:
    return sum(math.dist(p, q) for p, q in zip(points, points[1:], strict=False))


def phase_minima(
    phases: Iterable[PhaseRecord], path: list[tuple[float, float]], deployment: Deployment
) -> tuple[list[dict], int]:
    """Every phase's local minimum with its distances to A, B and C (Lemma 1: all
    within r_c), and how many minima break Lemma 1."""
    positions, rc = deployment.positions, deployment.rc
    minima, violations = [], 0
    for record in phases:
        if record.step_at_minimum is None:
            continue
        point = np.array(path[record.step_at_minimum])
        distances = {
            role: float(np.linalg.norm(positions[node] - point))
            for role, node in (("A", record.a), ("B", record.b), ("C", record.c))
            if node is not None
        }
        ok = all(d <= rc * (1 + 1e-9) for d in distances.values())
        violations += not ok
        minima.append(
            {
                "phase": record.phase,
                "step": record.step_at_minimum,
                "x": float(point[0]),
                "y": float(point[1]),
                "reason": record.end,
                "distances": distances,
                "lemma1": ok,
            }
        )
    return minima, violations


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
