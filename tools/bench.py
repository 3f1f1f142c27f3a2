"""Benchmarks: figures measured side by side in one process, reported as ratios.

1. Algorithm 1, 400 nodes, sigma = 10: stock ``virtual`` against ``radio``.
2. The default navigation end to end (levels + UGV, one process).
3. Scaling at sigma = 10 from 100 to 10,000 nodes, and a navigation on 6,400.
4. The floor: cantools encode per frame sent, decode and one queue hand-off per
   delivery, with no emulation around them.
"""

from __future__ import annotations

import math
import queue
import resource
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.mission import Mission, run_mission, run_mission_levels
from wsan_nav.tools.navigate import NavigationParams
from wsan_nav.ugv.plant.deployment import random_deployment

SCALING_SIZES = (100, 400, 1_600, 6_400, 10_000)
DENSITY = 10.0


def field_for(nodes: int) -> tuple[float, float]:
    """An 800x600-shaped field holding ``nodes`` at the paper's 400-per-800x600 rate."""
    scale = math.sqrt(nodes / 400)
    return 800.0 * scale, 600.0 * scale


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far, in MiB."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024


@dataclass(frozen=True)
class Target:
    """One goal and where the run stands: ``value`` against ``goal``, in ``unit``."""

    name: str  # what is promised, in words made from the sizes actually measured
    value: float
    goal: float
    unit: str
    at_most: bool = True  # the value must not exceed the goal (else: reach it)

    @property
    def met(self) -> bool:
        return self.value <= self.goal if self.at_most else self.value >= self.goal

    def to_json(self) -> dict:
        """Numbers, not formatted text."""
        return {
            "target": self.name,
            "value": self.value,
            "goal": self.goal,
            "unit": self.unit,
            "at_most": self.at_most,
            "met": self.met,
        }


@dataclass
class BenchResult:
    """Every figure of one ``wsan bench`` run."""

    rows: list[dict] = field(default_factory=list)
    targets: list[Target] = field(default_factory=list)

    def add(self, **row) -> dict:
        self.rows.append(row)
        return row

    @property
    def met(self) -> bool:
        """Every target met."""
        return all(target.met for target in self.targets)


def _levels_row(name: str, nodes: int, interface: str, seed: int) -> dict:
    width, height = field_for(nodes)
    deployment = random_deployment(nodes, width, height, density=DENSITY, seed=seed)
    mission = Mission(deployment, seed, NavigationParams())
    result = run_mission_levels(mission, resolve_bus_config(interface), "sched")
    return {
        "bench": name,
        "nodes": nodes,
        "interface": interface,
        "wall_s": result.wall_s,
        "frames": result.frames,
        "deliveries": result.deliveries,
        "us_per_delivery": 1e6 * result.wall_s / max(1, result.deliveries),
        "ok": result.levels_match_bfs,
        "peak_rss_mib": peak_rss_mib(),
    }


def _navigation_row(name: str, nodes: int, seed: int) -> dict:
    width, height = field_for(nodes)
    deployment = random_deployment(nodes, width, height, density=DENSITY, seed=seed, resample=True)
    start = time.perf_counter()
    mission = Mission(deployment, seed, NavigationParams())
    result = run_mission(mission, resolve_bus_config("radio"))
    wall = time.perf_counter() - start
    return {
        "bench": name,
        "nodes": nodes,
        "interface": "radio",
        "wall_s": wall,
        "emulation_s": result.wall_s,
        "frames": result.frames,
        "deliveries": result.deliveries,
        "frames_per_s": result.frames / wall,
        "deliveries_per_s": result.deliveries / wall,
        "us_per_delivery": 1e6 * result.wall_s / max(1, result.deliveries),
        "ok": result.reached and result.lemma1_violations == 0,
        "peak_rss_mib": peak_rss_mib(),
    }


def floor_row(frames: int, deliveries: int) -> dict:
    """The per-frame work alone: encode each frame, decode and hand off each delivery."""
    codec = Codec()
    fanout = max(1, round(deliveries / max(1, frames)))
    handoff: queue.SimpleQueue = queue.SimpleQueue()
    start = time.perf_counter()
    done = 0
    for index in range(frames):
        frame = codec.encode("LEVEL", index % 32000, Level=index % 60)
        for _ in range(fanout):
            handoff.put(frame)
            codec.decode(handoff.get())
            done += 1
    wall = time.perf_counter() - start
    return {
        "bench": "floor",
        "nodes": None,
        "interface": "none",
        "wall_s": wall,
        "frames": frames,
        "deliveries": done,
        "us_per_delivery": 1e6 * wall / done,
        "ok": True,
    }


def run_bench(
    sizes: tuple[int, ...] = SCALING_SIZES,
    repeat: int = 3,
    seed: int = 1,
    navigate_nodes: int | None = 6_400,
    progress: Callable[[str], None] | None = None,
) -> BenchResult:
    """All four benchmarks; the best of ``repeat`` runs for the short ones."""
    say = progress or (lambda text: None)
    bench = BenchResult()
    say("1. Algorithm 1, 400 nodes: virtual vs radio")
    best = {}
    for interface in ("virtual", "radio"):
        runs = [_levels_row("alg1-400", 400, interface, seed) for _ in range(repeat)]
        best[interface] = min(runs, key=lambda row: row["wall_s"])
        bench.add(**best[interface])
    say("2. default navigation")
    nav = min(
        (_navigation_row("navigate-400", 400, seed) for _ in range(repeat)),
        key=lambda row: row["wall_s"],
    )
    bench.add(**nav)
    say("4. floor")
    floor = floor_row(best["radio"]["frames"], best["radio"]["deliveries"])
    bench.add(**floor)
    say("3. scaling")
    scaling = []
    for nodes in sizes:
        say(f"   Algorithm 1, {nodes} nodes")
        scaling.append(bench.add(**_levels_row("alg1-scaling", nodes, "radio", seed)))
    big = None
    if navigate_nodes:
        say(f"   navigation, {navigate_nodes} nodes")
        big = bench.add(**_navigation_row(f"navigate-{navigate_nodes}", navigate_nodes, seed))
    bench.targets = _targets(best, nav, floor, scaling, big)
    correct = sum(row["ok"] for row in bench.rows) / len(bench.rows)
    bench.targets.append(
        Target("every run correct (levels equal BFS, target reached)", correct, 1.0, "", False)
    )
    return bench


def _nodes(row: dict) -> int:
    return row["nodes"]


def _targets(best: dict, nav: dict, floor: dict, scaling: list[dict], big: dict | None):
    """The goals, worded from the sizes this run measured."""
    speedup = best["virtual"]["wall_s"] / best["radio"]["wall_s"]
    costs = [row["us_per_delivery"] for row in scaling]
    smallest, largest = min(scaling, key=_nodes), max(scaling, key=_nodes)
    big_levels = f"{largest['nodes']:,}-node level assignment"
    targets = [
        Target("radio vs virtual, Alg. 1 at 400 nodes", speedup, 50.0, "x", at_most=False),
        Target("default navigation, levels + UGV, wall time", nav["wall_s"], 1.0, "s"),
        Target(
            f"growth of the cost per delivery from {smallest['nodes']:,} to "
            f"{largest['nodes']:,} nodes",
            max(costs) / min(costs),
            2.0,
            "x",
        ),
        Target(
            "cost per delivery vs the floor, Alg. 1 at 400 nodes",
            best["radio"]["us_per_delivery"] / floor["us_per_delivery"],
            2.0,
            "x",
        ),
        Target(f"{big_levels}, wall time", largest["wall_s"], 30.0, "s"),
        Target(f"{big_levels}, peak memory", largest["peak_rss_mib"], 2048.0, "MiB"),
    ]
    if big is not None:
        reached = 1.0 if big["ok"] else 0.0
        targets.append(
            Target(f"navigation across {big['nodes']:,} nodes reaches the target", reached, 1.0, "")
        )
    return targets
