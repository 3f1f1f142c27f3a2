"""Every mode checks what the paper's mode checks, relaxed only where its own rules allow
it: a forged level in a hardened run's frames fails as it fails in the paper's, and a
bit-timed run whose answers may have been late keeps every check it still can, the rest
UNCHECKED with the reason (never a SKIP that hides them)."""

from __future__ import annotations

import pytest

from tests.runs import MODES, Run, setting
from tests.tampering import decoded

#: level tampers: one higher, one lower, beyond the soft-state cap
LEVELS = {"+1": lambda level: level + 1, "-1": lambda level: level - 1, "300": 300}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Each mode's run, recorded when a test first asks for it."""
    recorded: dict[str, Run] = {}

    def run(mode: str) -> Run:
        if mode not in recorded:
            recorded[mode] = Run(tmp_path_factory.mktemp("modes"), MODES[mode])
        return recorded[mode]

    return run


@pytest.fixture(scope="module")
def late(runs) -> Run:
    return runs("bit-timed, late")


def _finite(run: Run, name: str) -> int:
    """A frame of ``name`` from a node that is not a target, with a level above 1."""
    targets = {row["id"] for row in run.scenario["nodes"] if row["target"]}
    for index in run.indices(name)[len(run.indices(name)) // 2 :]:
        frame = decoded(run.lines[index])
        signals, sender = frame.signals, frame.sender
        if sender not in targets and 1 < signals["Level"] < 1000:
            return index
    raise AssertionError(f"no {name} to tamper with")


#: where every frame is heard within the delivery window, a level is no more than one above
#: any live neighbour's; on a bit-timed bus a refresh may wait past its expiry (the
#: neighbour forgotten), so there a level one higher is within soft state's rules
_EVERY = ("hardened", "hardened + auth", "bit-timed, late")
_IN_TIME = ("hardened", "hardened + auth")
#: (frame, change, modes): the forgeries that passed before (a LEVEL or LEVEL_REPLY one
#: lower, or a LEVEL beyond the cap, the level checks of Algorithm 1 already caught)
_FORGED = [
    ("NB_REPLY", "-1", _EVERY),
    ("NB_REPLY", "300", _EVERY),
    ("NB_REPLY", "+1", _IN_TIME),
    ("NB_QUERY", "-1", _EVERY),
    ("NB_QUERY", "300", _EVERY),
    ("NB_QUERY", "+1", _IN_TIME),
    ("LEVEL_REPLY", "300", _EVERY),
    ("LEVEL_REPLY", "+1", _IN_TIME),
    ("LEVEL", "+1", _IN_TIME),
]


@pytest.mark.parametrize(
    ("mode", "name", "change"),
    [(mode, name, change) for name, change, modes in _FORGED for mode in modes],
)
def test_a_forged_level_fails_in_every_mode(runs, mode, name, change):
    run = runs(mode)
    index = _finite(run, name)
    assert run.failed(run.with_edit(index, setting("Level", LEVELS[change])))


def test_a_late_bit_timed_run_keeps_its_checks_and_says_what_it_could_not(late):
    checks = {c.name: c for c in late.checks()}
    phase_by_phase = checks["Algorithm 2, phase by phase"]
    assert phase_by_phase.status == "UNCHECKED" and "waited" in phase_by_phase.detail
    for name in (
        "outcome as reported",
        "scenario triplets equal the trace's",
        "d, d* and R as reported",
        "UGV requests in phase order",
        "each phase ended with its own triplet",
    ):
        assert checks[name].status == "PASS", checks[name]
    assert [c for c in checks.values() if c.status in ("FAIL", "SKIP") and "ADC" in c.name] == []


def _edit_middle(run: Run, name: str, change) -> list[str]:
    index = run.indices(name)[len(run.indices(name)) // 2]
    return run.with_edit(index, change)


@pytest.mark.parametrize(
    ("name", "change"),
    [
        ("UGV_NB_ON", setting("Dest", lambda b: b + 1)),
        ("UGV_NB_ON", setting("Dest", 5000)),  # a node that does not exist
        ("UGV_OFF", setting("NodeB", 5000)),
        ("NB_ACTUATE", setting("Dest", lambda node: node + 1)),
        ("NB_IDS", setting("NodeC", lambda node: node + 1)),
        ("NB_OFF", setting("Phase", lambda phase: (phase + 1) % 256)),
        ("MOVE_CMD", setting("Seq", lambda seq: (seq + 1) % 256)),
    ],
)
def test_a_late_bit_timed_run_still_catches_a_tampered_command(late, name, change):
    assert late.failed(_edit_middle(late, name, change))

