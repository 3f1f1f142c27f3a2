"""Experiments of the paper's evaluation: Fig. 4, Fig. 5 and the faults sweep, as
reproducible, resumable sweeps.

Every trial is defined by its parameters and seed, so a sweep is reproducible, runs
on any ``concurrent.futures`` executor (processes here, or a Dask cluster through
``distributed.Client.get_executor()``), and resumes: finished trials are read back
from the results CSV and skipped.

A sweep's folder holds ``results.csv`` (one row per trial, appended as each ends, with
the commit of the code that made it), ``manifest.json`` (the experiment and every run
of the command: provenance, start, end, how it ended, rows added), ``sweep.lock``
(held while a sweep writes there) and the summaries. A folder that cannot take the
rows, because another sweep is writing there or it holds another experiment, other
columns, a garbage row or rows of other code, is refused before anything is written,
never mixed.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import signal
import statistics
import sys
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from tqdm import tqdm

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.tools.faults import NodeFault
from wsan_nav.tools.files import (
    InputError,
    OutputError,
    atomic_output,
    holding,
    read_json,
    write_json,
    write_text,
)
from wsan_nav.tools.levels import bfs_levels, run_levels
from wsan_nav.tools.mission import Mission, run_mission
from wsan_nav.tools.navigate import NavigationParams, default_start
from wsan_nav.tools.processes import die_with_parent
from wsan_nav.tools.provenance import commit, provenance, version
from wsan_nav.tools.security import KINDS, Attack
from wsan_nav.ugv.plant.deployment import MAX_SEED, Deployment, random_deployment, resolve_rc

NODES, WIDTH, HEIGHT = 400, 800.0, 600.0  # the paper's field
DEFAULT_DENSITIES = (6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.0, 22.0, 24.0)
DEFAULT_LISTENERS = (4, 8, 16, 32)
BASELINE_LISTENERS = 8
DEFAULT_FAULT_DENSITY = 10.0
MODES = ("paper", "hardened", "secure")
MAX_RUNS = 1_000_000  # trials a sweep plans at once
MAX_WORKERS = 256  # worker processes a sweep starts at most
ATTACKS = ("none", *KINDS)  # sinkhole at the centre; any other next to the first B

RESULTS, MANIFEST, LOCK = "results.csv", "manifest.json", "sweep.lock"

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
        "commit",
    ],
    "faults": [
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
        "recoveries",
        "reachable",
        "frequency_conflicts",
        "actuators_on_at_end",
        "wall_s",
        "commit",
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
        "commit",
    ],
}


class SweepError(ValueError):
    """A sweep folder that cannot take a sweep's rows (the message names the folder)."""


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
    attack: str = "none"  # faults: "none" or an attack kind (tools/security.py)
    mode: str = "paper"  # faults: "paper", "hardened" or "secure" (hardened + auth)

    @property
    def key(self) -> str:
        """A unique, stable name of everything that defines the trial: the resume key."""
        key = (
            f"{self.experiment}|d={_g(self.density)}|s={self.seed}|L={self.listeners}"
            f"|b={self.beacon}"
        )
        if self.experiment == "fig5":  # another base density is another topology and start
            key += f"|base={_g(self.base_density)}"
        if self.experiment == "faults":
            key += f"|loss={_g(self.loss)}|fail={_g(self.fail)}|atk={self.attack}|mode={self.mode}"
        return key


def _g(value: float) -> str:
    """A number as short as ``:g`` writes it, unless that would merge two values."""
    short = f"{value:g}"
    return short if float(short) == value else repr(value)


def plan(
    experiment: str,
    densities: Iterable[float] = DEFAULT_DENSITIES,
    trials: int = 100,
    listeners: Iterable[int] = DEFAULT_LISTENERS,
    baseline: bool = True,
    seed: int = 0,
) -> list[Trial]:
    """Every trial of Fig. 4 or Fig. 5, in a fixed order; ValueError on any bad value."""
    if experiment not in ("fig4", "fig5"):
        raise ValueError(f"unknown experiment {experiment!r}: fig4 or fig5 (faults: plan_faults)")
    densities = _field_densities(densities)
    seeds = _seeds(trials, seed)
    configurations = 1 if experiment == "fig4" else len(set(listeners)) + baseline
    _fits(len(densities) * len(seeds) * configurations, trials)
    if experiment == "fig4":
        return [Trial("fig4", d, s) for d in densities for s in seeds]
    counts = sorted(set(listeners))
    if not counts or not all(isinstance(n, int) and 3 <= n <= 64 for n in counts):
        raise ValueError(f"listener counts must be integers 3..64, got {_listed(counts)}")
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


def plan_faults(
    losses: Iterable[float] = (0.0, 0.1, 0.2),
    fails: Iterable[float] = (0.0, 0.05),
    attacks: Iterable[str] = ATTACKS,
    modes: Iterable[str] = MODES,
    trials: int = 10,
    seed: int = 0,
    densities: Iterable[float] = (DEFAULT_FAULT_DENSITY,),
) -> list[Trial]:
    """The faults sweep: density x loss x failed nodes x attack x protocol mode x seeds;
    ValueError on any bad value."""
    densities = _field_densities(densities)
    losses = _numbers("losses", losses, lambda p: 0 <= p <= 1, "in [0, 1]")
    fails = _numbers("fails", fails, lambda p: 0 <= p <= 1, "in [0, 1]")
    attacks = _choices("attacks", attacks, ATTACKS)
    modes = _choices("modes", modes, MODES)
    seeds = _seeds(trials, seed)
    _fits(len(densities) * len(losses) * len(fails) * len(attacks) * len(modes), trials)
    return [
        Trial("faults", density, s, 8, "triplet", 0.0, loss, fail, attack, mode)
        for density in densities
        for loss in losses
        for fail in fails
        for attack in attacks
        for mode in modes
        for s in seeds
    ]


def _numbers(
    name: str, values: Iterable[float], valid: Callable[[float], bool], what: str
) -> list[float]:
    """Distinct values, sorted; a NaN or an infinity never passes."""
    values = [float(value) for value in values]
    bad = [value for value in values if not (math.isfinite(value) and valid(value))]
    if not values or bad:
        raise ValueError(f"{name} must be {what}, got {_listed(bad or values)}")
    return sorted(set(values))


def _choices(name: str, values: Iterable[str], allowed: tuple[str, ...]) -> list[str]:
    """Distinct values, in the order given."""
    values = list(dict.fromkeys(values))
    bad = [repr(value) for value in values if value not in allowed]
    if not values or bad:
        raise ValueError(f"unknown {name} {_listed(bad)}: choose from {_listed(allowed)}")
    return values


def _field_densities(densities: Iterable[float]) -> list[float]:
    """Densities the paper's field can have (checked as a run would check them)."""
    densities = _numbers("densities", densities, lambda d: d > 0, "finite and > 0")
    for density in densities:
        try:
            resolve_rc(NODES, WIDTH, HEIGHT, None, density)
        except ValueError as error:
            raise ValueError(f"densities: {error}") from None
    return densities


def _seeds(trials: int, seed: int) -> range:
    if trials < 1:
        raise ValueError(f"trials must be at least 1, got {trials}")
    if not 0 <= seed <= MAX_SEED - trials + 1:
        raise ValueError(f"seeds {seed}..{seed + trials - 1} must lie in 0..{MAX_SEED}")
    return range(seed, seed + trials)


def check_workers(workers: int, name: str = "workers") -> None:
    """ValueError unless ``workers`` is a worker count a sweep may start."""
    if not 1 <= workers <= MAX_WORKERS:
        raise ValueError(f"{name} must be 1..{MAX_WORKERS}, got {workers}")


def _fits(runs: int, trials: int) -> None:
    """A plan small enough to hold in memory (and to finish)."""
    if runs > MAX_RUNS:
        raise ValueError(f"trials: {trials} per point make {runs:,} runs, over {MAX_RUNS:,}")


def _listed(values: Iterable) -> str:
    return ",".join(str(value) for value in values) or "nothing"


def code_id() -> str:
    """The code a row comes from: the git commit ("+dirty" with uncommitted changes),
    or the version when the code does not run from a checkout."""
    return commit() or f"version {version()}"


def run_trial(trial: Trial) -> dict:
    """Run one trial (in whatever process the executor chose) and return its CSV row,
    with the commit of the code that ran it."""
    run = {"fig4": _run_fig4_trial, "fig5": _run_fig5_trial, "faults": _run_fault_trial}
    return {**run[trial.experiment](trial), "commit": code_id()}


def _run_fig4_trial(trial: Trial) -> dict:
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


def _run_fig5_trial(trial: Trial) -> dict:
    # one topology per seed and the same start at every density: near the edge, in the
    # target's component at the sparsest density (so at every denser one too)
    base = random_deployment(NODES, WIDTH, HEIGHT, density=trial.base_density, seed=trial.seed)
    reached = bfs_levels(base)
    start = default_start(base, [reached.get(node) for node in range(base.n)])
    rc = math.sqrt(trial.density * WIDTH * HEIGHT / (NODES * math.pi))
    deployment = Deployment(base.positions, rc, base.targets, WIDTH, HEIGHT, "random", trial.seed)
    params = NavigationParams(
        listeners=trial.listeners, start=start, single_beacon=trial.beacon == "single"
    )
    result = run_mission(Mission(deployment, trial.seed, params), resolve_bus_config("radio"))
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
    if trial.fail:  # B and a share of the others crash at step 20
        node_faults = [
            NodeFault("crash", "B", at_step=20),
            NodeFault("crash", "random", at_step=20, share=trial.fail),
        ]
    attacks = _trial_attacks(trial.attack, deployment)
    mission = Mission(
        deployment,
        trial.seed,
        NavigationParams(),
        hardened=trial.mode != "paper",
        auth=trial.mode == "secure",
        channel=ChannelFaults(loss=trial.loss),
        faults=tuple(node_faults),
        attacks=tuple(attacks),
    )
    result = run_mission(mission, resolve_bus_config("radio"))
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
        "recoveries": sum(1 for t in result.triplets if t["end"].startswith("recovery")),
        "reachable": _still_reachable(deployment, result),
        "frequency_conflicts": result.frequency_conflicts,
        "actuators_on_at_end": result.actuators_on_at_end,
        "wall_s": result.wall_s,
    }


def _trial_attacks(kind: str, deployment: Deployment) -> list[Attack]:
    """A sinkhole at the field's centre; any other attack next to the node the UGV
    would take for its first B (the lowest level within r_c of its start)."""
    if kind == "none":
        return []
    if kind == "sinkhole":
        return [Attack("sinkhole", WIDTH / 2, HEIGHT / 2)]
    return [Attack(kind, victim=first_b(deployment))]


def first_b(deployment: Deployment) -> int:
    """The node of lowest BFS level within r_c of the default start (lowest id on ties)."""
    levels = bfs_levels(deployment)
    start = default_start(deployment, [levels.get(n) for n in range(deployment.n)])
    near = np.flatnonzero(
        np.linalg.norm(deployment.positions - np.array(start), axis=1) <= deployment.rc
    )
    reachable = [int(n) for n in near if levels.get(int(n)) is not None]
    return min(reachable or [int(n) for n in near], key=lambda n: (levels.get(n, 1 << 30), n))


def _still_reachable(deployment: Deployment, result) -> bool:
    """Could the UGV, where it ended, still reach a target through surviving nodes?"""
    graph = deployment.graph.copy()
    graph.remove_nodes_from(
        {event["node"] for event in result.faults.get("applied", []) if event["kind"] != "reboot"}
    )
    levels = bfs_levels(deployment, graph)
    distance = np.linalg.norm(deployment.positions - np.array(result.end), axis=1)
    return any(levels.get(int(n)) is not None for n in np.flatnonzero(distance <= deployment.rc))


def read_results(path: Path, experiment: str) -> list[dict]:
    """The finished rows of a results CSV ([] if there is none); a last line torn by an
    interruption is not one. SweepError for the columns of another sweep or a row that
    is not one of ``experiment``'s (garbage, or a trial twice)."""
    return _parse_results(path, experiment)[0]


def _parse_results(path: Path, experiment: str) -> tuple[list[dict], int]:
    """The rows, and the size of the file up to its last complete line."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return [], 0
    complete = data.rfind(b"\n") + 1
    try:
        text = data[:complete].decode("utf-8")
    except UnicodeDecodeError:
        raise SweepError(f"{path}: not a results CSV (not UTF-8 text)") from None
    try:
        return _rows(csv.reader(io.StringIO(text, newline="")), path, experiment), complete
    except csv.Error as error:
        raise SweepError(f"{path}: not CSV ({error})") from None


def _rows(reader, path: Path, experiment: str) -> list[dict]:
    fields = FIELDS[experiment]
    header = next(reader, None)
    if header is not None and header != fields:
        raise SweepError(f"{path}: {_columns_differ(header, experiment)}; use a fresh folder")
    rows, lines = [], {}
    for values in reader:
        reason = _garbage(values, fields, experiment, lines)
        if reason:
            raise SweepError(
                f"{path} line {reader.line_num}: {reason}; remove the line or use a fresh folder"
            )
        row = dict(zip(fields, values, strict=True))
        lines[row["key"]] = reader.line_num
        rows.append(row)
    return rows


def _columns_differ(header: list[str], experiment: str) -> str:
    others = [name for name, fields in FIELDS.items() if fields == header]
    if others:
        return f"holds a {others[0]} sweep, not {experiment}"
    missing = [name for name in FIELDS[experiment] if name not in header]
    extra = [name for name in header if name not in FIELDS[experiment]]
    return (
        f"its columns are not those of a {experiment} sweep of this version "
        f"(missing: {_listed(missing)}; unknown: {_listed(extra)})"
    )


def _garbage(values: list[str], fields: list[str], experiment: str, lines: dict) -> str:
    """Why a CSV record is not a row of the sweep ("" if it is one)."""
    if len(values) != len(fields):
        return f"{len(values)} values, not {len(fields)}"
    key, kind = values[0], values[1]
    if kind != experiment or not key.startswith(f"{experiment}|"):
        return f"not a {experiment} row"
    if key in lines:
        return f"the trial of line {lines[key]} again"
    return ""


def check_folder(out_dir: Path, experiment: str, allow_other_code: bool = False) -> list[dict]:
    """The finished rows in a sweep folder ([] for a new one), if it can take more of
    ``experiment``'s rows from this code; reads only, so a refused sweep writes nothing.

    Refused (SweepError): a file, another experiment, other columns, a garbage row, and
    rows of another commit unless ``allow_other_code`` (each row keeps its commit).
    """
    if not out_dir.exists():
        return []
    if not out_dir.is_dir():
        raise SweepError(f"{out_dir}: is a file, not a folder")
    manifest = _read_manifest(out_dir)
    if manifest is None and not (out_dir / RESULTS).exists():
        others = sorted(path.name for path in out_dir.iterdir() if path.name != LOCK)
        if others:
            raise SweepError(
                f"{out_dir}: holds other files ({_listed(others[:3])}), not a sweep: "
                "give an empty or a new folder"
            )
    if manifest is not None and manifest["experiment"] != experiment:
        raise SweepError(f"{out_dir}: holds a {manifest['experiment']} sweep, not {experiment}")
    rows = read_results(out_dir / RESULTS, experiment)
    code = code_id()
    other = Counter(row["commit"] for row in rows if row["commit"] != code)
    if other and not allow_other_code:
        made_by = ", ".join(f"{count} by {name or 'unknown code'}" for name, count in other.items())
        raise SweepError(
            f"{out_dir}: rows of other code ({made_by}; this is {code}): use a fresh folder "
            "to rerun them all, or allow other code (--allow-other-code) to add this code's rows"
        )
    return rows


def _read_manifest(out_dir: Path) -> dict | None:
    path = out_dir / MANIFEST
    if not path.exists():
        return None
    try:
        manifest = read_json(path, "manifest")
    except InputError as error:
        raise SweepError(str(error)) from None
    if not (
        isinstance(manifest, dict)
        and manifest.get("experiment") in FIELDS
        and isinstance(manifest.get("runs"), list)
    ):
        raise SweepError(f"{path}: not a sweep manifest (experiment and runs)")
    return manifest


def run_sweep(
    trials: list[Trial],
    out_dir: Path,
    workers: int = 1,
    executor: Executor | None = None,
    progress: bool = True,
    command: list[str] | None = None,
    allow_other_code: bool = False,
) -> list[dict]:
    """Run the trials not yet in ``out_dir/results.csv``, appending each row as it ends,
    and return the rows of ``trials``.

    The folder is locked for the whole run (a second sweep there is refused: SweepError)
    and checked by ``check_folder`` before anything is written. ``manifest.json`` records
    the run: provenance (``command``, default ``sys.argv``), start, end and how it ended,
    rows added. On any exception, KeyboardInterrupt included, the pool's workers are
    stopped at once (their running trials are lost; a resume reruns them) and every row
    already written stays whole.
    """
    experiment = _experiment_of(trials)
    check_workers(workers)
    check_folder(out_dir, experiment, allow_other_code)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise SweepError(f"{out_dir}: cannot make the folder ({error.strerror})") from None
    path = out_dir / RESULTS
    with _locked(out_dir):
        finished = check_folder(out_dir, experiment, allow_other_code)  # as it is now, locked
        manifest = _start_run(out_dir, experiment, command, len(trials), len(finished))
        _repair(path, experiment)
        done = {row["key"] for row in finished}
        todo = [trial for trial in trials if trial.key not in done]
        added = 0
        try:
            with (
                tqdm(
                    total=len(trials),
                    initial=len(trials) - len(todo),
                    disable=not progress,
                    file=sys.stderr,
                    desc=experiment,
                    unit="trial",
                ) as bar,
                path.open("a", newline="") as handle,
                _finished_rows(todo, workers, executor) as rows,
            ):
                writer = csv.DictWriter(handle, FIELDS[experiment])
                for row in rows:
                    _check_code(row, out_dir, allow_other_code)
                    writer.writerow(row)
                    handle.flush()
                    added += 1
                    bar.update()
        except BaseException as error:
            interrupted = isinstance(error, KeyboardInterrupt)
            _end_run(out_dir, manifest, "interrupted" if interrupted else f"failed: {error}", added)
            raise
        _end_run(out_dir, manifest, "finished", added)
    keys = {trial.key for trial in trials}
    return [row for row in read_results(path, experiment) if row["key"] in keys]


def _experiment_of(trials: list[Trial]) -> str:
    experiments = {trial.experiment for trial in trials}
    if len(experiments) != 1 or not experiments <= set(FIELDS):
        raise ValueError(f"a sweep runs trials of one experiment, got {_listed(experiments)}")
    return experiments.pop()


@contextlib.contextmanager
def _locked(out_dir: Path) -> Iterator[None]:
    """Hold the folder's lock file (with this pid in it) for the whole run: a second
    sweep into the same folder is refused instead of adding the same trials again.
    The lock goes with the process, however it ends."""
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(holding(out_dir, LOCK, "sweep"))
        except OutputError as error:  # busy, or not writable
            raise SweepError(str(error)) from None
        yield


def _repair(path: Path, experiment: str) -> None:
    """Cut a last line torn by an interruption; start a new file with the header."""
    size = _parse_results(path, experiment)[1]
    if path.exists() and path.stat().st_size != size:
        os.truncate(path, size)
    if size == 0:
        with path.open("w", newline="") as handle:
            csv.DictWriter(handle, FIELDS[experiment]).writeheader()


def _start_run(
    out_dir: Path, experiment: str, command: list[str] | None, planned: int, rows: int
) -> dict:
    manifest = _read_manifest(out_dir) or {"experiment": experiment, "runs": []}
    manifest["runs"].append(
        {
            "provenance": provenance(command),
            "started": _now(),
            "finished": None,  # stays None if the process is killed
            "status": "started",
            "trials_planned": planned,
            "rows_before": rows,
            "rows_added": None,
        }
    )
    try:  # the first write: a folder that cannot take it is left as it was
        write_json(out_dir / MANIFEST, manifest)
    except OSError as error:
        raise SweepError(f"{out_dir}: cannot write there ({error.strerror})") from None
    return manifest


def _end_run(out_dir: Path, manifest: dict, status: str, added: int) -> None:
    manifest["runs"][-1].update(finished=_now(), status=status, rows_added=added)
    write_json(out_dir / MANIFEST, manifest)


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _check_code(row: dict, out_dir: Path, allow_other_code: bool) -> None:
    """A worker elsewhere (a Dask cluster) may run other code than this process."""
    if row["commit"] != code_id() and not allow_other_code:
        raise SweepError(
            f"{out_dir}: a worker runs other code ({row['commit']}; this is {code_id()}): "
            "update the workers, or allow other code (--allow-other-code)"
        )


@contextlib.contextmanager
def _finished_rows(
    todo: list[Trial], workers: int, executor: Executor | None
) -> Iterator[Iterator[dict]]:
    """The rows of ``todo`` as they finish: here, on ``executor``, or on a process pool
    of ``workers`` that this function owns, stops and never leaves behind."""
    if executor is None and workers == 1:
        yield map(run_trial, todo)
        return
    pool = executor or ProcessPoolExecutor(  # no more workers than trials
        min(workers, len(todo)), initializer=_start_worker, initargs=(os.getpid(),)
    )
    futures = []
    try:
        for trial in todo:
            futures.append(pool.submit(run_trial, trial))
        yield (future.result() for future in as_completed(futures))
    except BaseException:
        for future in futures:
            future.cancel()
        if executor is None:
            _stop_workers(pool)
        raise
    if executor is None:
        pool.shutdown()


def _start_worker(parent: int) -> None:
    """A pool worker dies with its parent, even a SIGKILLed one (Linux's parent-death
    signal), and leaves Ctrl-C to it: the parent stops the pool and says so in one line."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the handler the parent may have set
    die_with_parent()
    if os.getppid() != parent:  # the parent died before we asked to follow it
        os._exit(1)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Stop a pool's workers now: ``shutdown`` would wait for their running trials
    (up to a minute each)."""
    workers = list((pool._processes or {}).values())  # no public way before Python 3.14
    pool.shutdown(wait=False, cancel_futures=True)
    for worker in workers:
        worker.terminate()
    for worker in workers:
        worker.join()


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
                # of the runs where the target could still be reached
                "success_reachable": _share(
                    [r["reached"] == "True" for r in group if r.get("reachable", "True") == "True"]
                ),
                "hijacked": sum(r["hijacked"] == "True" for r in group) / len(group),
                "R_mean": statistics.mean(ratios) if ratios else None,
                "extra_frames": statistics.mean(extra) if extra else None,
                "levels_ms": statistics.mean(float(r["levels_ms"]) for r in group),
                "levels_bfs": sum(r["levels_match_bfs"] == "True" for r in group) / len(group),
                "conflicts_mean": statistics.mean(int(r["frequency_conflicts"]) for r in group),
            }
        )
    return summary


def _field(row: dict) -> tuple[str, str]:
    """A faults row's field: its density and seed."""
    return row["density"], row["seed"]


def _share(flags: list[bool]) -> float | None:
    return sum(flags) / len(flags) if flags else None


def write_outputs(
    summary: list[dict], out_dir: Path, experiment: str, elapsed_s: float, rows: list[dict]
) -> None:
    """summary.csv, summary.md (with where its rows came from) and the PNG that mirrors
    the paper's figure, each written atomically."""
    if not summary:
        return
    columns = list(summary[0])
    with atomic_output(out_dir / "summary.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, columns)
        writer.writeheader()
        writer.writerows(summary)
    lines = [
        f"# {experiment}: {len(summary)} groups ({elapsed_s:.0f} s this run)",
        "",
        *_provenance_lines(out_dir, rows),
        "",
        "| " + " | ".join(columns) + " |",
        "|" + "---|" * len(columns),
    ]
    for row in summary:
        lines.append("| " + " | ".join(_cell(row[c]) for c in columns) + " |")
    write_text(out_dir / "summary.md", "\n".join(lines) + "\n")
    _plot(summary, out_dir, experiment)


def _provenance_lines(out_dir: Path, rows: list[dict]) -> list[str]:
    """The code of the rows, and every run of the command (from the manifest)."""
    commits = Counter(row["commit"] for row in rows)
    made_by = ", ".join(f"`{name or 'unknown'}` ({count})" for name, count in commits.items())
    lines = [f"{len(rows)} rows, made by code {made_by}. Runs ({MANIFEST}):", ""]
    for run in (_read_manifest(out_dir) or {"runs": []})["runs"]:
        origin = run["provenance"]
        lines.append(
            f"- {run['started']} to {run['finished'] or '?'}, {run['status']}, "
            f"{run['rows_added'] if run['rows_added'] is not None else '?'} rows added by "
            f"wsan-nav {origin['version']} at `{origin['commit'] or 'unknown'}`: "
            f"`{' '.join(origin['command'])}`"
        )
    return lines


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
    with atomic_output(out_dir / f"{experiment}.png", "wb") as handle:
        figure.savefig(handle, format="png")
    plt.close(figure)
