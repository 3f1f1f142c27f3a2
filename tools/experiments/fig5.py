"""Fig. 5: the path ratio R and the shares p_i against density, per listener count,
with the single-beacon baseline."""

from __future__ import annotations

import argparse
import math
import statistics
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from typing import ClassVar

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.tools.experiments.planning import (
    FIGURE_DENSITIES,
    HEIGHT,
    NODES,
    WIDTH,
    field_densities,
    fits,
    g,
    ints,
    listed,
    number,
    seeds,
)
from wsan_nav.tools.levels import bfs_levels
from wsan_nav.tools.mission import Mission, run_mission
from wsan_nav.tools.navigate import NavigationParams, default_start
from wsan_nav.ugv.plant.deployment import Deployment, random_deployment

HELP = "R and p_i vs density per listener count, with the baseline"
DEFAULT_DENSITIES = FIGURE_DENSITIES
DEFAULT_TRIALS = 100
DEFAULT_LISTENERS = (4, 8, 16, 32)
BASELINE_LISTENERS = 8
FIELDS = [
    "key",
    "experiment",
    "density",
    "seed",
    "listeners",
    "beacon",
    "base_density",
    "reached",
    "outcome",
    "phases",
    "steps",
    "distance",
    "shortest",
    "R",
    "straight",
    "lemma1_violations",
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
    beacon: str  # "triplet" (Algorithm 2) or "single" (the baseline)
    base_density: float  # the sparsest density, fixing topology and start

    @property
    def key(self) -> str:
        """Everything that defines the trial (another base density is another topology
        and start): the resume key."""
        return (
            f"fig5|d={g(self.density)}|s={self.seed}|L={self.listeners}|b={self.beacon}"
            f"|base={g(self.base_density)}"
        )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listeners", type=ints, default=DEFAULT_LISTENERS, help="listener counts (4,8,16,32)"
    )
    parser.add_argument(
        "--no-baseline", action="store_true", help="skip the single-beacon baseline"
    )


def plan_from_args(args: argparse.Namespace) -> list[Trial]:
    return plan(args.densities, args.trials, args.listeners, not args.no_baseline, args.seed)


def plan(
    densities: Iterable[float] = DEFAULT_DENSITIES,
    trials: int = DEFAULT_TRIALS,
    listeners: Iterable[int] = DEFAULT_LISTENERS,
    baseline: bool = True,
    seed: int = 0,
) -> list[Trial]:
    """Every trial, in a fixed order; ValueError on any bad value."""
    densities = field_densities(densities)
    runs = seeds(trials, seed)
    counts = sorted(set(listeners))
    fits(len(densities) * len(runs) * (len(counts) + baseline), trials)
    if not counts or not all(isinstance(n, int) and 3 <= n <= 64 for n in counts):
        raise ValueError(f"listeners must be integers 3..64, got {listed(counts)}")
    base = densities[0]
    plan = [Trial(d, s, n, "triplet", base) for n in counts for d in densities for s in runs]
    if baseline:
        plan += [Trial(d, s, BASELINE_LISTENERS, "single", base) for d in densities for s in runs]
    return plan


def run(trial: Trial) -> dict:
    result = run_mission(_mission(trial), resolve_bus_config("radio"))
    return {
        "key": trial.key,
        "experiment": "fig5",
        "density": trial.density,
        "seed": trial.seed,
        "listeners": trial.listeners,
        "beacon": trial.beacon,
        "base_density": trial.base_density,
        "reached": result.reached,
        "outcome": result.outcome,
        "phases": result.phases,
        "steps": result.steps,
        "distance": result.distance,
        "shortest": result.shortest,
        "R": result.R,
        "straight": result.straight,
        "lemma1_violations": result.lemma1_violations,
        "frames": result.frames,
        "wall_s": result.wall_s,
    }


def _mission(trial: Trial) -> Mission:
    """One topology per seed and the same start at every density: near the edge, in the
    target's component at the sparsest density (so at every denser one too)."""
    base = random_deployment(NODES, WIDTH, HEIGHT, density=trial.base_density, seed=trial.seed)
    reached = bfs_levels(base)
    start = default_start(base, [reached.get(node) for node in range(base.n)])
    rc = math.sqrt(trial.density * WIDTH * HEIGHT / (NODES * math.pi))
    deployment = Deployment(base.positions, rc, base.targets, WIDTH, HEIGHT, "random", trial.seed)
    params = NavigationParams(
        listeners=trial.listeners, start=start, single_beacon=trial.beacon == "single"
    )
    return Mission(deployment, trial.seed, params)


def summarize(rows: list[dict]) -> list[dict]:
    """Per beacon, listener count and density: success, R, distance and p_i (per seed,
    the share of the distance travelled at each density)."""
    by_run: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        by_run[(row["beacon"], int(row["listeners"]), float(row["density"]))].append(row)
    shares = _shares(rows)
    summary = []
    for (beacon, listeners, density), group in sorted(by_run.items()):
        ratios = [number(r["R"]) for r in group if r["reached"] == "True" and number(r["R"])]
        share = shares.get((beacon, listeners, density), [])
        summary.append(
            {
                "beacon": beacon,
                "listeners": listeners,
                "density": density,
                "trials": len(group),
                "reached": sum(r["reached"] == "True" for r in group) / len(group),
                "R_mean": statistics.mean(ratios) if ratios else None,
                "R_std": statistics.pstdev(ratios) if ratios else None,
                "distance_mean": statistics.mean(float(r["distance"]) for r in group),
                "p_i": statistics.mean(share) if share else None,
                "lemma1_violations": sum(int(r["lemma1_violations"]) for r in group),
            }
        )
    return summary


def _shares(rows: list[dict]) -> dict[tuple, list[float]]:
    """Per (beacon, listeners, density), each seed's share of its distance over all
    densities (seeds that reached the target at every density)."""
    densities = {float(row["density"]) for row in rows}
    per_seed: dict[tuple, dict[float, float]] = defaultdict(dict)
    for row in rows:
        if row["reached"] == "True":
            run = (row["beacon"], int(row["listeners"]), int(row["seed"]))
            per_seed[run][float(row["density"])] = float(row["distance"])
    shares: dict[tuple, list[float]] = defaultdict(list)
    for (beacon, listeners, _), by_density in per_seed.items():
        total = sum(by_density.values())
        if len(by_density) == len(densities) and total > 0:  # (0: started at the target)
            for density, distance in by_density.items():
                shares[(beacon, listeners, density)].append(distance / total)
    return shares


def plot(summary: list[dict], plt):
    """The paper's Fig. 5: p_i above, R below, one line per listener count."""
    figure, (upper, lower) = plt.subplots(2, 1, figsize=(7, 8), dpi=110, sharex=True)
    series: dict[tuple, list[dict]] = defaultdict(list)
    for row in summary:
        series[(row["beacon"], row["listeners"])].append(row)
    for (beacon, listeners), rows in sorted(series.items()):
        style = "--" if beacon == "single" else "-"
        label = f"{listeners} listeners" + (" (single beacon)" if beacon == "single" else "")
        xs = [r["density"] for r in rows]
        for axes, column in ((upper, "p_i"), (lower, "R_mean")):
            ys = [math.nan if r[column] is None else r[column] for r in rows]
            axes.plot(xs, ys, style, marker="o", label=label)
    upper.set_ylabel("p_i (share of distance)")
    upper.set_title("UGV control (cf. the paper's Fig. 5)")
    lower.set_ylabel("R = d / d*")
    lower.set_xlabel("network density σ")
    for axes in (upper, lower):
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
    return figure
