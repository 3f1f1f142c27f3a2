"""``wsan master``: a rehearsal's time master and node-fault injector."""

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
    parser = subparsers.add_parser("master", help=SUBCOMMANDS["master"])
    add_mission_option(parser)
    add_bus_options(parser, "channel", "radio-channel", "ugv-channel")
    parser.add_argument("--report", type=Path, help="write a JSON report (faults applied)")
    add_hold_option(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wsan_nav.tools.hil.programs import run_master

    mission = mission_from_args(args)
    network, radio, internal = (bus(args, c) for c in ("channel", "radio_channel", "ugv_channel"))
    hold = hold_from_args(args)
    run_master(mission, network, radio, internal, args.report, status, hold)
    return 0
