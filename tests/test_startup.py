"""``wsan --help`` and every subcommand's ``--help`` import nothing heavy: the parser is
built from light modules, and what a command runs on is imported when it runs (issue
15). Checked in a fresh interpreter, by what it has imported, never by a clock."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import pytest

from tests.conftest import WITHOUT_ASAMMDF
from wsan_nav.tools.cli import build_parser

HEAVY = ("can", "cantools", "numpy", "networkx", "matplotlib", "asammdf", "pandas", "scipy")
COLUMNS = "100"  # one width for the help formatted here and in the child

#: In a fresh interpreter: build the parser, then parse ``WORDS --help`` for each
#: command in turn; print the heavy modules imported by then, and per command its help
#: and the heavy modules imported so far.
CHILD = """
import contextlib, io, json, sys
from wsan_nav.tools.cli import build_parser
heavy, commands = sys.argv[1].split(","), json.loads(sys.argv[2])
build_parser()
report = {"built": [name for name in heavy if name in sys.modules], "commands": {}}
for words in commands:
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        try:
            build_parser().parse_args([*words, "--help"])
        except SystemExit:
            pass
    report["commands"][" ".join(words)] = {
        "help": text.getvalue(),
        "heavy": [name for name in heavy if name in sys.modules],
    }
print(json.dumps(report))
"""


def _commands(parser: argparse.ArgumentParser, words: tuple[str, ...] = ()):
    """``wsan`` and each of its (sub)commands: its words and its parser."""
    yield words, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, (*words, name))


@pytest.fixture(scope="module")
def parsers(monkeypatch_module) -> dict[str, argparse.ArgumentParser]:
    monkeypatch_module.setenv("COLUMNS", COLUMNS)
    return {" ".join(words): parser for words, parser in _commands(build_parser())}


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as patch:
        yield patch


@pytest.fixture(scope="module")
def child(parsers, monkeypatch_module) -> dict:
    """The report of ``CHILD`` over every command, in an interpreter with everything a
    plain install may import (asammdf too: python-can imports it if it is there)."""
    paths = os.environ.get("PYTHONPATH", "").split(os.pathsep)
    kept = os.pathsep.join(path for path in paths if path != str(WITHOUT_ASAMMDF))
    monkeypatch_module.setenv("PYTHONPATH", kept)
    commands = [command.split() for command in parsers]
    result = subprocess.run(
        [sys.executable, "-c", CHILD, ",".join(HEAVY), json.dumps(commands)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return json.loads(result.stdout)


def test_building_the_parser_imports_nothing_heavy(child):
    assert child["built"] == []


def test_every_help_imports_nothing_heavy(parsers, child):
    imported = {command: child["commands"][command]["heavy"] for command in parsers}
    assert imported == dict.fromkeys(parsers, [])


def _names(action: argparse.Action) -> list[str]:
    """What a help lists of an argument: its option strings, a positional's name, or a
    group of subcommands' names."""
    if isinstance(action, argparse._SubParsersAction):
        return list(action.choices)
    return action.option_strings or [action.metavar or action.dest]


def test_every_help_lists_the_options_of_its_parser(parsers, child):
    for command, parser in parsers.items():
        if parser.add_help:  # (a command that cannot be loaded takes --help as its words)
            shown = child["commands"][command]["help"]
            for action in parser._actions:
                for name in _names(action) if action.help != argparse.SUPPRESS else []:
                    assert name in shown, (command, name)
            assert shown == parser.format_help(), command


#: In a fresh interpreter: run ``wsan WORDS --help``; print the wsan subcommand modules
#: imported by then.
SUBCOMMAND_MODULES = """
import contextlib, io, json, sys
from wsan_nav.tools.cli import SUBCOMMANDS, main
with contextlib.redirect_stdout(io.StringIO()):
    try:
        main([*sys.argv[1:], "--help"])
    except SystemExit:
        pass
print(json.dumps([name for name in SUBCOMMANDS if f"wsan_nav.tools.cli.{name}" in sys.modules]))
"""


@pytest.mark.parametrize(
    ("words", "imported"),
    [((), []), (("navigate",), ["navigate"]), (("trace", "verify"), ["trace"])],
)
def test_a_help_imports_only_the_subcommand_it_names(words, imported):
    """``wsan --help`` lists every subcommand from its table without importing one;
    ``wsan navigate --help`` imports navigate's module alone."""
    assert _fresh_report(SUBCOMMAND_MODULES, *words) == imported


def _fresh_report(script: str, *words: str):
    """What ``script``, run with ``words`` in a fresh interpreter, prints as JSON."""
    result = subprocess.run(
        [sys.executable, "-c", script, *words],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return json.loads(result.stdout)


def test_the_top_level_help_lists_each_subcommand_with_its_line(capsys):
    from wsan_nav.tools.cli import SUBCOMMANDS, main

    with pytest.raises(SystemExit):
        main(["--help"])
    shown = " ".join(capsys.readouterr().out.split())
    assert all(f"{name} {' '.join(line.split())}" in shown for name, line in SUBCOMMANDS.items())


#: In a fresh interpreter: run ``wsan sweep WORDS --help``; print which experiment
#: modules, and whether the entry points' machinery, were imported by then.
EXPERIMENT_MODULES = """
import contextlib, io, json, sys
from wsan_nav.tools.cli import main
from wsan_nav.tools.experiments import EXPERIMENTS
with contextlib.redirect_stdout(io.StringIO()):
    try:
        main(["sweep", *sys.argv[1:], "--help"])
    except SystemExit:
        pass
print(json.dumps({
    "experiments": [name for name, listed in EXPERIMENTS.items() if listed.module in sys.modules],
    "entry_points": "importlib.metadata" in sys.modules,
}))
"""


@pytest.mark.parametrize(("words", "imported"), [((), []), (("fig5",), ["fig5"])])
def test_a_sweep_help_imports_only_the_experiment_it_names(words, imported):
    """``wsan sweep --help`` lists the experiments from their table; the entry points
    (``importlib.metadata``) are read only for a name that is not built in."""
    report = _fresh_report(EXPERIMENT_MODULES, *words)
    assert report == {"experiments": imported, "entry_points": False}
