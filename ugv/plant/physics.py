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
