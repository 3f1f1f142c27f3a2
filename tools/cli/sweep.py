"""``wsan sweep``: the paper's experiments (Fig. 4, Fig. 5) as resumable sweeps."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

from wsan_nav.tools.sweep import (
    DEFAULT_DENSITIES,
    DEFAULT_LISTENERS,
    MODES,
    plan,
    plan_faults,
    run_sweep,
    summarize,
    write_outputs,
)


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like 4,6,8, got {text!r}") from None


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers like 4,8,16, got {text!r}") from None


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("sweep", help="the paper's experiments, resumable and parallel")
    experiments = parser.add_subparsers(dest="experiment", required=True, parser_class=type(parser))
    for name, text in (
        ("fig4", "Algorithm 1 messages per node vs density"),
        ("fig5", "R and p_i vs density per listener count, with the baseline"),
        ("faults", "loss x failed nodes x attack x protocol mode, 400 nodes at density 10"),
    ):
        sub = experiments.add_parser(name, help=text)
        sub.add_argument(
            "--densities", type=_floats, default=DEFAULT_DENSITIES, help="densities (6,8,...,24)"
        )
        sub.add_argument("--trials", type=int, help="trials per point (100; faults: 10)")
        sub.add_argument("--seed", type=int, default=0, help="first trial seed (0)")
        sub.add_argument("--workers", type=int, default=1, help="worker processes (1)")
        sub.add_argument(
            "--dask",
            metavar="ADDRESS",
            help="run on a Dask cluster (scheduler address, or 'local')",
        )
        sub.add_argument(
            "--out",
            type=Path,
            default=Path(f"sweeps/{name}"),
            help=f"output folder (sweeps/{name}); a rerun resumes there",
        )
        sub.add_argument("--no-progress", action="store_true", help="no progress bar")
        if name == "faults":
            sub.add_argument(
                "--losses", type=_floats, default=(0.0, 0.1, 0.2), help="loss rates (0,0.1,0.2)"
            )
            sub.add_argument(
                "--fails",
                type=_floats,
                default=(0.0, 0.05),
                help="shares of nodes failing at step 20, with B (0,0.05)",
            )
            sub.add_argument(
                "--attacks",
                type=lambda t: tuple(t.split(",")),
                default=("none", "sinkhole"),
                help="none,sinkhole",
            )
            sub.add_argument(
                "--modes",
                type=lambda t: tuple(t.split(",")),
                default=MODES,
                help="paper,hardened,secure",
            )
        if name == "fig5":
            sub.add_argument(
                "--listeners",
                type=_ints,
                default=DEFAULT_LISTENERS,
                help="listener counts (4,8,16,32)",
            )
            sub.add_argument(
                "--no-baseline", action="store_true", help="skip the single-beacon baseline"
            )
        sub.set_defaults(func=run)


@contextlib.contextmanager
def _dask_executor(address: str):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ValueError(
            "--dask needs the 'distributed' package: pip install 'wsan-nav[dask]'"
        ) from None
    cluster = (
        LocalCluster(processes=True, n_workers=2, threads_per_worker=1)
        if address == "local"
        else None
    )
    client = Client(cluster or address)
    try:
        yield client.get_executor()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run(args: argparse.Namespace) -> int:
    if args.workers < 1:
        raise ValueError("--workers must be at least 1")
    if args.experiment == "faults":
        trials = plan_faults(
            args.losses,
            args.fails,
            args.attacks,
            args.modes,
            10 if args.trials is None else args.trials,
            args.seed,
        )
    else:
        trials = plan(
            args.experiment,
            args.densities,
            100 if args.trials is None else args.trials,
            getattr(args, "listeners", DEFAULT_LISTENERS),
            not getattr(args, "no_baseline", False),
            args.seed,
        )
    started = time.perf_counter()
    progress = not args.no_progress
    if args.dask:
        with _dask_executor(args.dask) as executor:
            rows = run_sweep(trials, args.out, executor=executor, progress=progress)
    else:
        rows = run_sweep(trials, args.out, args.workers, progress=progress)
    elapsed = time.perf_counter() - started
    summary = summarize(rows)
    write_outputs(summary, args.out, args.experiment, elapsed)
    print(
        f"{len(rows)} trials in {args.out} ({elapsed:.1f} s this run): "
        f"results.csv, summary.csv, summary.md, {args.experiment}.png",
        file=sys.stderr,
    )
    print((args.out / "summary.md").read_text())
    return 0
