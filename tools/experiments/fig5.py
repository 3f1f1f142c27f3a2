"""Fig. 5: the path ratio R, the shares p_i and the reach rate against density, per
listener count and stepping, beside the single-beacon baselines (B alone; the next hop).

p_i is the paper's: the total distance travelled at density i over all densities'
totals, for the same seeds (topology and start) at every density. The paper assumes
fixed start and end points; a mission ends within r_c of the target, and r_c grows with
the density, so each distance here runs to the target's position: the path, then the
straight line from where it ended to the target (``distance_to_target``).
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from wsan_nav.tools.experiments.planning import (
    FIGURE_DENSITIES,
    HEIGHT,
    NODES,
    WIDTH,
    choices,
    field_densities,
    fits,
    g,
    ints,
    listed,
    mean_ci,
    number,
    seeds,
    wilson,
    words,
)
from wsan_nav.ugv.controller.stepping import STEPPINGS

if TYPE_CHECKING:
    from wsan_nav.tools.mission import Mission

DEFAULT_DENSITIES = FIGURE_DENSITIES
DEFAULT_TRIALS = 100
DEFAULT_LISTENERS = (4, 8, 16, 32)
BASELINES = ("single", "hop")  # only B actuates; B's next hop actuates (the prior work)
BASELINE_LISTENERS = 8
BOOTSTRAP = 1000  # resamples of the seeds for p_i's confidence interval
FIELDS = [
    "key",
    "experiment",
    "density",
    "seed",
    "listeners",
    "beacon",
    "stepping",
    "base_density",
    "reached",
    "outcome",
    "phases",
    "steps",
    "distance",
    "end_to_target",
    "distance_to_target",
    "shortest",
    "R",
    "straight",
    "lemma1_checked",
    "lemma1_violations",
    "lemma1_field_checked",
    "lemma1_field_violations",
    "phases_not_fully_on",
    "frequency_conflicts",
    "actuators_on_at_end",
    "frames",
    "wall_s",
    "commit",
]


@dataclass(frozen=True)
class Trial:
    """One navigation: a seed's topology, made as dense as ``density`` by a larger r_c."""

    experiment: ClassVar[str] = "fig5"
    density: float
    seed: int
    listeners: int
    beacon: str  # "triplet" (Algorithm 2), "single" or "hop" (the baselines)
    base_density: float  # the sparsest density, fixing topology and start
    stepping: str = "fixed"  # the paper's step, or "adaptive"

    @property
    def key(self) -> str:
        """Everything that defines the trial (another base density is another topology
        and start): the resume key."""
        return (
            f"fig5|d={g(self.density)}|s={self.seed}|L={self.listeners}|b={self.beacon}"
            f"|base={g(self.base_density)}|step={self.stepping}"
        )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listeners", type=ints, default=DEFAULT_LISTENERS, help="listener counts (4,8,16,32)"
    )
    parser.add_argument(
        "--stepping",
        type=words,
        default=("fixed",),
        help=f"steppings of the triplet runs, from {','.join(STEPPINGS)} (fixed: the paper's)",
    )
    parser.add_argument(
        "--baselines",
        type=words,
        help=f"baselines at {BASELINE_LISTENERS} listeners, fixed step, from "
        f"{','.join(BASELINES)} (single,hop)",
    )
    parser.add_argument("--no-baseline", action="store_true", help="run no baseline")


def plan_from_args(args: argparse.Namespace) -> list[Trial]:
    if args.no_baseline and args.baselines is not None:
        raise ValueError("baselines: --no-baseline runs none, --baselines names some: give one")
    baselines = () if args.no_baseline else args.baselines or BASELINES
    return plan(args.densities, args.trials, args.listeners, baselines, args.seed, args.stepping)


def plan(
    densities: Iterable[float] = DEFAULT_DENSITIES,
    trials: int = DEFAULT_TRIALS,
    listeners: Iterable[int] = DEFAULT_LISTENERS,
    baselines: Sequence[str] = BASELINES,
    seed: int = 0,
    steppings: Sequence[str] = ("fixed",),
) -> list[Trial]:
    """Every trial, in a fixed order; ValueError on any bad value."""
    densities = field_densities(densities)
    runs = seeds(trials, seed)
    counts = sorted(set(listeners))
    baselines = choices("baselines", baselines, BASELINES) if baselines else []
    steppings = choices("stepping", steppings, STEPPINGS)
    fits(len(densities) * len(runs) * (len(counts) * len(steppings) + len(baselines)), trials)
    if not counts or not all(isinstance(n, int) and 3 <= n <= 64 for n in counts):
        raise ValueError(f"listeners must be integers 3..64, got {listed(counts)}")
    base = densities[0]
    plan = [
        Trial(d, s, n, "triplet", base, stepping)
        for stepping in steppings
        for n in counts
        for d in densities
        for s in runs
    ]
    plan += [
        Trial(d, s, BASELINE_LISTENERS, beacon, base)
        for beacon in baselines
        for d in densities
        for s in runs
    ]
    return plan


def run(trial: Trial) -> dict:
    from wsan_nav.bus.factory import resolve_bus_config
    from wsan_nav.tools.mission import run_mission

    mission = _mission(trial)
    result = run_mission(mission, resolve_bus_config("radio"))
    target = mission.deployment.positions[
        result.target if result.reached else mission.deployment.targets[0]
    ]
    end_to_target = math.dist(result.end, target)
    return {
        "key": trial.key,
        "experiment": "fig5",
        "density": trial.density,
        "seed": trial.seed,
        "listeners": trial.listeners,
        "beacon": trial.beacon,
        "stepping": trial.stepping,
        "base_density": trial.base_density,
        "reached": result.reached,
        "outcome": result.outcome,
        "phases": result.phases,
        "steps": result.steps,
        "distance": result.distance,
        "end_to_target": end_to_target,
        "distance_to_target": result.distance + end_to_target,
        "shortest": result.shortest,
        "R": result.R,
        "straight": result.straight,
        "lemma1_checked": result.lemma1_checked,
        "lemma1_violations": result.lemma1_violations,
        "lemma1_field_checked": result.lemma1_field_checked,
        "lemma1_field_violations": result.lemma1_field_violations,
        "phases_not_fully_on": result.phases_not_fully_on,
        "frequency_conflicts": result.frequency_conflicts,
        "actuators_on_at_end": result.actuators_on_at_end,
        "frames": result.frames,
        "wall_s": result.wall_s,
    }


def _mission(trial: Trial) -> Mission:
    """One topology per seed and the same start at every density: near the edge, next
    to a node with a level at the sparsest density (so at every denser one too). The
    topology is never resampled: a seed whose target is cut off stays in the plan."""
    from wsan_nav.tools.levels import bfs_levels
    from wsan_nav.tools.mission import Mission
    from wsan_nav.tools.navigate import default_start
    from wsan_nav.tools.params import NavigationParams
    from wsan_nav.ugv.plant.deployment import Deployment, random_deployment

    base = random_deployment(NODES, WIDTH, HEIGHT, density=trial.base_density, seed=trial.seed)
    reached = bfs_levels(base)
    start = default_start(base, [reached.get(node) for node in range(base.n)])
    rc = math.sqrt(trial.density * WIDTH * HEIGHT / (NODES * math.pi))
    deployment = Deployment(base.positions, rc, base.targets, WIDTH, HEIGHT, "random", trial.seed)
    params = NavigationParams(
        listeners=trial.listeners, start=start, beacon=trial.beacon, stepping=trial.stepping
    )
    return Mission(deployment, trial.seed, params)


def _series(row: dict) -> tuple[str, str, int]:
    return row["beacon"], row["stepping"], int(row["listeners"])


def summarize(rows: list[dict]) -> list[dict]:
    """Per series (beacon, stepping, listener count) and density: the reach rate with
    its Wilson interval, R with its t interval, p_i with its bootstrap interval over the
    seeds, Lemma 1 at stops and at the field's minima, conflicts and actuators left on."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        groups[(*_series(row), float(row["density"]))].append(row)
    shares = _shares(rows)
    summary = []
    for (beacon, stepping, listeners, density), group in sorted(groups.items()):
        reached = [r for r in group if r["reached"] == "True"]
        ratios = [number(r["R"]) for r in reached if number(r["R"])]
        r_mean, r_low, r_high = mean_ci(ratios) if ratios else (None, None, None)
        rate, rate_low, rate_high = wilson(len(reached), len(group))
        share = shares.get((beacon, stepping, listeners, density), (None, None, None, 0))
        summary.append(
            {
                "beacon": beacon,
                "stepping": stepping,
                "listeners": listeners,
                "density": density,
                "trials": len(group),
                "reached": rate,
                "reached_low": rate_low,
                "reached_high": rate_high,
                "R_mean": r_mean,
                "R_low": r_low,
                "R_high": r_high,
                "distance_to_target_mean": _mean(r["distance_to_target"] for r in reached),
                "end_to_target_mean": _mean(r["end_to_target"] for r in reached),
                "p_i": share[0],
                "p_i_low": share[1],
                "p_i_high": share[2],
                "p_i_seeds": share[3],
                "steps_mean": _mean(r["steps"] for r in group),
                "lemma1_minima": _total(group, "lemma1_checked"),
                "lemma1_violations": _total(group, "lemma1_violations"),
                "lemma1_field_checked": _total(group, "lemma1_field_checked"),
                "lemma1_field_violations": _total(group, "lemma1_field_violations"),
                "phases_not_fully_on": _total(group, "phases_not_fully_on"),
                "frequency_conflicts": _total(group, "frequency_conflicts"),
                "actuators_on_at_end": _total(group, "actuators_on_at_end"),
            }
        )
    return summary


def _mean(values: Iterable) -> float | None:
    values = [float(v) for v in values]
    return sum(values) / len(values) if values else None


def _total(group: list[dict], column: str) -> int:
    return sum(int(row[column]) for row in group)


def _shares(rows: list[dict]) -> dict[tuple, tuple[float, float, float, int]]:
    """p_i per series and density: the total distance to the target at density i over
    the totals of all densities, for the seeds that reached the target at every density;
    its 95 % interval from resampling those seeds (seeded: the same rows give the same
    interval)."""
    import numpy as np

    densities = sorted({float(row["density"]) for row in rows})
    per_seed: dict[tuple, dict[int, dict[float, float]]] = defaultdict(lambda: defaultdict(dict))
    for row in rows:
        if row["reached"] == "True":
            runs = per_seed[_series(row)][int(row["seed"])]
            runs[float(row["density"])] = float(row["distance_to_target"])
    shares = {}
    for series, by_seed in per_seed.items():
        complete = [
            s for s, by_density in sorted(by_seed.items()) if len(by_density) == len(densities)
        ]
        if not complete:
            continue
        table = np.array([[by_seed[s][d] for d in densities] for s in complete])  # seed x density
        point = table.sum(axis=0) / table.sum()
        rng = np.random.default_rng(0)
        picks = rng.integers(0, len(complete), size=(BOOTSTRAP, len(complete)))
        totals = table[picks].sum(axis=1)  # resample x density
        resampled = totals / totals.sum(axis=1, keepdims=True)
        low, high = np.percentile(resampled, [2.5, 97.5], axis=0)
        for index, density in enumerate(densities):
            shares[(*series, density)] = (
                float(point[index]),
                float(low[index]),
                float(high[index]),
                len(complete),
            )
    return shares


def plot(summary: list[dict], plt):
    """The paper's Fig. 5 (p_i above, R below) and the reach rate, one line per series,
    95 % intervals as error bars; one legend for the three, under them (on none of
    their data): Algorithm 2's series by listener count, then the baselines (dashed)."""
    figure, axes = plt.subplots(3, 1, figsize=(7, 12), dpi=110, sharex=True)
    series: dict[tuple, list[dict]] = defaultdict(list)
    for row in summary:
        series[(row["beacon"], row["stepping"], row["listeners"])].append(row)
    for (beacon, stepping, listeners), rows in sorted(series.items(), key=_legend_order):
        style = "-" if beacon == "triplet" else "--"
        label = f"{listeners} listeners, {stepping} step" + (
            "" if beacon == "triplet" else f" ({beacon} beacon)"
        )
        xs = [r["density"] for r in rows]
        for axis, column in zip(axes, ("p_i", "R", "reached"), strict=True):
            key = "R_mean" if column == "R" else column
            ys = [_nan(r[key]) for r in rows]
            errors = [
                [_nan(r[key]) - _nan(r[f"{column}_low"]) for r in rows],
                [_nan(r[f"{column}_high"]) - _nan(r[key]) for r in rows],
            ]
            axis.errorbar(xs, ys, yerr=errors, fmt=style, marker="o", capsize=2, label=label)
    axes[0].set_ylabel("p_i (share of distance to the target)")
    axes[0].set_title("UGV control (cf. the paper's Fig. 5), 95 % intervals")
    axes[1].set_ylabel("R = d / d*")
    axes[2].set_ylabel("reach rate")
    axes[2].set_xlabel("network density σ")
    for axis in axes:
        axis.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    axes[2].legend(
        handles,
        labels,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.2),
        ncols=2,
        fontsize=7,
        frameon=False,
    )
    return figure


def _legend_order(item: tuple[tuple, list[dict]]) -> tuple:
    """Algorithm 2 (the triplet) first, by stepping and listener count; the baselines
    after it."""
    (beacon, stepping, listeners), _ = item
    return (beacon != "triplet", beacon, stepping, listeners)


def _nan(value) -> float:
    return math.nan if value is None else float(value)
