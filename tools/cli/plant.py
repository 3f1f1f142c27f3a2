"""``wsan plant``: geometry, actuator physics, listener ADC, drive and the UGV's radio."""

from __future__ import annotations

import argparse
from pathlib import Path

from wsan_nav.tools.cli import SUBCOMMANDS
from wsan_nav.tools.cli.rehearsal import (
    add_bus_options,
    add_mission_option,
    bus,
    mission_from_args,
    status,
)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("plant", help=SUBCOMMANDS["plant"])
    add_mission_option(parser)
    add_bus_options(parser, "channel", "radio-channel", "ugv-channel")
    parser.add_argument("--report", type=Path, help="write a JSON report (the true path)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wsan_nav.tools.hil.programs import run_plant

    mission = mission_from_args(args)
    network, radio, internal = (bus(args, c) for c in ("channel", "radio_channel", "ugv_channel"))
    run_plant(mission, network, radio, internal, args.report, status)
    return 0
