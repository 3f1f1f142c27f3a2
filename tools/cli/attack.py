"""``wsan attack``: the attackers of a mission, one program on the shared bus."""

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


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("attack", help=SUBCOMMANDS["attack"])
    add_mission_option(parser)
    add_bus_options(parser, "channel")
    parser.add_argument("--report", type=Path, help="write a JSON report (what they sent)")
    add_hold_option(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wsan_nav.tools.hil.programs import run_attackers

    mission = mission_from_args(args)
    if not mission.attacks:
        raise ValueError(f"--mission: {args.mission} has no attacks")
    hold = hold_from_args(args)
    run_attackers(mission, bus(args, "channel"), args.report, status, hold)
    return 0
