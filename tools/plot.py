"""The path picture, like the paper's Fig. 3 (matplotlib, no screen needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from wsan_nav.tools.files import atomic_output  # noqa: E402
from wsan_nav.tools.navigate import NavigationResult  # noqa: E402
from wsan_nav.ugv.plant.deployment import Deployment  # noqa: E402


def device_positions(deployment: Deployment, result: NavigationResult) -> np.ndarray:
    """Where every id a triplet may name stands: the field's nodes, then the nodes of
    attackers (a sinkhole has an id and a place of its own)."""
    attackers = result.levels.attackers
    extra = sorted((row["id"], row["x"], row["y"]) for row in attackers if "id" in row)
    if [row[0] for row in extra] != list(range(deployment.n, deployment.n + len(extra))):
        raise ValueError("attackers' node ids must follow the field's")
    return np.vstack([deployment.positions, [(x, y) for _, x, y in extra] or np.empty((0, 2))])


def plot_navigation(deployment: Deployment, result: NavigationResult, out: str | Path) -> None:
    """Nodes with levels, edges, the target (star), attackers (red crosses), start and
    end (boxes), the UGV's path, and each phase's triplet A, B, C; written atomically
    in the format the suffix names."""
    positions = device_positions(deployment, result)
    levels = result.levels.levels
    width, height = deployment.width, deployment.height
    figure, axes = plt.subplots(figsize=(11, 11 * height / width + 0.6), dpi=110)
    edges = [(positions[u], positions[v]) for u, v in deployment.graph.edges()]
    axes.add_collection(LineCollection(edges, colors="0.82", linewidths=0.5, zorder=1))
    field = deployment.positions
    axes.scatter(field[:, 0], field[:, 1], s=9, c="0.35", zorder=2)
    if deployment.n <= 800:
        for node, (x, y) in enumerate(field):
            label = "-" if levels[node] is None else str(levels[node])
            axes.annotate(
                label,
                (x, y),
                xytext=(2, 2),
                textcoords="offset points",
                fontsize=6,
                color="0.3",
                zorder=3,
            )
    colours = plt.cm.viridis(
        [i / max(1, len(result.triplets) - 1) for i in range(len(result.triplets))]
    )
    for triplet, colour in zip(result.triplets, colours, strict=True):
        members = [triplet[role] for role in ("A", "B", "C") if triplet[role] is not None]
        xy = positions[members]
        closed = list(xy) + [xy[0]]
        axes.plot(*zip(*closed, strict=True), color=colour, linewidth=1.0, alpha=0.8, zorder=4)
        axes.scatter(xy[:, 0], xy[:, 1], s=40, facecolors="none", edgecolors=[colour], zorder=5)
    path = result.path
    axes.plot(
        [p[0] for p in path],
        [p[1] for p in path],
        color="tab:red",
        linewidth=1.6,
        label=f"{_name(result)} path (d = {result.distance:.0f}, R = {result.R or 0:.3f})",
        zorder=6,
    )
    for minimum in result.minima:
        axes.plot(minimum["x"], minimum["y"], marker="o", markersize=3, color="tab:red", zorder=7)
    _other_ugvs(axes, result)
    targets = positions[list(deployment.targets)]
    axes.scatter(
        targets[:, 0],
        targets[:, 1],
        marker="*",
        s=260,
        c="gold",
        edgecolors="k",
        label="target",
        zorder=8,
    )
    for point, name in ((result.start, "start"), (result.end, "end")):
        axes.scatter([point[0]], [point[1]], marker="s", s=90, c="k", zorder=9)
        axes.annotate(name, point, xytext=(6, -10), textcoords="offset points", fontsize=9)
    hostile = positions[deployment.n :]
    if len(hostile):
        axes.scatter(
            hostile[:, 0], hostile[:, 1], marker="X", s=160, c="tab:red", label="attacker", zorder=8
        )
    axes.set_xlim(-0.03 * width, 1.03 * width)
    axes.set_ylim(-0.03 * height, 1.03 * height)
    axes.set_aspect("equal")
    status = "reached" if result.reached else result.outcome
    axes.set_title(
        f"{deployment.n} nodes, density {deployment.density:.1f}, "
        f"{result.params['listeners']} listeners: {status} in {result.phases} phases, "
        f"{result.steps} steps; Lemma 1 violations {result.lemma1_violations}"
    )
    axes.legend(loc="upper right", fontsize=8)
    figure.tight_layout()
    with atomic_output(out, "wb") as handle:
        figure.savefig(handle, format=Path(out).suffix.lstrip(".").lower())
    plt.close(figure)


def _name(result: NavigationResult) -> str:
    """The first UGV's name: its id when there are others."""
    return f"UGV {result.params['ugv_id']}" if len(result.ugvs) > 1 else "UGV"


def _other_ugvs(axes, result: NavigationResult) -> None:
    """The paths of the UGVs after the first (``--ugvs``), each its own colour."""
    for row, colour in zip(result.ugvs[1:], ("tab:blue", "tab:green", "tab:purple"), strict=False):
        xs, ys = zip(*row["path"], strict=True)
        r_text = "n/a" if row["R"] is None else f"{row['R']:.3f}"
        label = f"UGV {row['ugv_id']} path (d = {row['distance']:.0f}, R = {r_text})"
        axes.plot(xs, ys, color=colour, linewidth=1.6, label=label, zorder=6)
        for point in (row["start"], row["end"]):
            axes.scatter([point[0]], [point[1]], marker="s", s=60, c=colour, zorder=9)
