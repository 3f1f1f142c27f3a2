"""A ``MOVE_CMD``'s meaning, shared by the controller that sends it and the drive that
makes it: a heading in fractions of a turn and a distance in fractions of the drive's
step, both integers of the widths the DBC gives them.

The paper's move, one step toward listener j of N, is heading (j - 1) / N of a turn and
distance one step; the adaptive step (``ugv/controller/stepping.py``) uses any heading
and length.
"""

from __future__ import annotations

import math
from functools import cache

from wsan_nav.dbc import load_database

ONE_STEP = 1024  # Distance of one step: the DBC's comment on MOVE_CMD.Distance


@cache
def heading_units() -> int:
    """Headings per turn: all the values ``MOVE_CMD.Heading`` can carry."""
    signal = load_database().get_message_by_name("MOVE_CMD").get_signal_by_name("Heading")
    return 1 << signal.length


@cache
def max_distance() -> int:
    """The longest move ``MOVE_CMD.Distance`` can carry."""
    signal = load_database().get_message_by_name("MOVE_CMD").get_signal_by_name("Distance")
    return int(signal.maximum)


def toward_listener(index: int, listeners: int) -> int:
    """The heading of listener ``index`` (1..listeners) on the circle."""
    return round((index - 1) * heading_units() / listeners) % heading_units()


def heading_of(dx: float, dy: float) -> int:
    """The heading nearest the direction of the vector (dx, dy)."""
    return round(math.atan2(dy, dx) / (2 * math.pi) * heading_units()) % heading_units()


def displacement(heading: int, distance: int, step: float) -> tuple[float, float]:
    """Where a move takes the UGV, relative to where it stands, for a drive of ``step``."""
    angle = 2 * math.pi * heading / heading_units()
    length = step * distance / ONE_STEP
    return length * math.cos(angle), length * math.sin(angle)
