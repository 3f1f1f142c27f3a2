"""``wsan bench``: the performance table, with every target and where it stands."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from wsan_nav.tools.cli import SUBCOMMANDS
from wsan_nav.tools.provenance import result_json
from wsan_nav.ugv.plant.limits import MAX_NODES

if TYPE_CHECKING:
    from wsan_nav.tools.bench import BenchResult


def _sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected sizes like 100,400, got {text!r}") from None
    if not sizes or min(sizes) < 2 or max(sizes) > MAX_NODES:
        raise argparse.ArgumentTypeError(f"sizes must be 2..{MAX_NODES} nodes")
    return sizes


def _navigate_nodes(text: str) -> int:
    """Checked before the first benchmark runs, not after minutes of them."""
    try:
        nodes = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a node count, got {text!r}") from None
    if nodes != 0 and not 2 <= nodes <= MAX_NODES:
        raise argparse.ArgumentTypeError(f"must be 0 (skip) or 2..{MAX_NODES} nodes")
    return nodes


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bench", help=SUBCOMMANDS["bench"])
    parser.add_argument(
        "--sizes",
        type=_sizes,
        help=(
            "scaling sizes (100,400,1600,6400,10000); 100,1600,10000,100000 measures "
            f"the issue's 100,000-node goals (up to {MAX_NODES:,} nodes)"
        ),
    )
    parser.add_argument(
        "--repeat",
        type=int,
        default=3,
        help="runs of each short benchmark: best of N in process, median of N whole processes (3)",
    )
    parser.add_argument(
        "--navigate-nodes",
        type=_navigate_nodes,
        default=6_400,
        help="nodes of the large navigation (6400; 0 skips it)",
    )
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wsan_nav.tools.bench import SCALING_SIZES, run_bench

    if args.repeat < 1:
        raise ValueError("--repeat must be at least 1")
    progress = None if args.json else (lambda text: print(text, file=sys.stderr, flush=True))
    sizes = args.sizes or SCALING_SIZES
    bench = run_bench(sizes, args.repeat, args.seed, args.navigate_nodes or None, progress)
    if args.json:
        targets = [target.to_json() for target in bench.targets]
        report = {"rows": bench.rows, "targets": targets, "notes": bench.notes, "met": bench.met}
        print(result_json(report))
    else:
        print(format_table(bench))
    return 0 if bench.met else 1


def _amount(value: float | None, unit: str) -> str:
    return "not measured" if value is None else f"{value:.3g} {unit}".rstrip()


def _cell(row: dict, key: str, width: int, spec: str) -> str:
    """``row[key]`` formatted, or blank where the row has no such figure."""
    value = row.get(key)
    return f"{'' if value is None else format(value, spec):>{width}}"


def _row_lines(row: dict) -> list[str]:
    nodes = "" if row["nodes"] is None else row["nodes"]
    lines = [
        f"{row['bench']:<16} {nodes:>6} {row['interface']:>7} {row['wall_s']:>8.3f} "
        f"{_cell(row, 'frames', 8, 'd')} {_cell(row, 'deliveries', 9, 'd')} "
        f"{_cell(row, 'us_per_delivery', 9, '.2f')} {_cell(row, 'peak_rss_mib', 6, '.0f')}  "
        f"{'yes' if row['ok'] else 'NO'}"
    ]
    if "frames_per_s" in row:
        lines.append(
            f"{'':<16} {'':>6} {'':>7} {'':>8} {row['frames_per_s']:>8.0f}/s "
            f"{row['deliveries_per_s']:>7.0f}/s  (end to end)"
        )
    if "kib_per_node" in row:
        since, per_node = row["kib_per_node_from"], row["kib_per_node"]
        how = f"peak RSS growth from {since:,} nodes" if since else "peak RSS over nodes"
        figure = "not measured" if per_node is None else f"{per_node:.3g} KiB"
        lines.append(f"{'':<16} memory per node: {figure} ({how})")
    if "emulated_s" in row and "frames_per_s" not in row:
        lines.append(f"{'':<16} emulated bus time: {row['emulated_s']:.3f} s")
    return lines


def format_table(bench: BenchResult) -> str:
    """The rows, then every target with its value, goal and their ratio, then the notes."""
    header = (
        f"{'bench':<16} {'nodes':>6} {'iface':>7} {'wall s':>8} {'frames':>8} "
        f"{'deliv.':>9} {'us/deliv':>9} {'MiB':>6}  ok"
    )
    lines = [header, "-" * len(header)]
    for row in bench.rows:
        lines.extend(_row_lines(row))
    lines.append("")
    for target in bench.targets:
        goal = "at most" if target.at_most else "at least"
        value, wanted = _amount(target.value, target.unit), _amount(target.goal, target.unit)
        ratio = "" if target.ratio is None else f"; value/goal {target.ratio:.3f}"
        lines.append(
            f"{'MET ' if target.met else 'MISS'}  {target.name}: {value} ({goal} {wanted}{ratio})"
        )
    missed = sum(not target.met for target in bench.targets)
    lines.append(f"{len(bench.targets) - missed} met, {missed} missed")
    lines.extend(f"note: {note}" for note in bench.notes)
    return "\n".join(lines)
