"""``wsan ugv``: the UGV controller alone, the device under test of a rehearsal."""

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
    parser = subparsers.add_parser("ugv", help=SUBCOMMANDS["ugv"])
    add_mission_option(parser)
    add_bus_options(parser, "radio-channel", "ugv-channel")
    parser.add_argument("--report", type=Path, help="write a JSON report (phases, outcome)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wsan_nav.tools.hil.programs import run_ugv

    mission = mission_from_args(args)
    radio, internal = bus(args, "radio_channel"), bus(args, "ugv_channel")
    report = run_ugv(mission, radio, internal, args.report, status)
    print(f"outcome {report['outcome']}", flush=True)
    return 0 if report["outcome"] == "reached" else 1
