"""How the UGV moves through a triplet's field, one sample set at a time: the
strategies behind the controller's step (``stepping_for``), as ``recovery.py``'s are
behind its recovery.

``FixedStep`` is the paper's: Eq. 4, one step of the drive toward the lowest listener,
a local minimum when the centre is lowest. The centre is lowest anywhere within about
rho of the field's minimum, so the paper's UGV stops up to rho / (2 cos(pi/N)) from it.

``AdaptiveStep`` is the paper's future work ("algorithms with adjustable step size"):
the ring's readings give the potential's gradient and curvature (a quadratic fitted to
the centre and the ring through its Fourier coefficients), and the UGV moves by Newton's
step to the fitted minimum, up to ``max_step`` steps at once where the field is far
from its minimum; it stops when that step is shorter than ``tolerance``. For m = 2 the
potential is a paraboloid and the fit is exact up to the ADC's quantization, so the stop
lies within about the quantization's share of the ring's readings of the minimum
(``docs/PAPER.md``). Where the fit does not describe a bowl (a reading at zero: an
actuator out of range or below the ADC's floor; a saddle), it takes the paper's step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from wsan_nav.ugv.move import ONE_STEP, heading_of, max_distance, toward_listener

if TYPE_CHECKING:
    from wsan_nav.ugv.controller.controller import ControllerConfig

MINIMUM, OSCILLATION = "minimum", "oscillation"  # why a phase ended at a minimum
STEPPINGS = ("fixed", "adaptive")


@dataclass(frozen=True)
class Move:
    """A ``MOVE_CMD``: heading (1/65536 turn) and distance (1/1024 of a step)."""

    heading: int
    distance: int


class FixedStep:
    """The paper's step: one step toward the lowest listener (Eq. 4)."""

    def __init__(self, config: ControllerConfig) -> None:
        self.listeners, self.stall_steps = config.listeners, config.stall_steps
        self._best_centre, self._stalled = math.inf, 0

    def start(self) -> None:
        """A new phase: a new field."""
        self._best_centre, self._stalled = math.inf, 0

    def decide(self, potentials: list[float], readable: bool) -> Move | str:
        """The next move, or why the UGV stands at a minimum. The oscillation guard ends
        the phase when the centre has not improved for ``stall_steps`` moves."""
        best = min(range(len(potentials)), key=lambda j: (potentials[j], j))
        if potentials[0] < self._best_centre:
            self._best_centre, self._stalled = potentials[0], 0
        else:
            self._stalled += 1
        if best == 0:
            return MINIMUM
        if self._stalled >= self.stall_steps:
            return OSCILLATION
        return Move(toward_listener(best, self.listeners), ONE_STEP)


class AdaptiveStep(FixedStep):
    """Newton's step on the potential fitted to the ring (see the module's docstring)."""

    def __init__(self, config: ControllerConfig) -> None:
        super().__init__(config)
        self.tolerance, self.refinements = config.tolerance, config.refinements
        self.rho, self.step = config.rho, config.step
        self.max_distance = min(max_distance(), round(config.max_step * ONE_STEP))
        self._short = 0

    def start(self) -> None:
        super().start()
        self._short = 0

    def decide(self, potentials: list[float], readable: bool) -> Move | str:
        newton = ring_newton(potentials) if readable else None
        if newton is None:
            return super().decide(potentials, readable)
        dx, dy = newton[0] * self.rho, newton[1] * self.rho
        length = math.hypot(dx, dy)
        if length <= self.tolerance:
            return MINIMUM
        if length <= self.rho:  # refining: quantization may keep it circling there
            self._short += 1
            if self._short > self.refinements:
                return OSCILLATION
        distance = min(self.max_distance, round(length / self.step * ONE_STEP))
        if distance < 1:
            return MINIMUM
        return Move(heading_of(dx, dy), distance)


def ring_newton(potentials: list[float]) -> tuple[float, float] | None:
    """Newton's step from the centre to the minimum of the quadratic through the centre
    listener (``potentials[0]``) and the ring (listener j at angle 2 pi (j-1) / N), in
    units of the ring's radius; None where the fit is not a bowl.

    On the ring, a quadratic c + g.x + x'Hx/2 is c + tr(H)/4 + g_x cos t + g_y sin t
    + (H_xx - H_yy)/4 cos 2t + H_xy/2 sin 2t: the ring's Fourier coefficients give g and
    H. With fewer than 5 listeners on the ring the second harmonic cannot be told from
    the first, and H is taken isotropic (exact for m = 2)."""
    centre, ring = potentials[0], potentials[1:]
    n = len(ring)
    angles = [2 * math.pi * j / n for j in range(n)]

    def coefficient(harmonic: int, trig) -> float:
        return 2 / n * sum(u * trig(harmonic * t) for u, t in zip(ring, angles, strict=True))

    gx, gy = coefficient(1, math.cos), coefficient(1, math.sin)
    trace = 4 * (sum(ring) / n - centre)
    if n >= 5:
        cos2, sin2 = coefficient(2, math.cos), coefficient(2, math.sin)
        hxx, hyy, hxy = trace / 2 + 2 * cos2, trace / 2 - 2 * cos2, 2 * sin2
    else:
        hxx = hyy = trace / 2
        hxy = 0.0
    determinant = hxx * hyy - hxy * hxy
    if not (hxx > 0 and determinant > 0 and math.isfinite(determinant)):
        return None
    return (-(hyy * gx - hxy * gy) / determinant, -(hxx * gy - hxy * gx) / determinant)


def stepping_for(config: ControllerConfig) -> FixedStep:
    """The strategy the controller's configuration chooses."""
    return AdaptiveStep(config) if config.stepping == "adaptive" else FixedStep(config)
