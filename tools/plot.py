"""The path picture, like the paper's Fig. 3 (matplotlib, no screen needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import colormaps  # noqa: E402
from matplotlib.cm import ScalarMappable  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from wsan_nav.tools.files import atomic_output  # noqa: E402
from wsan_nav.tools.navigate import NavigationResult  # noqa: E402
from wsan_nav.tools.view.figure import whole_ticks  # noqa: E402
from wsan_nav.ugv.plant.deployment import Deployment  # noqa: E402


def device_positions(deployment: Deployment, result: NavigationResult) -> np.ndarray:
    """Where every id a triplet may name stands: the field's nodes, then the nodes of
    attackers (a sinkhole has an id and a place of its own)."""
    attackers = result.levels.attackers
    extra = sorted((row["id"], row["x"], row["y"]) for row in attackers if "id" in row)
    if [row[0] for row in extra] != list(range(deployment.n, deployment.n + len(extra))):
        raise ValueError("attackers' node ids must follow the field's")
    return np.vstack([deployment.positions, [(x, y) for _, x, y in extra] or np.empty((0, 2))])


#: the field's coordinates: the paper gives none (r_c, d and d* are in the same units)
UNITS = "field units"


def plot_navigation(deployment: Deployment, result: NavigationResult, out: str | Path) -> None:
    """The path picture (``navigation_figure``), written atomically in the format the
    suffix names."""
    figure = navigation_figure(deployment, result)
    with atomic_output(out, "wb") as handle:
        figure.savefig(handle, format=Path(out).suffix.lstrip(".").lower())
    plt.close(figure)


def navigation_figure(deployment: Deployment, result: NavigationResult):
    """Nodes with levels, edges, the target (star), attackers (red crosses), start and
    end (boxes), the UGV's path, and each phase's triplet A, B, C in the colour of its
    phase (the colour bar); axes in field units, the legend under the field (it covers
    none of it)."""
    positions = device_positions(deployment, result)
    width, height = deployment.width, deployment.height
    # the field about 9.4 in wide beside its colour bar; title, labels and legend 1.6 in
    figure, axes = plt.subplots(
        figsize=(11, 9.4 * height / width + 1.6), dpi=110, layout="constrained"
    )
    edges = [(positions[u], positions[v]) for u, v in deployment.graph.edges()]
    axes.add_collection(LineCollection(edges, colors="0.82", linewidths=0.5, zorder=1))
    field = deployment.positions
    axes.scatter(field[:, 0], field[:, 1], s=9, c="0.35", zorder=2)
    _levels(axes, deployment, result.levels.levels)
    _triplets(figure, axes, positions, result.triplets)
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
    axes.set_xlabel(f"x ({UNITS})")
    axes.set_ylabel(f"y ({UNITS})")
    status = "reached" if result.reached else result.outcome
    axes.set_title(
        f"{deployment.n} nodes, density {deployment.density:.1f}, "
        f"{result.params['listeners']} listeners: {status} in {result.phases} phases, "
        f"{result.steps} steps; Lemma 1 violations {result.lemma1_violations}"
    )
    handles, _ = axes.get_legend_handles_labels()
    figure.legend(
        handles=handles + _keys(bool(result.minima)),
        loc="outside lower center",
        ncols=3,
        fontsize=8,
        frameon=False,
    )
    return figure


def _levels(axes, deployment: Deployment, levels: list[int | None]) -> None:
    """Each node's level written beside it ("-": none), up to 800 nodes (then a blur)."""
    if deployment.n > 800:
        return
    for node, (x, y) in enumerate(deployment.positions):
        label = "-" if levels[node] is None else str(levels[node])
        axes.annotate(
            label, (x, y), xytext=(2, 2), textcoords="offset points", fontsize=6, color="0.3"
        )


def _triplets(figure, axes, positions: np.ndarray, triplets: list[dict]) -> None:
    """Each phase's triplet, ringed and joined in its phase's colour; the colour bar."""
    if not triplets:
        return
    colours = colormaps["viridis"].resampled(len(triplets))
    norm = Normalize(0.5, len(triplets) + 0.5)  # phase k: the k-th band of the bar
    for phase, triplet in enumerate(triplets, start=1):
        colour = colours(norm(phase))
        members = [triplet[role] for role in ("A", "B", "C") if triplet[role] is not None]
        xy = positions[members]
        closed = list(xy) + [xy[0]]
        axes.plot(*zip(*closed, strict=True), color=colour, linewidth=1.0, alpha=0.8, zorder=4)
        axes.scatter(xy[:, 0], xy[:, 1], s=40, facecolors="none", edgecolors=[colour], zorder=5)
    ticks = whole_ticks(1, len(triplets))
    bar = figure.colorbar(ScalarMappable(norm, colours), ax=axes, shrink=0.6, pad=0.01, ticks=ticks)
    bar.set_label("phase (the colour of its triplet)")


def _keys(minima: bool) -> list[Line2D]:
    """Legend entries for what carries no label of its own."""
    keys = [
        Line2D(
            [],
            [],
            marker="o",
            markersize=3,
            color="0.35",
            linestyle="",
            label="node (the number: its level, - none)",
        ),
        Line2D(
            [],
            [],
            marker="o",
            markersize=7,
            markerfacecolor="none",
            markeredgecolor="0.2",
            linestyle="",
            label="a triplet's member (colour: its phase)",
        ),
        Line2D([], [], marker="s", markersize=7, color="k", linestyle="", label="start, end"),
    ]
    if minima:
        keys.append(
            Line2D(
                [],
                [],
                marker="o",
                markersize=3,
                color="tab:red",
                linestyle="",
                label="a phase's end (its local minimum)",
            )
        )
    return keys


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
