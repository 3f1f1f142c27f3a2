"""Benchmarks: figures measured side by side, each target reported as a ratio to its goal.

0. Whole processes: ``wsan --help``, ``wsan navigate --help`` and the default mission
   (``wsan navigate``), the median wall time of ``repeat`` runs each.
1. Algorithm 1, 400 nodes, sigma = 10: stock ``virtual`` against ``radio``.
2. The default navigation end to end (levels + UGV, one process), and the default
   mission on a bit-timed 1 Mbit/s bus: emulated bus time against wall time.
3. Scaling at sigma = 10 from 100 to 10,000 nodes (each size in a process of its own, for
   its memory), and a navigation on 6,400.
4. The floor: cantools encode per frame sent, decode and one queue hand-off per
   delivery, with no emulation around them.
5. ``wsan trace animate``: the default mission's trace to a GIF, whole process (issue 16).
"""

from __future__ import annotations

import importlib.util
import math
import multiprocessing
import os
import queue
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from wsan_nav.bus.factory import BusConfig, resolve_bus_config
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.mission import Mission, run_mission, run_mission_levels
from wsan_nav.tools.navigate import NavigationParams
from wsan_nav.ugv.plant.deployment import random_deployment

SCALING_SIZES = (100, 400, 1_600, 6_400, 10_000)
DENSITY = 10.0

# The goals of issue 15 (radio vs virtual is the earlier 50x). Every target reads its goal
# here; the level assignment's goals hold at GOAL_NODES and are scaled to the size run.
HELP_S = 0.1  # wsan --help, any subcommand's --help: whole process, wall
DEFAULT_MISSION_S = 0.5  # wsan navigate, the default mission: whole process, wall
FLOOR_RATIO = 1.5  # cost per delivery, Alg. 1 at 400 nodes, over the floor's
GROWTH = 1.3  # cost per delivery, largest scaling size over smallest
GOAL_NODES = 100_000
LEVELS_S = 60.0  # level assignment at GOAL_NODES, wall
LEVELS_MIB = 4096.0  # level assignment at GOAL_NODES, peak RSS
EMULATION_SPEED = 10.0  # emulated bus time / wall time, default mission on BUS_BITRATE
BUS_BITRATE = "1M"
RADIO_VS_VIRTUAL = 50.0
ANIMATE_S = 30.0  # the default mission's trace to a GIF, whole process: "well under a minute"

WSAN = (sys.executable, "-m", "wsan_nav.tools.cli")  # a whole ``wsan`` process


def field_for(nodes: int) -> tuple[float, float]:
    """An 800x600-shaped field holding ``nodes`` at the paper's 400-per-800x600 rate."""
    scale = math.sqrt(nodes / 400)
    return 800.0 * scale, 600.0 * scale


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far, in MiB: Linux's ``VmHWM``, this
    program's own (``ru_maxrss`` survives ``execve``: a process spawned by a larger one
    starts with its peak), else ``ru_maxrss``."""
    status = Path("/proc/self/status")
    if status.exists():
        line = next(line for line in status.read_text().splitlines() if line.startswith("VmHWM:"))
        return int(line.split()[1]) / 1024  # kB
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024


@dataclass(frozen=True)
class Target:
    """One goal and where the run stands: ``value`` against ``goal``, in ``unit``
    (``value`` None: not measured, which meets no goal)."""

    name: str  # what is promised, in words made from the sizes actually measured
    value: float | None
    goal: float
    unit: str
    at_most: bool = True  # the value must not exceed the goal (else: reach it)

    @property
    def met(self) -> bool:
        if self.value is None:
            return False
        return self.value <= self.goal if self.at_most else self.value >= self.goal

    @property
    def ratio(self) -> float | None:
        return None if self.value is None else self.value / self.goal

    def to_json(self) -> dict:
        """Numbers, not formatted text."""
        return {
            "target": self.name,
            "value": self.value,
            "goal": self.goal,
            "unit": self.unit,
            "at_most": self.at_most,
            "ratio": self.ratio,
            "met": self.met,
        }


@dataclass
class BenchResult:
    """Every figure of one ``wsan bench`` run."""

    rows: list[dict] = field(default_factory=list)
    targets: list[Target] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # what could not be measured, and why

    def add(self, **row) -> dict:
        self.rows.append(row)
        return row

    @property
    def met(self) -> bool:
        """Every target met."""
        return all(target.met for target in self.targets)


def _traffic(result) -> dict:
    """A run's frames, deliveries and emulation cost per delivery, in µs."""
    return {
        "frames": result.frames,
        "deliveries": result.deliveries,
        "us_per_delivery": 1e6 * result.wall_s / max(1, result.deliveries),
    }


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
        **_traffic(result),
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
        **_traffic(result),
        "frames_per_s": result.frames / wall,
        "deliveries_per_s": result.deliveries / wall,
        "ok": result.reached and result.lemma1_violations == 0,
        "peak_rss_mib": peak_rss_mib(),
    }


def run_process(argv: list[str]) -> tuple[float, int]:
    """Wall seconds and exit status of one whole process, its output discarded. It runs
    as on a user's machine, where Python caches the modules it compiles: an environment
    may forbid that (``PYTHONDONTWRITEBYTECODE``, as this project's sandboxes do), and
    every process would compile the package's modules anew."""
    caching = {key: value for key, value in os.environ.items() if key != "PYTHONDONTWRITEBYTECODE"}
    start = time.perf_counter()
    done = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=caching)
    return time.perf_counter() - start, done.returncode


def process_row(name: str, args: tuple[str, ...], repeat: int) -> dict:
    """The median wall time of ``repeat`` whole ``wsan ARGS`` processes, after one that
    is not counted (it compiles and caches what the others import)."""
    run_process([*WSAN, *args])
    runs = [run_process([*WSAN, *args]) for _ in range(repeat)]
    return {
        "bench": name,
        "nodes": None,
        "interface": "process",
        "wall_s": statistics.median(wall for wall, _ in runs),
        "ok": all(status == 0 for _, status in runs),
        "argv": " ".join(["wsan", *args]),
    }


def default_mission(argv: list[str]) -> tuple[Mission, BusConfig]:
    """The mission and bus ``wsan navigate ARGV`` runs, built by its own options."""
    from wsan_nav.tools.cli import build_parser
    from wsan_nav.tools.cli.navigate import mission_from_args

    return mission_from_args(build_parser().parse_args(["navigate", *argv]))


def bitrate_row() -> dict:
    """The default mission on a bit-timed bus: the emulated clock at its end against the
    emulation's wall time."""
    mission, bus_config = default_mission(["--bitrate", BUS_BITRATE])
    result = run_mission(mission, bus_config)
    return {
        "bench": f"navigate-{BUS_BITRATE}",
        "nodes": len(mission.deployment.positions),
        "interface": bus_config.interface,
        "wall_s": result.wall_s,
        "emulated_s": result.end_ms / 1000,
        **_traffic(result),
        "ok": result.reached,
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


def animate_row(repeat: int) -> dict:
    """The default mission's trace and scenario, recorded here, rendered to a GIF by
    whole ``wsan trace animate`` processes (median of ``repeat``)."""
    from wsan_nav.tools.files import write_json
    from wsan_nav.tools.scenario import navigation_scenario

    mission, bus_config = default_mission([])
    with tempfile.TemporaryDirectory(prefix="wsan-bench-") as folder:
        trace, scenario = Path(folder) / "run.log", Path(folder) / "run.json"
        result = run_mission(mission, bus_config, trace_path=trace)
        write_json(scenario, navigation_scenario(mission.deployment, result))
        args = ("trace", "animate", str(trace), "--scenario", str(scenario))
        row = process_row("animate-gif", (*args, "-o", str(Path(folder) / "run.gif")), repeat)
    return {**row, "argv": "wsan trace animate run.log --scenario run.json -o run.gif"}


PROCESSES = (  # bench name, the arguments of ``wsan``, the goal in seconds
    ("help", ("--help",), HELP_S),
    ("navigate-help", ("navigate", "--help"), HELP_S),
    ("navigate-process", ("navigate",), DEFAULT_MISSION_S),
)


def run_bench(
    sizes: tuple[int, ...] = SCALING_SIZES,
    repeat: int = 3,
    seed: int = 1,
    navigate_nodes: int | None = 6_400,
    progress: Callable[[str], None] | None = None,
) -> BenchResult:
    """Every benchmark; the best (in process) or median (whole process) of ``repeat``."""
    say = progress or (lambda text: None)
    bench = BenchResult()
    say("0. whole processes: wsan --help, wsan navigate --help, wsan navigate")
    processes = [bench.add(**process_row(name, args, repeat)) for name, args, _ in PROCESSES]
    say("1. Algorithm 1, 400 nodes: virtual vs radio")
    best = {}
    for interface in ("virtual", "radio"):
        runs = [_levels_row("alg1-400", 400, interface, seed) for _ in range(repeat)]
        best[interface] = bench.add(**min(runs, key=_wall))
    say("2. default navigation, in process and on a bit-timed bus")
    bench.add(**min((_navigation_row("navigate-400", 400, seed) for _ in range(repeat)), key=_wall))
    timed = bench.add(**min((bitrate_row() for _ in range(repeat)), key=_wall))
    say("4. floor")
    floor = bench.add(**floor_row(best["radio"]["frames"], best["radio"]["deliveries"]))
    say("3. scaling")
    scaling = _scaling_rows(bench, sizes, seed, say)
    say("5. the default mission's trace animated to a GIF")
    animation = bench.add(**animate_row(repeat))
    big = None
    if navigate_nodes:
        say(f"   navigation, {navigate_nodes} nodes")
        big = bench.add(**_navigation_row(f"navigate-{navigate_nodes}", navigate_nodes, seed))
    bench.targets = [
        *_process_targets(processes),
        *_targets(best, floor, scaling, big),
        _speed_target(timed),
        Target(
            f"`{animation['argv']}`, whole process, median wall",
            animation["wall_s"],
            ANIMATE_S,
            "s",
        ),
        _correct_target(bench.rows),
    ]
    bench.notes = _notes(scaling)
    return bench


def _scaling_rows(bench: BenchResult, sizes, seed: int, say) -> list[dict]:
    """Each size in a process of its own, whose peak RSS is that size's."""
    scaling = []
    for nodes in sizes:
        say(f"   Algorithm 1, {nodes} nodes")
        row = in_own_process(_levels_row, "alg1-scaling", nodes, "radio", seed)
        scaling.append(bench.add(**row))
    memory_per_node(scaling)
    return scaling


def in_own_process(function: Callable, *args):
    """``function(*args)`` in a new Python process: spawned, not forked (a forked one
    starts with this one's pages, and with its peak RSS). It is a sweep's pool worker:
    it leaves Ctrl-C to this process, dies with it, and is stopped at once if this one
    is interrupted (not waited for: a large size runs for minutes)."""
    from wsan_nav.tools.sweep import _start_worker, _stop_workers

    spawn = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(1, spawn, initializer=_start_worker, initargs=(os.getpid(),))
    try:
        return pool.submit(function, *args).result()
    finally:
        _stop_workers(pool)


def _correct_target(rows: list[dict]) -> Target:
    correct = sum(row["ok"] for row in rows) / len(rows)
    return Target(
        "every run correct (levels equal BFS, target reached, processes exit 0)",
        correct,
        1.0,
        "",
        at_most=False,
    )


def _nodes(row: dict) -> int:
    return row["nodes"]


def _wall(row: dict) -> float:
    return row["wall_s"]


def memory_per_node(scaling: list[dict]) -> None:
    """Put on the largest scaling row its memory per node, in KiB: the growth of peak RSS
    between the two largest sizes, each measured in a process of its own, over their
    node difference (one size: peak over nodes, an upper bound). No growth is no
    measurement (None): peak RSS never falls, and in one process that had run a larger
    benchmark before, it did not grow at all, which was reported as 0 KiB, MET."""
    ordered = sorted(scaling, key=_nodes)
    largest = ordered[-1]
    if len(ordered) > 1 and ordered[-2]["nodes"] < largest["nodes"]:
        below = ordered[-2]
        growth = largest["peak_rss_mib"] - below["peak_rss_mib"]
        per_node = 1024 * growth / (largest["nodes"] - below["nodes"])
        largest["kib_per_node"] = per_node if growth > 0 else None
        largest["kib_per_node_from"] = below["nodes"]
    else:
        largest["kib_per_node"] = 1024 * largest["peak_rss_mib"] / largest["nodes"]
        largest["kib_per_node_from"] = 0


def memory_target(largest: dict) -> Target:
    """Memory per node (``memory_per_node``) against the goal at ``GOAL_NODES``."""
    return Target(
        f"memory per node, peak RSS growth from {largest['kib_per_node_from']:,} to "
        f"{largest['nodes']:,} nodes (goal {LEVELS_MIB:g} MiB / {GOAL_NODES:,})",
        largest["kib_per_node"],
        LEVELS_MIB * 1024 / GOAL_NODES,
        "KiB",
    )


def _process_targets(processes: list[dict]) -> list[Target]:
    """Whole-process wall times, median of the runs."""
    goals = {name: goal for name, _, goal in PROCESSES}
    return [
        Target(
            f"`{row['argv']}`, whole process, median wall", row["wall_s"], goals[row["bench"]], "s"
        )
        for row in processes
    ]


def _speed_target(timed: dict) -> Target:
    return Target(
        f"default mission, --bitrate {BUS_BITRATE}, emulated bus time "
        f"({timed['emulated_s']:.3g} s) / emulation wall time ({timed['wall_s']:.3g} s)",
        timed["emulated_s"] / timed["wall_s"],
        EMULATION_SPEED,
        "x",
        at_most=False,
    )


def _notes(scaling: list[dict]) -> list[str]:
    notes = []
    row = max(scaling, key=_nodes)
    largest = row["nodes"]
    if row["kib_per_node"] is None:
        notes.append(
            f"memory per node: not measured, peak RSS did not grow from "
            f"{row['kib_per_node_from']:,} to {largest:,} nodes (sizes further apart measure it)"
        )
    if largest < GOAL_NODES:
        notes.append(
            f"{GOAL_NODES:,} nodes: not run (wsan bench --sizes 100,1600,10000,{GOAL_NODES} "
            f"runs it); the level assignment's goals are scaled to {largest:,} nodes"
        )
    if importlib.util.find_spec("asammdf") is not None:
        wall, _ = run_process([sys.executable, "-c", "import asammdf"])
        notes.append(
            f"asammdf is installed (a test extra): python-can imports it, and pandas, on "
            f"`import can`, {wall:.2f} s of every process that uses a bus; a plain "
            f"install (pip install .) has neither"
        )
    return notes


def _targets(best: dict, floor: dict, scaling: list[dict], big: dict | None) -> list[Target]:
    """The in-process goals, worded from the sizes this run measured."""
    speedup = best["virtual"]["wall_s"] / best["radio"]["wall_s"]
    costs = [row["us_per_delivery"] for row in scaling]
    smallest, largest = min(scaling, key=_nodes), max(scaling, key=_nodes)
    nodes = largest["nodes"]
    big_levels = f"{nodes:,}-node level assignment"
    scale = nodes / GOAL_NODES
    scaled = f"× {nodes:,}/{GOAL_NODES:,}: linear, lenient as deliveries per node grow)"
    targets = [
        Target("radio vs virtual, Alg. 1 at 400 nodes", speedup, RADIO_VS_VIRTUAL, "x", False),
        Target(
            f"growth of the cost per delivery from {smallest['nodes']:,} to {nodes:,} nodes",
            max(costs) / min(costs),
            GROWTH,
            "x",
        ),
        Target(
            "cost per delivery vs the floor, Alg. 1 at 400 nodes",
            best["radio"]["us_per_delivery"] / floor["us_per_delivery"],
            FLOOR_RATIO,
            "x",
        ),
        Target(
            f"{big_levels}, wall time (goal {LEVELS_S:g} s {scaled}",
            largest["wall_s"],
            LEVELS_S * scale,
            "s",
        ),
        memory_target(largest),
    ]
    if big is not None:
        reached = 1.0 if big["ok"] else 0.0
        targets.append(
            Target(f"navigation across {big['nodes']:,} nodes reaches the target", reached, 1.0, "")
        )
    return targets
