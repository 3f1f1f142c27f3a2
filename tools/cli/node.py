"""``wsan node``: the firmware of a range of nodes, one program on a shared bus."""

from __future__ import annotations

import argparse
from pathlib import Path

from wsan_nav.tools.cli import SUBCOMMANDS
from wsan_nav.tools.cli.rehearsal import (
    add_bus_options,
    add_hold_option,
    add_mission_option,
    bus,
    hold_from_args,
    mission_from_args,
    status,
)


def _id_range(text: str) -> range:
    try:
        first, _, last = text.partition("-")
        lo, hi = int(first), int(last or first)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected FIRST-LAST node ids, got {text!r}") from None
    if lo < 0 or hi < lo:
        raise argparse.ArgumentTypeError(f"expected 0 <= FIRST <= LAST, got {text!r}")
    return range(lo, hi + 1)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("node", help=SUBCOMMANDS["node"])
    add_mission_option(parser)
    parser.add_argument(
        "--nodes", type=_id_range, required=True, metavar="FIRST-LAST", help="node ids to run"
    )
    add_bus_options(parser, "channel")
    parser.add_argument("--report", type=Path, help="write a JSON report (levels, counters)")
    add_hold_option(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wsan_nav.tools.hil.programs import run_nodes

    mission = mission_from_args(args)
    if args.nodes.stop > mission.deployment.n:
        raise ValueError(f"--nodes: the mission has nodes 0-{mission.deployment.n - 1}")
    hold = hold_from_args(args)
    run_nodes(mission, bus(args, "channel"), args.nodes, args.report, status, hold)
    return 0
