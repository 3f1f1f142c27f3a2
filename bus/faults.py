"""Seeded faults of the radio channel, applied per delivery (frame x receiver).

Independent loss, bursty loss (a Gilbert-Elliott two-state channel per receiver),
delay jitter, duplicated deliveries and reordering (a delivery held back past later
ones). The medium applies them in the delay line, so firmware sees only their effect.
"""

from __future__ import annotations

import math
import random
from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class ChannelFaults:
    """Fault rates of every link; the default is the paper's perfect network."""

    loss: float = 0.0
    burst_enter: float = 0.0  # Gilbert-Elliott: P(good -> bad) per delivery
    burst_exit: float = 0.5  # P(bad -> good) per delivery
    burst_loss: float = 1.0  # loss probability while bad
    jitter_ms: int = 0  # extra uniform delay 0..jitter_ms
    duplicate: float = 0.0
    reorder: float = 0.0  # probability a delivery is held back by reorder_ms
    reorder_ms: int = 25

    def __post_init__(self) -> None:
        for name in ("loss", "burst_enter", "burst_exit", "burst_loss", "duplicate", "reorder"):
            value = getattr(self, name)
            if not (0.0 <= value <= 1.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a probability in [0, 1], got {value}")
        if self.burst_enter > 0 and self.burst_exit <= 0:
            raise ValueError("a bursty channel needs burst_exit > 0 to leave the bad state")
        if self.jitter_ms < 0 or self.reorder_ms < 0:
            raise ValueError("jitter and reorder delays must be >= 0 ms")

    @property
    def active(self) -> bool:
        """True if any fault is switched on."""
        return self != ChannelFaults()

    @property
    def extra_delay_ms(self) -> int:
        """The most a delivery can be late beyond the medium's own delay: what every
        timeout that waits for an answer must allow for."""
        return self.jitter_ms + (self.reorder_ms if self.reorder else 0)

    def to_json(self) -> dict:
        """The settings, for scenario files."""
        return asdict(self)


class LinkFaults:
    """The fault process of one receiver, with its own RNG."""

    def __init__(self, faults: ChannelFaults, rng: random.Random) -> None:
        self.faults = faults
        self._rng = rng
        self._bad = False
        self.lost = 0
        self.duplicated = 0
        self.reordered = 0

    def deliveries(self, due: int) -> list[int]:
        """The times at which one arriving frame is delivered: [], [t] or [t, t2]."""
        f, draw = self.faults, self._rng.random
        if f.burst_enter:
            self._bad = draw() >= f.burst_exit if self._bad else draw() < f.burst_enter
        if draw() < (f.burst_loss if self._bad else f.loss):
            self.lost += 1
            return []
        if f.jitter_ms:
            due += int(draw() * (f.jitter_ms + 1))
        if f.reorder and draw() < f.reorder:
            self.reordered += 1
            due += f.reorder_ms
        times = [due]
        if f.duplicate and draw() < f.duplicate:
            self.duplicated += 1
            times.append(due + 1 + int(draw() * 5))
        return times
