"""Experiments of the paper's evaluation: Fig. 4 and Fig. 5 as reproducible sweeps.

Every trial is defined by its parameters and seed, so a sweep is reproducible, runs
on any ``concurrent.futures`` executor (processes here, or a Dask cluster through
``distributed.Client.get_executor()``), and resumes: finished trials are read back
from the results CSV and skipped.
"""

from __future__ import annotations

import csv
import math
import statistics
import sys
from collections import defaultdict
from collections.abc import Iterable
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.tools.faults import parse_fault
from wsan_nav.tools.levels import bfs_levels, run_levels
from wsan_nav.tools.navigate import NavigationParams, default_start, run_navigation
from wsan_nav.tools.security import parse_attack
from wsan_nav.ugv.plant.deployment import Deployment, random_deployment

NODES, WIDTH, HEIGHT = 400, 800.0, 600.0  # the paper's field
DEFAULT_DENSITIES = (6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.0, 22.0, 24.0)
DEFAULT_LISTENERS = (4, 8, 16, 32)
BASELINE_LISTENERS = 8

FIELDS = {
    "fig4": [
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
    ],
    "faults": [
        "key",
        "experiment",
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
        "recoveries",
        "reachable",
        "wall_s",
    ],
    "fig5": [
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
    ],
}


@dataclass(frozen=True)
class Trial:
    """One emulated run of a sweep."""

    experiment: str
    density: float
    seed: int
    listeners: int = 0
    beacon: str = "triplet"
    base_density: float = 0.0  # fig5: the sparsest density, fixing topology and start
    loss: float = 0.0  # faults: loss per delivery
    fail: float = 0.0  # faults: share of nodes crashing mid-mission (with the current B)
    attack: str = "none"  # faults: "none" or "sinkhole"
    mode: str = "paper"  # faults: "paper", "hardened" or "secure" (hardened + auth)

    @property
    def key(self) -> str:
        """A unique, stable name: the resume key."""
        key = (
            f"{self.experiment}|d={self.density:g}|s={self.seed}|L={self.listeners}|b={self.beacon}"
        )
        if self.experiment == "faults":
            key += f"|loss={self.loss:g}|fail={self.fail:g}|atk={self.attack}|mode={self.mode}"
        return key


MODES = ("paper", "hardened", "secure")


def plan_faults(
    losses: Iterable[float] = (0.0, 0.1, 0.2),
    fails: Iterable[float] = (0.0, 0.05),
    attacks: Iterable[str] = ("none", "sinkhole"),
    modes: Iterable[str] = MODES,
    trials: int = 10,
    seed: int = 0,
) -> list[Trial]:
    """The faults sweep: loss x failed nodes x attack x protocol mode x seeds."""
    if trials < 1:
        raise ValueError("trials must be at least 1")
    for mode in modes:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; choose from {', '.join(MODES)}")
    for attack in attacks:
        if attack not in ("none", "sinkhole"):
            raise ValueError(f"unknown attack {attack!r}: none or sinkhole")
    return [
        Trial("faults", DEFAULT_FAULT_DENSITY, s, 8, "triplet", 0.0, loss, fail, attack, mode)
        for loss in losses
        for fail in fails
        for attack in attacks
        for mode in modes
        for s in range(seed, seed + trials)
    ]


DEFAULT_FAULT_DENSITY = 10.0


def plan(
    experiment: str,
    densities: Iterable[float] = DEFAULT_DENSITIES,
    trials: int = 100,
    listeners: Iterable[int] = DEFAULT_LISTENERS,
    baseline: bool = True,
    seed: int = 0,
) -> list[Trial]:
    """Every trial of a sweep, in a fixed order."""
    densities = sorted(float(d) for d in densities)
    if not densities or min(densities) <= 0:
        raise ValueError("densities must be positive")
    if trials < 1:
        raise ValueError("trials must be at least 1")
    seeds = range(seed, seed + trials)
    if experiment == "fig4":
        return [Trial("fig4", d, s) for d in densities for s in seeds]
    if experiment != "fig5":
        raise ValueError(f"unknown experiment {experiment!r}")
    counts = sorted(set(listeners))
    if not counts or min(counts) < 3 or max(counts) > 64:
        raise ValueError("listener counts must be 3..64")
    base = densities[0]
    runs = [
        Trial("fig5", d, s, n, "triplet", base) for n in counts for d in densities for s in seeds
    ]
    if baseline:
        runs += [
            Trial("fig5", d, s, BASELINE_LISTENERS, "single", base)
            for d in densities
            for s in seeds
        ]
    return runs


def run_trial(trial: Trial) -> dict:
    """Run one trial (in whatever process the executor chose) and return its CSV row."""
    if trial.experiment == "faults":
        return _run_fault_trial(trial)
    if trial.experiment == "fig4":
        # sparse random fields are rarely connected: count the nodes that can reach a target
        deployment = random_deployment(NODES, WIDTH, HEIGHT, density=trial.density, seed=trial.seed)
        result = run_levels(deployment, resolve_bus_config("radio"), "sched", trial.seed)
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
    # fig5: one topology per seed and the same start at every density: near the edge, in
    # the target's component at the sparsest density (so at every denser one too)
    base = random_deployment(NODES, WIDTH, HEIGHT, density=trial.base_density, seed=trial.seed)
    reached = bfs_levels(base)
    start = default_start(base, [reached.get(node) for node in range(base.n)])
    rc = math.sqrt(trial.density * WIDTH * HEIGHT / (NODES * math.pi))
    deployment = Deployment(base.positions, rc, base.targets, WIDTH, HEIGHT, "random", trial.seed)
    params = NavigationParams(
        listeners=trial.listeners, start=start, single_beacon=trial.beacon == "single"
    )
    result = run_navigation(deployment, resolve_bus_config("radio"), "sched", trial.seed, params)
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


def _run_fault_trial(trial: Trial) -> dict:
    deployment = random_deployment(
        NODES, WIDTH, HEIGHT, density=trial.density, seed=trial.seed, resample=True
    )
    node_faults = []
    if trial.fail:
        node_faults = [
            parse_fault("crash:B@step20"),
            parse_fault(f"crash:random{100 * trial.fail:g}%@step20"),
        ]
    attacks = (
        [parse_attack(f"sinkhole@{WIDTH / 2:g},{HEIGHT / 2:g}")]
        if trial.attack == "sinkhole"
        else []
    )
    result = run_navigation(
        deployment,
        resolve_bus_config("radio"),
        "sched",
        trial.seed,
        faults=ChannelFaults(loss=trial.loss),
        node_faults=node_faults,
        hardened=trial.mode != "paper",
        attacks=attacks,
        auth=trial.mode == "secure",
    )
    return {
        "key": trial.key,
        "experiment": "faults",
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
        "recoveries": sum(1 for t in result.triplets if t["end"].startswith("recovery")),
        "reachable": _still_reachable(deployment, result),
        "wall_s": result.wall_s,
    }


def _still_reachable(deployment: Deployment, result) -> bool:
    """Could the UGV, where it ended, still reach a target through surviving nodes?"""
    graph = deployment.graph.copy()
    graph.remove_nodes_from(
        {event["node"] for event in result.faults.get("applied", []) if event["kind"] != "reboot"}
    )
    levels = bfs_levels(deployment, graph)
    distance = np.linalg.norm(deployment.positions - np.array(result.end), axis=1)
    return any(levels.get(int(n)) is not None for n in np.flatnonzero(distance <= deployment.rc))


def read_results(path: Path) -> list[dict]:
    """Finished rows of a results CSV (a torn last line from an interruption is skipped)."""
    if not path.exists():
        return []
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    return [row for row in rows if row.get("key") and row.get("wall_s")]


def run_sweep(
    trials: list[Trial],
    out_dir: Path,
    workers: int = 1,
    executor: Executor | None = None,
    progress: bool = True,
) -> list[dict]:
    """Run the trials not yet in ``out_dir/results.csv``, appending each as it ends."""
    if not trials:
        return []
    experiment = trials[0].experiment
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "results.csv"
    finished = read_results(path)
    if path.exists() and not path.read_bytes().endswith(b"\n"):
        _rewrite(path, experiment, finished)  # drop a line torn by an interruption
    done = {row["key"] for row in finished}
    todo = [trial for trial in trials if trial.key not in done]
    fresh = not path.exists() or path.stat().st_size == 0
    with path.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, FIELDS[experiment])
        if fresh:
            writer.writeheader()
        bar = tqdm(
            total=len(trials),
            initial=len(trials) - len(todo),
            disable=not progress,
            file=sys.stderr,
            desc=experiment,
            unit="trial",
        )
        own = None
        if executor is None and workers > 1:
            executor = own = ProcessPoolExecutor(max_workers=workers)
        try:
            if executor is None:
                for trial in todo:
                    writer.writerow(run_trial(trial))
                    handle.flush()
                    bar.update()
            else:
                futures = [executor.submit(run_trial, trial) for trial in todo]
                for future in as_completed(futures):
                    writer.writerow(future.result())
                    handle.flush()
                    bar.update()
        finally:
            bar.close()
            if own is not None:
                own.shutdown(cancel_futures=True)
    keys = {trial.key for trial in trials}
    return [row for row in read_results(path) if row["key"] in keys]


def _rewrite(path: Path, experiment: str, rows: list[dict]) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, FIELDS[experiment])
        writer.writeheader()
        writer.writerows(rows)


def _number(value: str) -> float | None:
    return None if value in ("", "None") else float(value)


def summarize(rows: list[dict]) -> list[dict]:
    """Aggregates per density (fig4: messages per node that can reach a target) or per
    beacon, listeners and density (fig5)."""
    if not rows:
        return []
    if rows[0]["experiment"] == "faults":
        return _summarize_faults(rows)
    if rows[0]["experiment"] == "fig4":
        groups: dict[tuple, list[float]] = defaultdict(list)
        for row in rows:
            groups[(float(row["density"]),)].append(float(row["messages_per_node"]))
        return [
            {
                "density": d,
                "trials": len(v),
                "mean": statistics.mean(v),
                "std": statistics.pstdev(v),
                "min": min(v),
                "max": max(v),
            }
            for (d,), v in sorted(groups.items())
        ]
    by_run: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        by_run[(row["beacon"], int(row["listeners"]), float(row["density"]))].append(row)
    # p_i: per seed, the share of the distance travelled at each density
    shares: dict[tuple, list[float]] = defaultdict(list)
    per_seed: dict[tuple, dict[float, float]] = defaultdict(dict)
    densities = sorted({float(row["density"]) for row in rows})
    for row in rows:
        if row["reached"] == "True":
            per_seed[(row["beacon"], int(row["listeners"]), int(row["seed"]))][
                float(row["density"])
            ] = float(row["distance"])
    for (beacon, listeners, _), by_density in per_seed.items():
        total = sum(by_density.values())
        if len(by_density) == len(densities) and total > 0:  # (0: started at the target)
            for density, distance in by_density.items():
                shares[(beacon, listeners, density)].append(distance / total)
    summary = []
    for (beacon, listeners, density), group in sorted(by_run.items()):
        ratios = [_number(r["R"]) for r in group if r["reached"] == "True" and _number(r["R"])]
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


def _summarize_faults(rows: list[dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        groups[(row["mode"], row["attack"], float(row["fail"]), float(row["loss"]))].append(row)
    clean = {  # the fault-free paper run of each seed: what "extra frames" is measured from
        row["seed"]: float(row["frames"])
        for row in rows
        if row["mode"] == "paper"
        and row["attack"] == "none"
        and float(row["loss"]) == 0
        and float(row["fail"]) == 0
    }
    summary = []
    for (mode, attack, fail, loss), group in sorted(groups.items()):
        ratios = [
            float(r["R"]) for r in group if r["reached"] == "True" and r["R"] not in ("", "None")
        ]
        extra = [float(r["frames"]) / clean[r["seed"]] - 1 for r in group if r["seed"] in clean]
        summary.append(
            {
                "mode": mode,
                "attack": attack,
                "fail": fail,
                "loss": loss,
                "trials": len(group),
                "success": sum(r["reached"] == "True" for r in group) / len(group),
                # of the runs where the target could still be reached
                "success_reachable": _share(
                    [r["reached"] == "True" for r in group if r.get("reachable", "True") == "True"]
                ),
                "hijacked": sum(r["hijacked"] == "True" for r in group) / len(group),
                "R_mean": statistics.mean(ratios) if ratios else None,
                "extra_frames": statistics.mean(extra) if extra else None,
                "levels_ms": statistics.mean(float(r["levels_ms"]) for r in group),
                "levels_bfs": sum(r["levels_match_bfs"] == "True" for r in group) / len(group),
            }
        )
    return summary


def _share(flags: list[bool]) -> float | None:
    return sum(flags) / len(flags) if flags else None


def write_outputs(summary: list[dict], out_dir: Path, experiment: str, elapsed_s: float) -> None:
    """summary.csv, summary.md and the PNG that mirrors the paper's figure."""
    if not summary:
        return
    with (out_dir / "summary.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, list(summary[0]))
        writer.writeheader()
        writer.writerows(summary)
    columns = list(summary[0])
    lines = [
        f"# {experiment}: {len(summary)} groups ({elapsed_s:.0f} s this run)",
        "",
        "| " + " | ".join(columns) + " |",
        "|" + "---|" * len(columns),
    ]
    for row in summary:
        lines.append("| " + " | ".join(_cell(row[c]) for c in columns) + " |")
    (out_dir / "summary.md").write_text("\n".join(lines) + "\n")
    _plot(summary, out_dir, experiment)


def _cell(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "-" if value is None else str(value)


def _plot(summary: list[dict], out_dir: Path, experiment: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if experiment == "faults":
        panels = sorted({(row["attack"], row["fail"]) for row in summary})
        figure, grid = plt.subplots(
            1, len(panels), figsize=(4.2 * len(panels), 4), dpi=110, sharey=True, squeeze=False
        )
        for axes, (attack, fail) in zip(grid[0], panels, strict=True):
            for mode in MODES:
                rows = [
                    r
                    for r in summary
                    if (r["attack"], r["fail"], r["mode"]) == (attack, fail, mode)
                ]
                if rows:
                    axes.plot(
                        [r["loss"] for r in rows],
                        [r["success"] for r in rows],
                        marker="o",
                        label=mode,
                    )
            axes.set_title(f"attack {attack}, {100 * fail:g}% nodes fail", fontsize=9)
            axes.set_xlabel("loss per delivery")
            axes.grid(alpha=0.3)
        grid[0][0].set_ylabel("target reached (share of runs)")
        grid[0][0].legend(fontsize=8)
    elif experiment == "fig4":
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
    else:
        figure, (upper, lower) = plt.subplots(2, 1, figsize=(7, 8), dpi=110, sharex=True)
        series: dict[tuple, list[dict]] = defaultdict(list)
        for row in summary:
            series[(row["beacon"], row["listeners"])].append(row)
        for (beacon, listeners), rows in sorted(series.items()):
            style = "--" if beacon == "single" else "-"
            label = f"{listeners} listeners" + (" (single beacon)" if beacon == "single" else "")
            xs = [r["density"] for r in rows]
            upper.plot(
                xs,
                [r["p_i"] if r["p_i"] is not None else math.nan for r in rows],
                style,
                marker="o",
                label=label,
            )
            lower.plot(
                xs,
                [r["R_mean"] if r["R_mean"] is not None else math.nan for r in rows],
                style,
                marker="o",
                label=label,
            )
        upper.set_ylabel("p_i (share of distance)")
        upper.set_title("UGV control (cf. the paper's Fig. 5)")
        lower.set_ylabel("R = d / d*")
        lower.set_xlabel("network density σ")
        for axes in (upper, lower):
            axes.grid(alpha=0.3)
            axes.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(out_dir / f"{experiment}.png")
    plt.close(figure)
