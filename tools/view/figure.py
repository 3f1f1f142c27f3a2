"""One picture of a ``MissionState``: the field with every node coloured by its level,
the triplet A/B/C with its frequencies, the UGV and its path, the listener readings
and the bus load per channel, under a time cursor.

A ``MissionFigure`` is built once per view and then only updated (``draw``): the
artists stay, their data change, so a frame costs one redraw. It draws on its own Agg
canvas, never through pyplot, so a server thread may render while another applies
frames.
"""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize, to_rgba
from matplotlib.figure import Figure
from matplotlib.ticker import PercentFormatter

from wsan_nav.bus.channels import INTERNAL, NETWORK
from wsan_nav.tools.view.state import Field, MissionState

LEVEL_COLOURS = "viridis"  # level 0 (a target) dark, the farthest level yellow
UNKNOWN_COLOUR = "#d9d9d9"  # a node that advertised no level yet
DOWN_COLOUR = "#6e6e6e"  # a node a fault powered off
ROLE_COLOURS = {"A": "#1f77b4", "B": "#d62728", "C": "#2ca02c"}
CHANNEL_COLOURS = {NETWORK: "#1f77b4", INTERNAL: "#ff7f0e"}
_CHANNEL_NAMES = {NETWORK: "network", INTERNAL: "UGV internal"}
_LABEL_OFFSETS = {"A": (-34, 6), "B": (6, 6), "C": (6, -16)}  # points: apart when close
_EDGES_UP_TO = 3000  # nodes: above this the unit-disk edges are left out (a blur)


class MissionFigure:
    """The view's figure for one field; ``draw(state)`` brings it to the state."""

    def __init__(self, field: Field, dpi: int = 80, time_span: tuple[float, float] | None = None):
        self.field = field
        self.figure = Figure(figsize=(11, 7), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        self._time_span = time_span  # the strip's fixed x range (an animation), else rolling
        self._map = self.figure.add_axes((0.06, 0.28, 0.62, 0.66))
        self._key = self.figure.add_axes((0.17, 0.235, 0.40, 0.018))  # the levels' colours
        self._readings = self.figure.add_axes((0.72, 0.56, 0.26, 0.30))
        self._strip = self.figure.add_axes((0.07, 0.06, 0.91, 0.11))
        self._status = self.figure.text(0.72, 0.48, "", va="top", family="monospace", fontsize=9)
        self._clock = self.figure.text(0.06, 0.955, "", fontsize=12, weight="bold")
        self._norm = Normalize(0, max(1, field.max_level or 1))
        self._cmap = _colormap()
        self._build_map()
        self._build_key()
        self._build_readings()
        self._build_strip()
        self._background = None  # the static parts, rendered once (see ``_render``)
        self._dynamic = [
            self._nodes,
            self._down,
            self._attackers,
            self._ring,
            *self._labels.values(),
            self._path,
            self._ugv,
            *(bar for bars in self._bars for bar in bars),
            *self._load.values(),
            self._cursor,
            self._clock,
            self._status,
        ]
        for artist in self._dynamic:
            artist.set_animated(True)

    # the pictures' parts, built once

    def _build_map(self) -> None:
        axes, field = self._map, self.field
        margin = 0.02 * max(field.width, field.height)  # the UGV starts on the edge
        axes.set_xlim(-margin, field.width + margin)
        axes.set_ylim(-margin, field.height + margin)
        axes.set_aspect("equal")
        axes.set_xticks([])
        axes.set_yticks([])
        nodes = field.positions[: field.field_nodes]
        if field.field_nodes <= _EDGES_UP_TO:
            axes.add_collection(
                LineCollection(_edges(nodes, field.rc), colors="0.9", linewidths=0.4, zorder=1)
            )
        size = float(np.clip(9000 / max(1, field.field_nodes), 2, 40))
        self._nodes = axes.scatter(
            nodes[:, 0], nodes[:, 1], s=size, c=[UNKNOWN_COLOUR], linewidths=0, zorder=2
        )
        targets = sorted(field.targets)
        axes.scatter(
            nodes[targets, 0],
            nodes[targets, 1],
            s=size * 6,
            marker="*",
            facecolors="none",
            edgecolors="black",
            linewidths=0.8,
            zorder=3,
        )
        self._down = axes.scatter(
            [], [], s=size * 2, marker="x", c="black", linewidths=0.8, zorder=4
        )
        attackers = sorted(field.attackers)
        self._attackers = axes.scatter(
            field.positions[attackers, 0] if attackers else [],
            field.positions[attackers, 1] if attackers else [],
            s=size * 5,
            marker="v",
            c="red",
            alpha=0.25,
            zorder=5,
        )
        self._ring = axes.scatter([], [], s=size * 8, facecolors="none", linewidths=2.0, zorder=6)
        self._labels = {
            role: axes.annotate(
                "",
                (0, 0),
                xytext=_LABEL_OFFSETS[role],
                textcoords="offset points",
                color=colour,
                fontsize=10,
                weight="bold",
                zorder=7,
            )
            for role, colour in ROLE_COLOURS.items()
        }
        (self._path,) = axes.plot([], [], color="#ff7f0e", linewidth=1.5, zorder=8)
        (self._ugv,) = axes.plot(
            [],
            [],
            marker="o",
            markersize=9,
            markerfacecolor="white",
            markeredgecolor="black",
            markeredgewidth=1.5,
            zorder=9,
        )

    def _build_key(self) -> None:
        """The colour bar of the levels, under the map (grey and crosses: in words)."""
        bar = self.figure.colorbar(
            ScalarMappable(self._norm, self._cmap),
            cax=self._key,
            orientation="horizontal",
            ticks=whole_ticks(0, round(self._norm.vmax)),
        )
        bar.ax.tick_params(labelsize=7)
        bar.set_label(
            "level: hops to a target (☆ a target; grey: no level yet; dark grey ×: down)",
            fontsize=8,
        )

    def _build_readings(self) -> None:
        axes, listeners, top = self._readings, self.field.listeners, self.field.code_max
        axes.set_title("listener readings (ADC codes)", fontsize=9)
        axes.set_xlabel("listener (0: centre)", fontsize=8)
        axes.tick_params(labelsize=7)
        axes.set_ylim(0, top * 1.3)  # above the top code: room for the legend, off the bars
        axes.set_yticks(np.linspace(0, top, 5).round())
        width = 0.27
        x = np.arange(listeners + 1)
        self._bars = [
            axes.bar(x + (k - 1) * width, np.zeros(len(x)), width, color=colour, label=role)
            for k, (role, colour) in enumerate(ROLE_COLOURS.items())
        ]
        axes.set_xticks(x)
        axes.axhline(top, color="0.6", linewidth=0.6, linestyle=":")
        axes.legend(fontsize=7, loc="upper right", ncols=3, title="frequency of", title_fontsize=7)

    def _build_strip(self) -> None:
        axes = self._strip
        axes.set_ylabel("bus load", fontsize=8)
        # a flood's burst is some 100 times the load of navigating: both stay readable
        axes.set_yscale("symlog", linthresh=0.01)
        axes.yaxis.set_major_formatter(PercentFormatter(1.0, decimals=0))
        axes.tick_params(labelsize=7)
        axes.set_xlabel("emulated time (s)", fontsize=8)
        self._load = {}
        for channel, colour in CHANNEL_COLOURS.items():
            rate = self.field.bitrate(channel) // 1000
            (line,) = axes.step(
                [],
                [],
                where="post",
                color=colour,
                linewidth=1.0,
                label=f"{_CHANNEL_NAMES[channel]} at {rate} kbit/s",
            )
            self._load[channel] = line
        # above the strip, not on it: the flood's burst is where the legend's corner was
        axes.legend(
            fontsize=7, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncols=2, frameon=False
        )
        self._cursor = axes.axvline(0, color="black", linewidth=1.0)
        if self._time_span is not None:
            axes.set_xlim(*self._time_span)

    # one frame

    def draw(self, state: MissionState, now: float | None = None, render: bool = True) -> None:
        """Bring every artist to ``state`` at emulated time ``now`` (default: the
        state's) and render (unless a movie writer renders as it grabs)."""
        now = state.time_s if now is None else now
        self._draw_nodes(state)
        self._draw_triplet(state)
        self._draw_ugv(state)
        self._draw_readings(state)
        self._draw_strip(state, now)
        self._clock.set_text(f"t = {now:8.3f} s")
        self._status.set_text(_status(state))
        if render:
            self._render()

    def _render(self) -> None:
        """The static parts (axes, ticks, legends, edges: most of the cost) are rendered
        once and restored; only the artists that change are drawn on them."""
        if self._background is None:
            self.canvas.draw()  # everything but the animated artists
            self._background = self.canvas.copy_from_bbox(self.figure.bbox)
        else:
            self.canvas.restore_region(self._background)
        for artist in self._dynamic:
            self.figure.draw_artist(artist)

    def set_load_limit(self, top: float) -> None:
        """The strip's height (bus load, 1 = 100 %): fixed, so the static parts stay."""
        self._strip.set_ylim(0, max(0.05, top * 1.5))
        self._background = None

    def follow(self, state: MissionState, span_s: float = 30.0) -> None:
        """A live view's strip: the last ``span_s`` s, moved on by a third at a time, as
        high as the busiest window shown (changed only when it must: each change
        renders the static parts again)."""
        now = state.time_s
        left, right = self._strip.get_xlim()
        if now > right or right - left != span_s:
            left = max(0.0, now - 2 * span_s / 3)
            self._strip.set_xlim(left, left + span_s)
            self._background = None
        peak = 0.0
        for channel in self._load:
            starts, loads = state.load(channel)
            peak = max(peak, float(loads[starts >= left].max(initial=0.0)))
        top = self._strip.get_ylim()[1]
        if peak > top or top > 4 * max(peak, 0.05):
            self.set_load_limit(peak)

    def colours(self, state: MissionState) -> np.ndarray:
        """Each field node's colour (RGBA) for its level, as drawn."""
        levels = state.levels[: self.field.field_nodes]
        colours = self._cmap(self._norm(np.maximum(levels, 0)))
        colours[levels < 0] = to_rgba(UNKNOWN_COLOUR)
        down = [node for node in state.down if node < self.field.field_nodes]
        colours[down] = to_rgba(DOWN_COLOUR)
        return colours

    def _draw_nodes(self, state: MissionState) -> None:
        self._nodes.set_facecolors(self.colours(state))
        down = [node for node in sorted(state.down) if node < self.field.devices]
        self._down.set_offsets(self.field.positions[down] if down else np.empty((0, 2)))
        attackers = sorted(self.field.attackers)
        if attackers:
            # an attacker shows once it sent a frame (or, if the field cannot tell its
            # frames, one beside its victim throughout)
            told = bool(self.field.attack_frames)
            alpha = [
                1.0
                if node in state.attackers_heard or (node < self.field.field_nodes and not told)
                else 0.25
                for node in attackers
            ]
            self._attackers.set_alpha(None)
            self._attackers.set_facecolors([to_rgba("red", a) for a in alpha])

    def _draw_triplet(self, state: MissionState) -> None:
        members = state.triplet.members if state.triplet is not None else {}
        roles = [role for role in ROLE_COLOURS if role in members]
        points = [self.field.positions[members[role][0]] for role in roles]
        self._ring.set_offsets(points if points else np.empty((0, 2)))
        self._ring.set_edgecolors([ROLE_COLOURS[role] for role in roles])
        for role, label in self._labels.items():
            if role in members:
                node, frequency = members[role]
                label.xy = tuple(self.field.positions[node])
                label.set_text(f"{role} {frequency}".strip())
            else:
                label.set_text("")

    def _draw_ugv(self, state: MissionState) -> None:
        if not state.path:
            return
        xs, ys = zip(*state.path, strict=True)
        self._path.set_data(xs, ys)
        self._ugv.set_data([xs[-1]], [ys[-1]])

    def _draw_readings(self, state: MissionState) -> None:
        rows = state.readings or []
        for k, bars in enumerate(self._bars):
            for bar, row in zip(bars, rows, strict=False):
                bar.set_height(row[k] if k < len(row) else 0)

    def _draw_strip(self, state: MissionState, now: float) -> None:
        for channel, line in self._load.items():
            starts, loads = state.load(channel)
            shown = starts <= now
            starts, loads = starts[shown], loads[shown]
            if len(starts):  # a step per window, the last one drawn to its end
                line.set_data(
                    np.append(starts, starts[-1] + state.window_s), np.append(loads, loads[-1])
                )
        self._cursor.set_xdata([now, now])

    # for the caller: where a node is drawn, in the rendered image

    def pixels(self) -> np.ndarray:
        """Every device's centre in the rendered image: (column, row) from the top left."""
        self._map.apply_aspect()  # the map's box as drawn (equal aspect), even before a draw
        points = self._map.transData.transform(self.field.positions)
        height = self.canvas.get_width_height()[1]
        return np.column_stack([points[:, 0], height - points[:, 1]])

    def image(self) -> np.ndarray:
        """The rendered frame, RGBA rows from the top."""
        return np.asarray(self.canvas.buffer_rgba())


def whole_ticks(first: int, last: int, most: int = 12) -> list[int]:
    """Whole-number ticks from ``first`` to ``last``, at most about ``most`` of them (a
    colour bar of levels or phases: no tick between two)."""
    step = max(1, -(-(last - first) // most))
    return list(range(first, last + 1, step))


def _colormap():
    from matplotlib import colormaps

    return colormaps[LEVEL_COLOURS]


def _edges(points: np.ndarray, rc: float) -> list:
    """The unit-disk graph's edges as segments (by cells of r_c: no n^2 pairs)."""
    cells: dict[tuple[int, int], list[int]] = {}
    for index, (x, y) in enumerate(points):
        cells.setdefault((int(x // rc), int(y // rc)), []).append(index)
    segments = []
    for (cx, cy), members in cells.items():
        near = [
            j for dx in (-1, 0, 1) for dy in (-1, 0, 1) for j in cells.get((cx + dx, cy + dy), [])
        ]
        for i in members:
            for j in near:
                if i < j and np.hypot(*(points[i] - points[j])) <= rc:
                    segments.append((points[i], points[j]))
    return segments


def _status(state: MissionState) -> str:
    lines = [f"frames     {state.frames}"]
    known = int((state.levels[: state.field.field_nodes] >= 0).sum())
    lines.append(f"levels     {known}/{state.field.field_nodes} nodes")
    lines.append(f"phase      {state.phases}")
    if state.triplet is not None:
        parts = [f"{role}={node}" for role, (node, _) in sorted(state.triplet.members.items())]
        lines.append(f"triplet    {' '.join(parts)}")
    elif state.ended is not None:
        lines.append(f"off        ({state.ended})")
    if state.path:
        lines.append(f"steps      {len(state.path) - 1}")
    for when, kind, node in state.faults[-4:]:
        lines.append(f"{when:7.3f} s  {kind} {node}")
    if state.attackers_heard:
        lines.append(f"attackers  {', '.join(map(str, sorted(state.attackers_heard)))} heard")
    if state.attack_frames:
        lines.append(f"attack     {state.attack_frames} frames")
    return "\n".join(lines)
