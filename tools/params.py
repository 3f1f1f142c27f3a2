"""The UGV's parameters of a mission: its listeners and ADC, the actuators' physics,
its start, beacon mode and stepping, and how many UGVs navigate at once.

Light to import (no numpy, python-can or DBC until a value is checked): the command
line's options take their defaults from here before anything is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from wsan_nav.dbc.protocol import ugv_ids
from wsan_nav.ugv.adc import AdcSpec, ParamError, check_finite, check_int, check_magnitude
from wsan_nav.ugv.controller.stepping import STEPPINGS

if TYPE_CHECKING:
    from wsan_nav.ugv.plant.deployment import Deployment


@dataclass(frozen=True)
class NavigationParams:
    """The UGV, its listeners and ADC, and the actuators' physics.

    Checked when made, and against the field by ``check_against``: the command line
    and a mission file pass the same checks, before anything starts. A bad value
    raises ``ParamError`` naming its field.
    """

    listeners: int = 8
    rho: float = 5.0
    step: float | None = None  # default: rho, as in the paper
    m: float = 2.0
    a: float = 1.0
    ra: float | None = None  # default: 2 r_c
    adc: AdcSpec = field(default_factory=AdcSpec)
    adc_period_ms: int = 20  # a set of 9 listeners: 7 frames, 39 % of 125 kbit/s
    start: tuple[float, float] | None = None
    ugv_channel: str | None = None
    beacon: str = "triplet"  # the paper's; "single" (B alone) or "hop" (B's next hop)
    stepping: str = "fixed"  # the paper's step, or "adaptive" (ugv/controller/stepping.py)
    tolerance: float | None = None  # adaptive: stop within this of the minimum (rho / 100)
    ugvs: int = 1  # UGVs navigating at once, each with its id and frequencies in the DBC
    other_starts: tuple[tuple[float, float], ...] = ()  # UGVs 2...: default along the edge

    @property
    def drive_step(self) -> float:
        """The step the drive makes: ``step``, or rho if none is given."""
        return self.step or self.rho

    def __post_init__(self) -> None:
        from wsan_nav.ugv.controller.controller import BEACONS  # the DBC's Beacon table
        from wsan_nav.ugv.plant.physics import ListenerArray, check_physics

        ListenerArray(self.listeners, self.rho)
        check_physics(self.a, self.m, self.ra)
        if self.step is not None:
            check_magnitude("step", self.step)
        if not isinstance(self.adc, AdcSpec):
            raise ParamError("adc", f"must be an ADC specification, got {self.adc!r}")
        # a feed that samples less than once a minute leaves the controller blind
        check_int("adc_period_ms", self.adc_period_ms, 1, 60_000)
        if self.start is not None:
            _check_point("start", self.start)
        check_int("ugvs", self.ugvs, 1, len(ugv_ids()))
        if not isinstance(self.other_starts, tuple):
            raise ParamError(
                "other_starts", f"must be a list of points X,Y, got {self.other_starts!r:.40}"
            )
        if len(self.other_starts) >= self.ugvs:
            raise ParamError(
                "other_starts",
                f"gives {len(self.other_starts) + 1} starts for {self.ugvs} UGV(s)",
            )
        for point in self.other_starts:
            _check_point("other_starts", point)
        if not (self.ugv_channel is None or isinstance(self.ugv_channel, str)):
            raise ParamError("ugv_channel", f"must be a channel name, got {self.ugv_channel!r}")
        for name, allowed in (("beacon", tuple(BEACONS)), ("stepping", STEPPINGS)):
            if getattr(self, name) not in allowed:
                raise ParamError(
                    name, f"must be one of {', '.join(allowed)}, got {getattr(self, name)!r:.40}"
                )
        if self.tolerance is not None:
            check_magnitude("tolerance", self.tolerance)
            if self.stepping != "adaptive":
                raise ParamError("tolerance", "is the adaptive stepping's: give stepping adaptive")
            if self.tolerance > self.rho:
                raise ParamError(
                    "tolerance", f"must be at most rho = {self.rho:g}, got {self.tolerance:g}"
                )

    def check_against(self, deployment: Deployment) -> None:
        """What only the field can tell: the paper's r_a >= 2 r_c, a step and a listener
        circle within r_c (a longer step leaves the triplet's range between two readings),
        and a start inside the field (``ParamError`` naming the parameter)."""
        rc, width, height = deployment.rc, deployment.width, deployment.height
        if self.ra is not None and self.ra < 2 * rc:
            raise ParamError("ra", f"must be at least 2 r_c = {2 * rc:.6g}, got {self.ra:g}")
        for name, value in (("rho", self.rho), ("step", self.step)):
            if value is not None and value > rc:
                raise ParamError(name, f"must be at most r_c = {rc:.6g}, got {value:g}")
        starts = [("start", self.start)] if self.start is not None else []
        for name, (x, y) in starts + [("other_starts", p) for p in self.other_starts]:
            if not (0 <= x <= width and 0 <= y <= height):
                raise ParamError(name, f"({x:g}, {y:g}) is outside the {width:g}x{height:g} field")


def _check_point(name: str, point: object) -> None:
    if not (isinstance(point, tuple | list) and len(point) == 2):
        raise ParamError(name, f"must be a point X,Y, got {point!r}")
    for coordinate in point:
        check_finite(name, coordinate)
