"""The cooperative scheduler's delivery delays: each frame reaches each receiver a whole
number of ms after it was sent, drawn uniformly from MIN..MAX (``1-1``: all equal).

Light to import, for the command line's help and checks: ``bus/runtime.py`` delivers
with them, a mission (``tools/mission.py``) and its file carry them.
"""

from __future__ import annotations

DEFAULT_DELAYS = (1, 10)  # the scheduler's delivery delays, ms (what TIMING["sched"] expects)
MAX_DELAY_MS = 60_000  # a delivery later than a minute is a lost frame, not a delay


def check_delays(delays: object) -> tuple[int, int]:
    """The scheduler's delivery delays (MIN, MAX ms: each delivery takes a whole number
    of ms drawn uniformly from MIN..MAX), or ValueError saying what they must be."""
    pair = isinstance(delays, tuple) and len(delays) == 2 and all(type(ms) is int for ms in delays)
    if not (pair and 1 <= delays[0] <= delays[1] <= MAX_DELAY_MS):  # type: ignore[index]
        shown = delays_text(delays) if pair else repr(delays)  # type: ignore[arg-type]
        raise ValueError(
            f"delays must be MIN-MAX ms with 1 <= MIN <= MAX <= {MAX_DELAY_MS}, got {shown:.40}"
        )
    return delays


def parse_delays(text: str) -> tuple[int, int]:
    """Delivery delays written ``MIN-MAX`` (ms), e.g. ``1-10``, or ``1-1`` for equal ones."""
    low, dash, high = text.strip().partition("-")
    if not (dash and low.isdecimal() and high.isdecimal() and len(text) <= 40):
        raise ValueError(f"delays must be MIN-MAX ms like 1-10, got {text!r:.40}")
    return check_delays((int(low), int(high)))


def delays_text(delays: tuple[int, int]) -> str:
    """Delivery delays as ``parse_delays`` reads them."""
    return f"{delays[0]}-{delays[1]}"
