"""Small recorded runs of ``wsan navigate`` in each mode, as the command line makes them
(``--trace``, ``--scenario-out``), and their verdicts, for the tamper tests."""

from __future__ import annotations

import json
from pathlib import Path

from tests.tampering import Tamperer, name_of, write
from wsan_nav.dbc.protocol import meaning
from wsan_nav.tools.cli import main
from wsan_nav.tools.trace.records import load
from wsan_nav.tools.trace.verify import verify

#: the modes of the issue, small (100 nodes; threads 40) to keep CI fast
MODES = {
    "paper": ["--nodes", "100"],
    "hardened": ["--nodes", "100", "--hardened"],
    "auth": ["--nodes", "100", "--auth"],
    "hardened + auth": ["--nodes", "100", "--hardened", "--auth"],
    "threads": ["--nodes", "40", "--area", "253x190", "--runtime", "threads"],
    # bit-timed, and some answers so late that Algorithm 2 is not rebuilt in full
    "bit-timed, late": ["--nodes", "100", "--hardened", "--bitrate", "125k"],
}


class Run:
    """One recorded run: its trace's lines and its scenario."""

    def __init__(self, folder: Path, options: list[str]) -> None:
        self.folder = folder
        trace, scenario = folder / "run.log", folder / "run.json"
        argv = ["navigate", *options, "--trace", str(trace), "--scenario-out", str(scenario)]
        assert main(argv) == 0
        self.lines = trace.read_text().splitlines()
        self.scenario = json.loads(scenario.read_text())
        self.tamperer = Tamperer(self.lines, self.scenario["seed"], self.scenario["mode"]["auth"])
        self.names = [name_of(line) for line in self.lines]

    def indices(self, name: str) -> list[int]:
        """Lines of the frames that mean ``name`` (plain or secured)."""
        return [i for i, n in enumerate(self.names) if n is not None and meaning(n) == name]

    def checks(self, lines: list[str] | None = None, scenario: dict | None = None):
        path = write(self.folder / "tampered.log", self.lines if lines is None else lines)
        records, problems = load(path)
        return verify(records, problems, self.scenario if scenario is None else scenario)

    def failed(self, lines: list[str] | None = None, scenario: dict | None = None) -> list[str]:
        """The names of the checks that fail."""
        return [c.name for c in self.checks(lines, scenario) if c.status == "FAIL"]

    def with_edit(self, index: int, change=None, sender: int | None = None) -> list[str]:
        """The trace with line ``index`` re-encoded with its signals changed."""
        new = self.tamperer.edit(index, change, sender)
        assert new != self.lines[index]
        return [*self.lines[:index], new, *self.lines[index + 1 :]]


def setting(key: str, value):
    """A change of one signal: to ``value``, or ``value(old)`` if it is callable."""

    def change(signals: dict[str, int]) -> dict[str, int]:
        signals[key] = value(signals[key]) if callable(value) else value
        return signals

    return change
