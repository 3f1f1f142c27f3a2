"""``wsan sweep``: the paper's experiments (Fig. 4, Fig. 5, faults) as resumable sweeps."""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from wsan_nav.tools.cli import SUBCOMMANDS, unavailable
from wsan_nav.tools.experiments import EXPERIMENTS, experiment, help_line, plugins
from wsan_nav.tools.experiments.planning import floats
from wsan_nav.tools.processes import exit_status

if TYPE_CHECKING:
    from concurrent.futures import Executor

DASK_ADDRESS = re.compile(r"^(?:[a-z]+://)?(?:\[[0-9a-fA-F:.]+\]|[\w.-]+):\d{1,5}$")


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("sweep", help=SUBCOMMANDS["sweep"], epilog=PLUGINS)
    parser.register("action", "parsers", _Experiments)
    experiments = parser.add_subparsers(dest="experiment", required=True, parser_class=type(parser))
    for name, listed in EXPERIMENTS.items():
        experiments.add_parser(name, help=listed.help)


PLUGINS = "Experiments of other packages (entry points of group wsan_nav.experiments) run by name."


class _Experiments(argparse._SubParsersAction):
    """The experiments' parsers, each given its options when it is first looked up (a
    command line names it): ``wsan sweep --help`` lists the built-in ones from their
    table and imports none of their modules, nor, for other packages' experiments,
    ``importlib.metadata``."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.choices = _Names(self)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        self.choices[values[0]]  # its options, before argparse hands it the rest
        super().__call__(parser, namespace, values, option_string)


class _Names(Mapping):
    """The experiments' parsers by name, each filled in on first lookup. A name not
    built in is one if an entry point has it (read only for such a name); one that
    cannot be loaded says why when named, and exits 2."""

    def __init__(self, action: _Experiments) -> None:
        self._action, self._parsers = action, action._name_parser_map
        self._filled: set[str] = set()

    def __getitem__(self, name: str) -> argparse.ArgumentParser:
        if name not in self._filled:
            self._filled.add(name)
            self._fill(name)
        return self._parsers[name]

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._parsers))  # (a lookup may replace a parser)

    def __len__(self) -> int:
        return len(self._parsers)

    def __contains__(self, name: object) -> bool:
        return name in self._parsers or name in plugins()

    def _fill(self, name: str) -> None:
        try:
            module = experiment(name)
            description = help_line(name, module)
            trial = argparse.ArgumentParser(add_help=False)  # its options, tried first
            _add_common_arguments(trial, name, module)
            module.add_arguments(trial)
        except Exception as error:  # a broken experiment leaves the others working
            self._parsers.pop(name, None)
            unavailable(self._action, name, error, "wsan sweep")
            return
        sub = self._parsers.get(name) or self._action.add_parser(name)
        sub.description = description
        _add_common_arguments(sub, name, module)
        module.add_arguments(sub)
        sub.set_defaults(func=run)


def _add_common_arguments(sub: argparse.ArgumentParser, name: str, module) -> None:
    densities = module.DEFAULT_DENSITIES
    sub.add_argument(
        "--densities",
        type=floats,
        default=densities,
        help=f"densities ({','.join(f'{d:g}' for d in densities)})",
    )
    sub.add_argument(
        "--trials",
        type=int,
        default=module.DEFAULT_TRIALS,
        help=f"trials per point ({module.DEFAULT_TRIALS})",
    )
    sub.add_argument("--seed", type=int, default=0, help="first trial seed (0)")
    sub.add_argument(
        "--workers", type=int, help="worker processes (1), or --dask local's workers (2)"
    )
    sub.add_argument(
        "--dask", metavar="ADDRESS", help="run on a Dask cluster (scheduler address, or 'local')"
    )
    sub.add_argument(
        "--out",
        type=Path,
        default=_default_out(name),
        help=f"output folder (sweeps/{name}); a rerun resumes there",
    )
    sub.add_argument(
        "--allow-other-code",
        action="store_true",
        help="resume a folder holding rows of another commit (each row keeps its commit)",
    )
    sub.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from wsan_nav.tools.sweep import (
        RESULTS,
        SweepError,
        check_folder,
        read_results,
        run_sweep,
        summarize,
        write_outputs,
    )

    trials = _plan(args)  # every value checked: nothing is made for a refused command
    _check_executor(args)
    _check_out(args)
    started = time.perf_counter()
    try:
        check_folder(args.out, args.experiment, args.allow_other_code)
        with _executor(args) as executor:
            rows = run_sweep(
                trials,
                args.out,
                args.workers or 1,
                executor,
                not args.no_progress,
                _command(args),
                args.allow_other_code,
            )
    except SweepError as error:
        raise ValueError(f"--out {error}") from None
    except KeyboardInterrupt as interrupt:  # Ctrl-C or SIGTERM: stop_on_signals in main
        keys = {trial.key for trial in trials}
        saved = sum(row["key"] in keys for row in read_results(args.out / RESULTS, args.experiment))
        print(
            f"wsan sweep: interrupted; {saved} of {len(trials)} trials saved, "
            "rerun the same command to resume",
            file=sys.stderr,
        )
        return exit_status(interrupt)
    elapsed = time.perf_counter() - started
    write_outputs(summarize(rows), args.out, args.experiment, elapsed, rows)
    print(
        f"{len(rows)} trials in {args.out} ({elapsed:.1f} s this run): "
        f"results.csv, summary.csv, summary.md, {args.experiment}.png",
        file=sys.stderr,
    )
    print((args.out / "summary.md").read_text())
    return 0


def _plan(args: argparse.Namespace) -> list:
    """The trials; a bad value is named by its option (the message starts with it)."""
    try:
        return experiment(args.experiment).plan_from_args(args)
    except ValueError as error:
        raise ValueError(f"--{error}") from None


def _check_out(args: argparse.Namespace) -> None:
    """--out: its parent folder exists, as every output's must (a typo in it makes no
    tree of folders); only the default's, ``sweeps/``, is made."""
    parent = Path(os.path.realpath(args.out)).parent
    if args.out != _default_out(args.experiment) and not parent.exists():
        raise ValueError(f"--out {args.out}: folder {parent} does not exist")


def _default_out(name: str) -> Path:
    return Path(f"sweeps/{name}")


def _check_executor(args: argparse.Namespace) -> None:
    from wsan_nav.tools.sweep import check_workers

    if args.workers is not None:
        check_workers(args.workers, "--workers")
    if args.dask is None or args.dask == "local":
        return
    if not DASK_ADDRESS.match(args.dask):
        raise ValueError(
            f"--dask: expected 'local' or an address like tcp://HOST:8786, got {args.dask!r}"
        )
    if args.workers is not None:
        raise ValueError(
            "--workers: a Dask cluster has its own workers (--workers sizes --dask local)"
        )


def _command(args: argparse.Namespace) -> list[str]:
    """The command with every option spelled out, defaults included: what the manifest
    records, and what reruns (resumes) exactly this sweep."""
    words = ["wsan", "sweep", args.experiment]
    for name, value in vars(args).items():
        if name in ("command", "experiment", "func") or value is None or value is False:
            continue
        words.append("--" + name.replace("_", "-"))
        if value is not True:
            words.append(",".join(map(str, value)) if isinstance(value, tuple) else str(value))
    return words


@contextlib.contextmanager
def _executor(args: argparse.Namespace) -> Iterator[Executor | None]:
    """None (run_sweep's own pool), or the executor of a Dask cluster whose scheduler and
    workers can run this code (``tools/cluster.py``), closed at the end."""
    if args.dask is None:
        yield None
        return
    from wsan_nav.tools.cluster import dask_executor

    on_cluster = dask_executor(args.dask, args.workers, args.experiment, args.allow_other_code)
    with on_cluster as (executor, cluster):
        print(f"wsan sweep: on {cluster}", file=sys.stderr)
        yield executor
