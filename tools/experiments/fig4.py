"""Fig. 4 as a sensitivity study: Algorithm 1's messages per node against the network's
density, for each model of delivery.

Algorithm 1 broadcasts each time a node's level falls, so its messages count how often
a level was first learnt by a longer path: the delivery order decides, not the
algorithm. Each series is one model of delivery: the scheduler's delays drawn from
MIN..MAX ms (``1-1``: all equal, a synchronous BFS, one message per node; ``1-10`` the
default), or ``threads``, a thread per node on the wall clock as the paper's Java
testbed had. Every scheduler trial is reproducible from its seed; a threaded one is
not (the operating system schedules its threads), and its rows say so.
"""

from __future__ import annotations

import argparse
import statistics
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from typing import ClassVar

from wsan_nav.bus.delays import DEFAULT_DELAYS, delays_text, parse_delays
from wsan_nav.tools.experiments.planning import (
    FIGURE_DENSITIES,
    HEIGHT,
    NODES,
    WIDTH,
    field_densities,
    fits,
    g,
    listed,
    mean_ci,
    seeds,
    words,
)

DEFAULT_DENSITIES = FIGURE_DENSITIES
DEFAULT_TRIALS = 100
THREADS = "threads"  # the series of the threaded runtime (wall clock, no delay model)
DEFAULT_MODEL = delays_text(DEFAULT_DELAYS)  # the scheduler's default delays: "1-10"
DEFAULT_SERIES = ("1-1", "1-2", DEFAULT_MODEL, "1-30", THREADS)
NAMES = {"equal": "1-1"}  # --delays: equal delays, 1 ms each
BFS_FLOOR = 1.0  # synchronous BFS: each reachable node's level changes once
DODGE = 0.12  # the figure: how far apart along the density axis neighbouring series sit
FIELDS = [
    "key",
    "experiment",
    "series",
    "runtime",
    "reproducible",
    "density",
    "seed",
    "nodes",
    "reachable",
    "rc",
    "max_level",
    "broadcasts",
    "messages_per_node",  # over the nodes that can reach a target
    "messages_per_node_all",
    "messages_max",
    "levels_match_bfs",
    "wall_s",
    "commit",
]


@dataclass(frozen=True)
class Trial:
    """Algorithm 1 on one random field of the paper's size, in one series."""

    experiment: ClassVar[str] = "fig4"
    density: float
    seed: int
    series: str = DEFAULT_MODEL  # "MIN-MAX" (the scheduler's delays) or "threads"

    @property
    def key(self) -> str:
        """Everything that defines the trial: the resume key (the default delays' as
        before there were series)."""
        key = f"fig4|d={g(self.density)}|s={self.seed}|L=0|b=triplet"
        if self.series == DEFAULT_MODEL:
            return key
        return key + ("|runtime=threads" if self.series == THREADS else f"|delays={self.series}")

    @property
    def runtime(self) -> str:
        """The runtime the series runs on."""
        return "threads" if self.series == THREADS else "sched"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--delays",
        type=words,
        default=DEFAULT_SERIES,
        metavar="SERIES,...",
        help="the delivery models, one series each: MIN-MAX ms of the scheduler's delays "
        "(equal: 1-1), or threads: a thread per node on the wall clock, like the paper's "
        f"testbed, not reproducible ({','.join(DEFAULT_SERIES)})",
    )
    parser.add_argument(
        "--threads-trials",
        type=int,
        metavar="N",
        help="trials per density of the threads series (default: --trials): a threaded "
        "run of 400 nodes takes seconds",
    )


def plan_from_args(args: argparse.Namespace) -> list[Trial]:
    return plan(args.densities, args.trials, args.seed, args.delays, args.threads_trials)


def plan(
    densities: Iterable[float] = DEFAULT_DENSITIES,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    series: Iterable[str] = DEFAULT_SERIES,
    threads_trials: int | None = None,
) -> list[Trial]:
    """Every trial, in a fixed order (series, density, seed); ValueError on any bad
    value. The threads series has ``threads_trials`` per density (default: ``trials``)."""
    densities = field_densities(densities)
    models = series_of(series)
    runs = seeds(trials, seed)
    threaded = runs
    if threads_trials is not None:
        threaded = _threads_seeds(threads_trials, seed, models, len(densities))
    chosen = {model: threaded if model == THREADS else runs for model in models}
    fits(len(densities) * sum(map(len, chosen.values())), trials)
    return [Trial(d, s, model) for model, own in chosen.items() for d in densities for s in own]


def series_of(names: Iterable[str]) -> list[str]:
    """Each series named once, in the order given, as its trials name it."""
    models = []
    for name in names:
        name = NAMES.get(name, name)
        if name != THREADS:
            try:
                name = delays_text(parse_delays(name))
            except ValueError as error:
                choices = listed(["equal", "MIN-MAX", THREADS])
                raise ValueError(f"delays: {error} (series: {choices})") from None
        models.append(name)
    if not models:
        raise ValueError("delays: no series given")
    return list(dict.fromkeys(models))


def _threads_seeds(trials: int, seed: int, models: list[str], densities: int) -> range:
    """The seeds of the threads series' own number of trials (--threads-trials)."""
    if THREADS not in models:
        raise ValueError(f"threads-trials: no {THREADS} series is planned (--delays)")
    try:
        fits(densities * trials, trials)
        return seeds(trials, seed)
    except ValueError as error:
        raise ValueError(f"threads-{error}" if str(error).startswith("trials") else error) from None


def run(trial: Trial) -> dict:
    from wsan_nav.bus.factory import resolve_bus_config
    from wsan_nav.tools.mission import Mission, run_mission_levels
    from wsan_nav.tools.params import NavigationParams
    from wsan_nav.ugv.plant.deployment import random_deployment

    # sparse random fields are rarely connected: count the nodes that can reach a target
    deployment = random_deployment(NODES, WIDTH, HEIGHT, density=trial.density, seed=trial.seed)
    delays = DEFAULT_DELAYS if trial.series == THREADS else parse_delays(trial.series)
    mission = Mission(deployment, trial.seed, NavigationParams(), delays=delays)
    result = run_mission_levels(mission, resolve_bus_config("radio"), trial.runtime)
    reachable = result.nodes - result.unreachable
    return {
        "key": trial.key,
        "experiment": "fig4",
        "series": trial.series,
        "runtime": trial.runtime,
        "reproducible": trial.runtime == "sched",  # threads: the OS orders the deliveries
        "density": trial.density,
        "seed": trial.seed,
        "nodes": result.nodes,
        "reachable": reachable,
        "rc": result.rc,
        "max_level": result.max_level,
        "broadcasts": result.broadcasts,
        "messages_per_node": result.broadcasts / reachable,
        "messages_per_node_all": result.messages_per_node["mean"],
        "messages_max": result.messages_per_node["max"],
        "levels_match_bfs": result.levels_match_bfs,
        "wall_s": result.wall_s,
    }


def summarize(rows: list[dict]) -> list[dict]:
    """Per series and density: messages per node that can reach a target, their mean
    with a 95 % t interval over the trials (seeds) and the largest; how many trials
    ended with the levels of BFS, their mean wall time, and whether they reproduce."""
    groups: dict[tuple[str, float], list[dict]] = defaultdict(list)
    for row in rows:
        groups[(_series(row), float(row["density"]))].append(row)
    summary = []
    for (series, density), group in sorted(groups.items(), key=lambda item: _order(*item[0])):
        values = [float(row["messages_per_node"]) for row in group]
        mean, low, high = mean_ci(values)
        summary.append(
            {
                "series": series,
                "density": density,
                "trials": len(values),
                "mean": mean,
                "ci95_low": low,
                "ci95_high": high,
                "max": max(values),
                "match_bfs": sum(_true(row["levels_match_bfs"]) for row in group),
                "wall_s": statistics.fmean(float(row["wall_s"]) for row in group),
                "reproducible": series != THREADS,
            }
        )
    return summary


def _series(row: dict) -> str:
    """The row's series, if it is one and the row says truly whether it reproduces."""
    series = row["series"]
    if series_of([series]) != [series] or _true(row["reproducible"]) != (series != THREADS):
        raise ValueError(f"not a row of a series: {series!r:.20}, {row['reproducible']!r:.20}")
    return series


def _order(series: str, density: float) -> tuple:
    """Series by their longest delay, then their shortest; the threaded one last."""
    if series == THREADS:
        return (1, 0, 0, density)
    low, high = parse_delays(series)
    return (0, high, low, density)


def _true(value: object) -> bool:
    """A row's boolean, as the row has it or as its CSV cell reads back."""
    if value in (True, "True"):
        return True
    if value in (False, "False"):
        return False
    raise ValueError(f"not a boolean: {value!r:.20}")


def label(series: str, trials: set[int]) -> str:
    """The legend's name of a series: its model, and how many trials each point has."""
    counts = f"n = {'/'.join(map(str, sorted(trials)))} per density"
    if series == THREADS:
        model = "threads, a thread per node: closest to the paper's testbed"
        return f"{model} ({counts}, not reproducible)"
    low, high = parse_delays(series)
    model = f"equal delays, {low} ms" if low == high else f"delays {series} ms"
    default = ", the default" if series == DEFAULT_MODEL else ""
    return f"scheduler, {model}{default} ({counts})"


def plot(summary: list[dict], plt):
    """One line per series, its 95 % intervals as error bars (each series shifted a
    little along the density axis, so that no bar hides another), over the BFS floor."""
    figure, axes = plt.subplots(figsize=(8, 6.5), dpi=110)
    axes.axhline(
        BFS_FLOOR, color="black", linestyle=":", label="synchronous BFS floor: 1 message per node"
    )
    by_series: dict[str, list[dict]] = defaultdict(list)
    for row in summary:
        by_series[row["series"]].append(row)
    for index, (series, rows) in enumerate(by_series.items()):
        means = [row["mean"] for row in rows]
        shift = (index - (len(by_series) - 1) / 2) * DODGE
        axes.errorbar(
            [row["density"] + shift for row in rows],
            means,
            yerr=[
                [mean - row["ci95_low"] for mean, row in zip(means, rows, strict=True)],
                [row["ci95_high"] - mean for mean, row in zip(means, rows, strict=True)],
            ],
            marker="o",
            capsize=3,
            linestyle="--" if series == THREADS else "-",
            label=label(series, {row["trials"] for row in rows}),
        )
    axes.set_xlabel("network density σ = n π r_c² / area")
    axes.set_ylabel("messages sent per node (mean, 95 % CI)")
    axes.set_title("Algorithm 1: messages per node by delivery model (cf. the paper's Fig. 4)")
    axes.set_xticks(sorted({row["density"] for row in summary}))
    axes.set_ylim(bottom=0)
    axes.legend(fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.12))
    axes.grid(alpha=0.3)
    return figure
