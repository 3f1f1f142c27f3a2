"""The experiments a sweep runs: one module each, found by name.

As cantools has one module per subcommand, every experiment is one module and one
entry in ``EXPERIMENTS`` (or, from another distribution, one entry point in the group
``wsan_nav.experiments``). A module provides:

- ``HELP``, ``DEFAULT_TRIALS``, ``DEFAULT_DENSITIES``, ``FIELDS`` (the results' columns);
- ``add_arguments(parser)`` and ``plan_from_args(args)``: its options of ``wsan sweep``;
- ``run(trial)``: one trial's row (a trial is a frozen dataclass with ``experiment``
  and ``key``, picklable, so any ``concurrent.futures`` executor can run it);
- ``summarize(rows)`` and ``plot(summary, pyplot)``: the summary and its figure.

Modules are imported when an experiment is first asked for, so a broken one cannot
take the others down.
"""

from __future__ import annotations

import importlib
from importlib.metadata import EntryPoint, entry_points
from types import ModuleType

#: experiment name -> the module that is it
EXPERIMENTS = {
    "fig4": "wsan_nav.tools.experiments.fig4",
    "fig5": "wsan_nav.tools.experiments.fig5",
    "faults": "wsan_nav.tools.experiments.faults",
}


def names() -> list[str]:
    """Every experiment's name: the built-in ones, then those of entry points."""
    return list(dict.fromkeys([*EXPERIMENTS, *_plugins()]))


def experiment(name: str) -> ModuleType:
    """The module of experiment ``name`` (ValueError if there is none)."""
    if name in EXPERIMENTS:
        return importlib.import_module(EXPERIMENTS[name])
    point = _plugins().get(name)
    if point is None:
        raise ValueError(f"unknown experiment {name!r}: choose from {', '.join(names())}")
    return point.load()  # "package.module", or "package.module:object"


def _plugins() -> dict[str, EntryPoint]:
    return {point.name: point for point in entry_points(group="wsan_nav.experiments")}
