"""Actuator physics (the paper's Eqs. 1-2) and the listener array's geometry."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wsan_nav.ugv.adc import HUGE, check_finite, check_int, check_magnitude


def check_physics(a: float, m: float, ra: float | None) -> None:
    """The amplitude ``a``, the path-loss exponent ``m`` (>= 1) and the actuation
    range ``ra`` (None: not chosen yet), or ``ParamError`` naming the bad one."""
    check_magnitude("a", a)
    check_finite("m", m, 1.0, HUGE)
    if ra is not None:
        check_magnitude("ra", ra)


@dataclass(frozen=True)
class ActuatorPhysics:
    """U_jk = a * sum over actuators i at frequency k of d_ij^-m, for d_ij <= r_a."""

    a: float
    m: float
    ra: float
    min_distance: float = 1e-6

    def __post_init__(self) -> None:
        check_physics(self.a, self.m, self.ra)

    def field(self, sources: np.ndarray, points: np.ndarray) -> np.ndarray:
        """The combined field of ``sources`` (k x 2) at each of ``points`` (L x 2)."""
        if len(sources) == 0:
            return np.zeros(len(points))
        distance = np.linalg.norm(points[:, None, :] - sources[None, :, :], axis=2)
        with np.errstate(over="ignore"):  # too strong for a float: infinity, which saturates
            strength = self.a * np.maximum(distance, self.min_distance) ** -self.m
        strength[distance > self.ra] = 0.0
        return strength.sum(axis=1)


@dataclass(frozen=True)
class ListenerArray:
    """One centre listener (index 0) and N listeners on a circle of radius rho.

    Listener j (1..N) sits at angle 2*pi*(j-1)/N in the UGV's frame, which is also
    the direction of a ``MOVE_CMD`` toward it.
    """

    count: int
    rho: float

    def __post_init__(self) -> None:
        check_int("listeners", self.count, 3, 64)
        check_magnitude("rho", self.rho)

    def offsets(self) -> np.ndarray:
        """Listener positions relative to the centre, (N+1) x 2."""
        angles = 2 * np.pi * np.arange(self.count) / self.count
        ring = self.rho * np.column_stack((np.cos(angles), np.sin(angles)))
        return np.vstack(([0.0, 0.0], ring))

    @staticmethod
    def direction(index: int, count: int) -> np.ndarray:
        """Unit vector toward listener ``index`` (1..count)."""
        angle = 2 * math.pi * (index - 1) / count
        return np.array([math.cos(angle), math.sin(angle)])


def potential_minimum(sources: np.ndarray, m: float, iterations: int = 10_000) -> np.ndarray:
    """The point where Eq. 3's potential sum_i d_i^m of ``sources`` (k x 2, one per
    frequency) is least: the continuous minimum Lemma 1 speaks of.

    The potential is convex for m >= 1. For m = 2 its minimum is the centroid; for
    1 <= m < 2 Weiszfeld's iteration (re-weighted centroids, weights d^(m-2): each step
    lowers the potential, and a source is the minimum only if the others pull less than
    one unit toward them, Kuhn's test, for m = 1); for m > 2 Newton's method with a
    halving line search, its Hessian positive definite away from the sources."""
    point = sources.mean(axis=0)
    if m == 2 or len(sources) == 1:
        return point
    if m < 2:
        return _weiszfeld(sources, m, point, iterations)
    return _newton(sources, m, point, iterations)


def _potential(sources: np.ndarray, point: np.ndarray, m: float) -> float:
    return float(np.sum(np.linalg.norm(sources - point, axis=1) ** m))


def _weiszfeld(sources: np.ndarray, m: float, point: np.ndarray, iterations: int) -> np.ndarray:
    scale = max(1.0, float(np.abs(sources).max()))
    for source in sources:  # m = 1: a vertex that the others cannot pull away
        others = sources[np.any(sources != source, axis=1)]
        pull = others - source
        lengths = np.linalg.norm(pull, axis=1)
        if m == 1 and np.linalg.norm((pull / lengths[:, None]).sum(axis=0)) <= 1:
            return source.astype(float)
    for _ in range(iterations):
        distance = np.maximum(np.linalg.norm(sources - point, axis=1), 1e-12 * scale)
        weight = distance ** (m - 2)
        moved = (weight[:, None] * sources).sum(axis=0) / weight.sum()
        if np.linalg.norm(moved - point) <= 1e-13 * scale:
            return moved
        point = moved
    return point


def _newton(sources: np.ndarray, m: float, point: np.ndarray, iterations: int) -> np.ndarray:
    for _ in range(iterations):
        offsets = point - sources
        distance = np.maximum(np.linalg.norm(offsets, axis=1), 1e-12)
        weight = m * distance ** (m - 2)
        gradient = (weight[:, None] * offsets).sum(axis=0)
        unit = offsets / distance[:, None]
        hessian = sum(
            w * (np.eye(2) + (m - 2) * np.outer(u, u)) for w, u in zip(weight, unit, strict=True)
        )
        step = -np.linalg.solve(hessian, gradient)
        here, scale = _potential(sources, point, m), 1.0
        while scale > 1e-12 and _potential(sources, point + scale * step, m) > here:
            scale /= 2
        point = point + scale * step
        if np.linalg.norm(scale * step) < 1e-12 * max(1.0, float(np.abs(point).max())):
            break
    return point
