"""Rows per second of a sweep on Dask clusters of 1 and of 2 workers on this machine.

Issue 15's goal: two single-threaded workers make at least 1.8x the rows per second of
one. Each cluster is set up as a real one is (docs/sweeps/README.md): a ``dask
scheduler`` process and separate ``dask worker --nthreads 1`` processes, started anew for
each count; the sweep runs in this process on ``tools/cluster.py``'s checked executor
into a fresh folder, timed from its first trial to its last row (the cluster's start and
the check of its workers are not counted, as they are not per row)::

    python -m wsan_nav.tools.dask_speedup                # fig5 at density 6, 15 seeds: 90 rows
    python -m wsan_nav.tools.dask_speedup --pool         # and the same on a process pool
    python -m wsan_nav.tools.dask_speedup -- fig4 --densities 10 --trials 20

It exits 1 when the goal is missed. The figures are the machine's as much as the code's:
run it on an idle machine (it prints the load average before and after); on a loaded one,
``--pool`` shows what the machine gives two processes without Dask.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

GOAL = 1.8  # the rows per second of 2 workers over those of 1, at least
SWEEP = ["fig5", "--densities", "6", "--trials", "15"]  # 90 rows, ~45 s on one worker


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m wsan_nav.tools.dask_speedup")
    parser.add_argument("--workers", default="1,2", help="worker counts, the first the base")
    parser.add_argument(
        "--pool",
        action="store_true",
        help="also time the sweep's own process pool at each count: the machine's speed-up "
        "without Dask (on a loaded machine, it tells the load from Dask's overhead)",
    )
    parser.add_argument("sweep", nargs="*", help=f"the sweep's experiment and options ({SWEEP})")
    args = parser.parse_args(argv)
    try:
        counts = [int(word) for word in args.workers.split(",")]
    except ValueError:
        parser.error(f"--workers: expected counts like 1,2, got {args.workers!r}")
    if len(counts) < 2 or min(counts) < 1:
        parser.error("--workers: at least two counts, each at least 1")
    trials = _plan(args.sweep or SWEEP, parser)
    print(f"load average before: {_load()}")
    rates: dict[str, dict[int, float]] = {"dask": {}, "pool": {}}
    with tempfile.TemporaryDirectory(prefix="dask-speedup-") as folder:
        for count in counts:
            for kind in ("dask", "pool") if args.pool else ("dask",):
                out = Path(folder) / f"{kind}-{count}"
                try:
                    rows, seconds = _measure(trials, count, out, kind == "dask")
                except ValueError as error:
                    print(f"dask_speedup: error: {error}", file=sys.stderr)
                    return 2
                rates[kind][count] = rows / seconds
                print(
                    f"{kind} {count} worker(s): {rows} rows in {seconds:.1f} s, "
                    f"{rows / seconds:.2f} rows/s"
                )
    print(f"load average after: {_load()}")
    base, met = counts[0], True
    for kind, rate in rates.items():
        for count in counts[1:] if rate else ():
            ratio = rate[count] / rate[base]
            verdict = ""
            if kind == "dask" and count == 2 * base:
                met &= ratio >= GOAL
                verdict = f" (goal {GOAL}x: {'met' if ratio >= GOAL else 'MISSED'})"
            print(f"{kind} {count} over {base}: {ratio:.2f}x{verdict}")
    return 0 if met else 1


def _plan(words: list[str], parser: argparse.ArgumentParser) -> list:
    """The trials of ``wsan sweep WORDS``, options checked as the command checks them."""
    from wsan_nav.tools.cli import build_parser
    from wsan_nav.tools.experiments import experiment

    sweep = build_parser("sweep").parse_args(["sweep", *words])
    try:
        return experiment(sweep.experiment).plan_from_args(sweep)
    except ValueError as error:
        parser.error(f"--{error}")


def _measure(trials: list, workers: int, out: Path, dask: bool) -> tuple[int, float]:
    """Rows and seconds of the sweep on a new cluster of ``workers``, or on the sweep's
    own pool of them."""
    from wsan_nav.tools.cluster import dask_executor
    from wsan_nav.tools.sweep import run_sweep

    if not dask:
        started = time.perf_counter()
        rows = run_sweep(trials, out, workers, progress=False, allow_other_code=True)
        return len(rows), time.perf_counter() - started
    experiment = trials[0].experiment
    with _cluster(workers, out.with_suffix(".json")) as address:
        # other code: a tree others commit to meanwhile (rows are timed, not kept)
        with dask_executor(address, None, experiment, allow_other_code=True) as (executor, cluster):
            if len(cluster.threads) != workers:
                raise SystemExit(f"the cluster has {cluster}, not {workers} workers")
            started = time.perf_counter()
            rows = run_sweep(trials, out, executor=executor, progress=False, allow_other_code=True)
            return len(rows), time.perf_counter() - started


@contextlib.contextmanager
def _cluster(workers: int, scheduler_file: Path) -> Iterator[str]:
    """A scheduler and ``workers`` single-threaded worker processes, all stopped at the
    end; the scheduler's address once every worker has joined."""
    from distributed import Client

    dask = [sys.executable, "-m"]
    processes = []
    try:
        processes.append(
            _start(
                *dask,
                "distributed.cli.dask_scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(scheduler_file),
            )
        )
        for _ in range(workers):
            processes.append(
                _start(
                    *dask,
                    "distributed.cli.dask_worker",
                    "--scheduler-file",
                    str(scheduler_file),
                    "--nthreads",
                    "1",
                    "--nworkers",
                    "1",
                    "--no-dashboard",
                )
            )
        deadline = time.monotonic() + 60
        while not scheduler_file.exists():
            if time.monotonic() > deadline:
                raise SystemExit("the scheduler did not start within 60 s")
            time.sleep(0.1)
        with Client(scheduler_file=str(scheduler_file)) as client:
            client.wait_for_workers(workers, timeout=60)
            address = client.scheduler.address
        yield address
    finally:
        for process in reversed(processes):  # workers first, then the scheduler
            _stop(process)


def _start(*command: str) -> subprocess.Popen:
    """A process in a session of its own (its nanny's worker with it), quiet."""
    return subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )


def _stop(process: subprocess.Popen) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(timeout=20)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait()


def _load() -> str:
    return " ".join(f"{value:.2f}" for value in os.getloadavg())


if __name__ == "__main__":
    sys.exit(main())
