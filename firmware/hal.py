"""The hardware abstraction layer the firmware programs against.

A microcontroller port implements the same five calls over its CAN peripheral,
a millisecond timer and the actuator's oscillator.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol


class Frame(NamedTuple):
    """A classic CAN frame as the firmware sees it: id, up to 8 bytes, id kind."""

    can_id: int
    data: bytes
    extended: bool = True


class Hal(Protocol):
    """What a firmware image may call."""

    def recv(self) -> Frame | None:
        """Return the next received frame, or None at once if there is none."""

    def send(self, frame: Frame) -> None:
        """Queue a frame for transmission."""

    def millis(self) -> int:
        """Milliseconds since boot."""

    def actuator_on(self, frequency: int) -> None:
        """Start the actuator at frequency index 0, 1 or 2 (f1, f2, f3)."""

    def actuator_off(self) -> None:
        """Stop the actuator."""
