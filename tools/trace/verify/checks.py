"""A check's verdict, and how long listings are shortened."""

from __future__ import annotations

from dataclasses import dataclass

from wsan_nav.tools.trace.exits import FAILED, NOT_IN_FULL, VERIFIED

PASS, FAIL, WARN, SKIP, UNCHECKED = "PASS", "FAIL", "WARN", "SKIP", "UNCHECKED"


@dataclass(frozen=True)
class Check:
    """One verified property.

    ``PASS``: it holds. ``FAIL``: the trace and the scenario disagree, or the protocol
    broke a promise it makes in this mode. ``WARN``: a true but unwelcome fact that the
    run itself reported (a Lemma 1 violation, levels a lossy channel left unlike BFS);
    it does not fail verification. ``SKIP``: the property means nothing in this run's mode
    (or the scenario lacks what it needs), and why. ``UNCHECKED``: the property applies
    in this run's mode, but this trace lets verify check it only in part or not at all
    (Algorithm 2 that cannot be rebuilt at a bit-timed rate, a claim no frame carries);
    a run with one is not called verified in full (``trace verify`` exits 3, not 0).
    """

    name: str
    status: str
    detail: str

    @property
    def passed(self) -> bool:
        """Not a failure (a warning or a skip passes)."""
        return self.status != FAIL


def check(name: str, faults: list[str], ok_text: str) -> Check:
    """PASS with ``ok_text`` when ``faults`` is empty, else FAIL listing them."""
    return Check(name, FAIL if faults else PASS, listing(faults) if faults else ok_text)


def listing(items: list[str], shown: int = 3) -> str:
    """The first few items, and how many more there are."""
    more = f" (+{len(items) - shown} more)" if len(items) > shown else ""
    return "; ".join(items[:shown]) + more


def exit_status(checks: list[Check], strict: bool = False) -> int:
    """What ``trace verify`` exits with: a FAIL fails; then an UNCHECKED says the run was
    not verified in full; ``strict`` fails on any SKIP or UNCHECKED as well."""
    statuses = {c.status for c in checks}
    if FAIL in statuses or (strict and statuses & {SKIP, UNCHECKED}):
        return FAILED
    return NOT_IN_FULL if UNCHECKED in statuses else VERIFIED
