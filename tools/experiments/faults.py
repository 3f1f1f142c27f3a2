"""The faults sweep: loss x failed nodes x attack x protocol mode, on the paper's field
at each density given."""

from __future__ import annotations

import argparse
import statistics
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.tools.experiments.planning import (
    HEIGHT,
    NODES,
    WIDTH,
    choices,
    field_densities,
    fits,
    floats,
    g,
    numbers,
    seeds,
    words,
)
from wsan_nav.tools.params import NavigationParams
from wsan_nav.tools.security import KINDS, Attack

if TYPE_CHECKING:
    from wsan_nav.tools.mission import Mission
    from wsan_nav.ugv.plant.deployment import Deployment

DEFAULT_DENSITIES = (10.0,)
DEFAULT_TRIALS = 10
DEFAULT_LOSSES = (0.0, 0.1, 0.2)
DEFAULT_FAILS = (0.0, 0.05)
MODES = ("paper", "hardened", "secure")  # secure: hardened and authenticated
ATTACKS = ("none", *KINDS)  # sinkhole at the centre; any other next to the first B
LISTENERS = 8
FIELDS = [
    "key",
    "experiment",
    "density",
    "seed",
    "loss",
    "fail",
    "attack",
    "mode",
    "reached",
    "hijacked",
    "outcome",
    "phases",
    "steps",
    "R",
    "frames",
    "levels_match_bfs",
    "levels_ms",
    "lemma1_violations",
    "lemma1_field_checked",
    "lemma1_field_violations",
    "phases_not_fully_on",
    "recoveries",
    "reachable",
    "frequency_conflicts",
    "actuators_on_at_end",
    "wall_s",
    "commit",
]


@dataclass(frozen=True)
class Trial:
    """One navigation of the default UGV on a connected random field, under faults."""

    experiment: ClassVar[str] = "faults"
    density: float
    seed: int
    loss: float  # loss per delivery
    fail: float  # share of nodes crashing mid-mission (with the current B)
    attack: str  # "none" or an attack kind (tools/security.py)
    mode: str  # one of MODES

    @property
    def key(self) -> str:
        """Everything that defines the trial: the resume key."""
        return (
            f"faults|d={g(self.density)}|s={self.seed}|L={LISTENERS}|b=triplet"
            f"|loss={g(self.loss)}|fail={g(self.fail)}|atk={self.attack}|mode={self.mode}"
        )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--losses", type=floats, default=DEFAULT_LOSSES, help="loss rates (0,0.1,0.2)"
    )
    parser.add_argument(
        "--fails",
        type=floats,
        default=DEFAULT_FAILS,
        help="shares of nodes failing at step 20, with B (0,0.05)",
    )
    parser.add_argument("--attacks", type=words, default=ATTACKS, help=",".join(ATTACKS))
    parser.add_argument("--modes", type=words, default=MODES, help=",".join(MODES))


def plan_from_args(args: argparse.Namespace) -> list[Trial]:
    return plan(
        args.losses, args.fails, args.attacks, args.modes, args.trials, args.seed, args.densities
    )


def plan(
    losses: Iterable[float] = DEFAULT_LOSSES,
    fails: Iterable[float] = DEFAULT_FAILS,
    attacks: Iterable[str] = ATTACKS,
    modes: Iterable[str] = MODES,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    densities: Iterable[float] = DEFAULT_DENSITIES,
) -> list[Trial]:
    """density x loss x failed nodes x attack x protocol mode x seeds, in a fixed
    order; ValueError on any bad value."""
    densities = field_densities(densities)
    losses = numbers("losses", losses, lambda p: 0 <= p <= 1, "in [0, 1]")
    fails = numbers("fails", fails, lambda p: 0 <= p <= 1, "in [0, 1]")
    attacks = choices("attacks", attacks, ATTACKS)
    modes = choices("modes", modes, MODES)
    runs = seeds(trials, seed)
    fits(len(densities) * len(losses) * len(fails) * len(attacks) * len(modes), trials)
    return [
        Trial(density, s, loss, fail, attack, mode)
        for density in densities
        for loss in losses
        for fail in fails
        for attack in attacks
        for mode in modes
        for s in runs
    ]


def run(trial: Trial) -> dict:
    from wsan_nav.bus.factory import resolve_bus_config
    from wsan_nav.tools.mission import run_mission
    from wsan_nav.ugv.plant.deployment import random_deployment

    deployment = random_deployment(
        NODES, WIDTH, HEIGHT, density=trial.density, seed=trial.seed, resample=True
    )
    result = run_mission(_mission(trial, deployment), resolve_bus_config("radio"))
    return {
        "key": trial.key,
        "experiment": "faults",
        "density": trial.density,
        "seed": trial.seed,
        "loss": trial.loss,
        "fail": trial.fail,
        "attack": trial.attack,
        "mode": trial.mode,
        "reached": result.reached and not result.hijacked,
        "hijacked": result.hijacked,
        "outcome": result.outcome,
        "phases": result.phases,
        "steps": result.steps,
        "R": result.R,
        "frames": result.frames,
        "levels_match_bfs": result.levels.levels_match_bfs,
        "levels_ms": result.levels.clock_ms,
        "lemma1_violations": result.lemma1_violations,
        "lemma1_field_checked": result.lemma1_field_checked,
        "lemma1_field_violations": result.lemma1_field_violations,
        "phases_not_fully_on": result.phases_not_fully_on,  # a member's NB_ACTUATE lost, ...
        "recoveries": sum(1 for t in result.triplets if t["end"].startswith("recovery")),
        "reachable": _still_reachable(deployment, result),
        "frequency_conflicts": result.frequency_conflicts,
        "actuators_on_at_end": result.actuators_on_at_end,
        "wall_s": result.wall_s,
    }


def _mission(trial: Trial, deployment: Deployment) -> Mission:
    from wsan_nav.tools.faults import NodeFault
    from wsan_nav.tools.mission import Mission

    node_faults = ()
    if trial.fail:  # B and a share of the others crash at step 20
        node_faults = (
            NodeFault("crash", "B", at_step=20),
            NodeFault("crash", "random", at_step=20, share=trial.fail),
        )
    return Mission(
        deployment,
        trial.seed,
        NavigationParams(listeners=LISTENERS),
        hardened=trial.mode != "paper",
        auth=trial.mode == "secure",
        channel=ChannelFaults(loss=trial.loss),
        faults=node_faults,
        attacks=tuple(_attacks(trial.attack, deployment)),
    )


def _attacks(kind: str, deployment: Deployment) -> list[Attack]:
    """A sinkhole at the field's centre; any other attack next to the node the UGV
    would take for its first B (the lowest level within r_c of its start)."""
    if kind == "none":
        return []
    if kind == "sinkhole":
        return [Attack("sinkhole", WIDTH / 2, HEIGHT / 2)]
    return [Attack(kind, victim=first_b(deployment))]


def first_b(deployment: Deployment) -> int:
    """The node of lowest BFS level within r_c of the default start (lowest id on ties)."""
    import numpy as np

    from wsan_nav.tools.levels import bfs_levels
    from wsan_nav.tools.navigate import default_start

    levels = bfs_levels(deployment)
    start = default_start(deployment, [levels.get(n) for n in range(deployment.n)])
    near = np.flatnonzero(
        np.linalg.norm(deployment.positions - np.array(start), axis=1) <= deployment.rc
    )
    reachable = [int(n) for n in near if levels.get(int(n)) is not None]
    return min(reachable or [int(n) for n in near], key=lambda n: (levels.get(n, 1 << 30), n))


def _still_reachable(deployment: Deployment, result) -> bool:
    """Could the UGV, where it ended, still reach a target through surviving nodes?"""
    import numpy as np

    from wsan_nav.tools.levels import bfs_levels

    graph = deployment.graph.copy()
    graph.remove_nodes_from(
        {event["node"] for event in result.faults.get("applied", []) if event["kind"] != "reboot"}
    )
    levels = bfs_levels(deployment, graph)
    distance = np.linalg.norm(deployment.positions - np.array(result.end), axis=1)
    return any(levels.get(int(n)) is not None for n in np.flatnonzero(distance <= deployment.rc))


def summarize(rows: list[dict]) -> list[dict]:
    """Per mode, attack, failed share, loss and density: success (of all runs, and of
    those where the target could still be reached), hijacks, R, extra frames."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        group = (row["mode"], row["attack"], float(row["fail"]), float(row["loss"]))
        groups[(*group, float(row["density"]))].append(row)
    clean = {  # the fault-free paper run of each field: what "extra frames" is measured from
        _field(row): float(row["frames"])
        for row in rows
        if row["mode"] == "paper"
        and row["attack"] == "none"
        and float(row["loss"]) == 0
        and float(row["fail"]) == 0
    }
    summary = []
    for (mode, attack, fail, loss, density), group in sorted(groups.items()):
        ratios = [
            float(r["R"]) for r in group if r["reached"] == "True" and r["R"] not in ("", "None")
        ]
        extra = [float(r["frames"]) / clean[_field(r)] - 1 for r in group if _field(r) in clean]
        summary.append(
            {
                "mode": mode,
                "attack": attack,
                "fail": fail,
                "loss": loss,
                "density": density,
                "trials": len(group),
                "success": sum(r["reached"] == "True" for r in group) / len(group),
                "success_reachable": _share(
                    [r["reached"] == "True" for r in group if r.get("reachable", "True") == "True"]
                ),
                "hijacked": sum(r["hijacked"] == "True" for r in group) / len(group),
                "R_mean": statistics.mean(ratios) if ratios else None,
                "extra_frames": statistics.mean(extra) if extra else None,
                "levels_ms": statistics.mean(float(r["levels_ms"]) for r in group),
                "levels_bfs": sum(r["levels_match_bfs"] == "True" for r in group) / len(group),
                "conflicts_mean": statistics.mean(int(r["frequency_conflicts"]) for r in group),
                "left_on": sum(int(r["actuators_on_at_end"]) for r in group),
                "not_fully_on": sum(int(r["phases_not_fully_on"]) for r in group),
                "lemma1_field_violations": sum(int(r["lemma1_field_violations"]) for r in group),
            }
        )
    return summary


def _field(row: dict) -> tuple[str, str]:
    """A row's field: its density and seed."""
    return row["density"], row["seed"]


def _share(flags: list[bool]) -> float | None:
    return sum(flags) / len(flags) if flags else None


def plot(summary: list[dict], plt):
    """Success against loss: one panel per attack and failed share, a line per mode."""
    panels = sorted({(row["attack"], row["fail"]) for row in summary})
    figure, grid = plt.subplots(
        1, len(panels), figsize=(4.2 * len(panels), 4), dpi=110, sharey=True, squeeze=False
    )
    densities = sorted({row["density"] for row in summary})
    for axes, (attack, fail) in zip(grid[0], panels, strict=True):
        for mode in MODES:
            for density in densities:
                rows = [
                    r
                    for r in summary
                    if (r["attack"], r["fail"], r["mode"], r["density"])
                    == (attack, fail, mode, density)
                ]
                if rows:
                    axes.plot(
                        [r["loss"] for r in rows],
                        [r["success"] for r in rows],
                        marker="o",
                        label=mode if len(densities) == 1 else f"{mode}, σ = {density:g}",
                    )
        axes.set_title(f"attack {attack}, {100 * fail:g}% nodes fail", fontsize=9)
        axes.set_xlabel("loss per delivery")
        axes.grid(alpha=0.3)
    grid[0][0].set_ylabel("target reached (share of runs)")
    grid[0][0].legend(fontsize=8)
    return figure
