"""The experiments a sweep runs: one module each, found by name.

As cantools has one module per subcommand, every experiment is one module and one
entry in ``EXPERIMENTS`` (its module and its line in ``wsan sweep --help``), or, from
another distribution, one entry point in the group ``wsan_nav.experiments``. A module
provides:

- ``DEFAULT_TRIALS``, ``DEFAULT_DENSITIES``, ``FIELDS`` (the results' columns), and,
  an entry point's, ``HELP`` (a built-in one's line is in the table);
- ``add_arguments(parser)`` and ``plan_from_args(args)``: its options of ``wsan sweep``;
- ``run(trial)``: one trial's row (a trial is a frozen dataclass with ``experiment``
  and ``key``, picklable, so any ``concurrent.futures`` executor can run it);
- ``summarize(rows)`` and ``plot(summary, pyplot)``: the summary and its figure.

Modules are imported when an experiment is first asked for, so a broken one cannot
take the others down, and the entry points are read only when a name is not built in
(``importlib.metadata`` alone costs a quarter of ``--help``'s time budget).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType


@dataclass(frozen=True)
class Listed:
    """A built-in experiment: its module, and its line in ``wsan sweep --help``."""

    module: str
    help: str


EXPERIMENTS = {
    "fig4": Listed(
        "wsan_nav.tools.experiments.fig4",
        "Algorithm 1 messages per node vs density, per delivery model",
    ),
    "fig5": Listed(
        "wsan_nav.tools.experiments.fig5",
        "R, p_i and reach rate vs density per listener count, with the baselines",
    ),
    "faults": Listed(
        "wsan_nav.tools.experiments.faults",
        "loss x failed nodes x attack x protocol mode, 400 nodes at each density",
    ),
}


def names() -> list[str]:
    """Every experiment's name: the built-in ones, then those of entry points."""
    return list(dict.fromkeys([*EXPERIMENTS, *plugins()]))


def experiment(name: str) -> ModuleType:
    """The module of experiment ``name`` (ValueError if there is none)."""
    if name in EXPERIMENTS:
        return importlib.import_module(EXPERIMENTS[name].module)
    point = plugins().get(name)
    if point is None:
        raise ValueError(f"unknown experiment {name!r}: choose from {', '.join(names())}")
    return point.load()  # "package.module", or "package.module:object"


def help_line(name: str, module: ModuleType) -> str:
    """Experiment ``name``'s line: the table's, or its module's ``HELP``."""
    return EXPERIMENTS[name].help if name in EXPERIMENTS else module.HELP


def plugins() -> dict[str, importlib.metadata.EntryPoint]:
    """The experiments of other distributions, by name."""
    from importlib.metadata import entry_points

    return {point.name: point for point in entry_points(group="wsan_nav.experiments")}
