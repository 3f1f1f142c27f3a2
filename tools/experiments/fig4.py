"""Fig. 4: Algorithm 1's messages per node against the network's density."""

from __future__ import annotations

import argparse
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
    seeds,
)
from wsan_nav.tools.mission import Mission, run_mission_levels
from wsan_nav.tools.navigate import NavigationParams
from wsan_nav.ugv.plant.deployment import random_deployment

HELP = "Algorithm 1 messages per node vs density"
DEFAULT_DENSITIES = FIGURE_DENSITIES
DEFAULT_TRIALS = 100
FIELDS = [
    "key",
    "experiment",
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
    """Algorithm 1 on one random field of the paper's size."""

    experiment: ClassVar[str] = "fig4"
    density: float
    seed: int

    @property
    def key(self) -> str:
        """Everything that defines the trial: the resume key."""
        return f"fig4|d={g(self.density)}|s={self.seed}|L=0|b=triplet"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """fig4 has only the options every experiment has."""


def plan_from_args(args: argparse.Namespace) -> list[Trial]:
    return plan(args.densities, args.trials, args.seed)


def plan(
    densities: Iterable[float] = DEFAULT_DENSITIES, trials: int = DEFAULT_TRIALS, seed: int = 0
) -> list[Trial]:
    """Every trial, in a fixed order; ValueError on any bad value."""
    densities = field_densities(densities)
    runs = seeds(trials, seed)
    fits(len(densities) * len(runs), trials)
    return [Trial(density, s) for density in densities for s in runs]


def run(trial: Trial) -> dict:
    # sparse random fields are rarely connected: count the nodes that can reach a target
    deployment = random_deployment(NODES, WIDTH, HEIGHT, density=trial.density, seed=trial.seed)
    mission = Mission(deployment, trial.seed, NavigationParams())
    result = run_mission_levels(mission, resolve_bus_config("radio"))
    reachable = result.nodes - result.unreachable
    return {
        "key": trial.key,
        "experiment": "fig4",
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
    """Per density: messages per node that can reach a target."""
    groups: dict[float, list[float]] = defaultdict(list)
    for row in rows:
        groups[float(row["density"])].append(float(row["messages_per_node"]))
    return [
        {
            "density": density,
            "trials": len(values),
            "mean": statistics.mean(values),
            "std": statistics.pstdev(values),
            "min": min(values),
            "max": max(values),
        }
        for density, values in sorted(groups.items())
    ]


def plot(summary: list[dict], plt):
    """The paper's Fig. 4: mean ± sd, and the range, per density."""
    figure, axes = plt.subplots(figsize=(7, 4.5), dpi=110)
    densities = [row["density"] for row in summary]
    axes.errorbar(
        densities,
        [row["mean"] for row in summary],
        yerr=[row["std"] for row in summary],
        marker="o",
        capsize=3,
        label=f"mean ± sd over {summary[0]['trials']} trials",
    )
    axes.fill_between(
        densities,
        [row["min"] for row in summary],
        [row["max"] for row in summary],
        alpha=0.15,
        label="min..max",
    )
    axes.set_xlabel("network density σ")
    axes.set_ylabel("messages sent per node")
    axes.set_title("Algorithm 1: messages per node (cf. the paper's Fig. 4)")
    axes.legend()
    axes.grid(alpha=0.3)
    return figure
