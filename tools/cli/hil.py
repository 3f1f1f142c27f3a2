"""``wsan hil``: the whole mission as separate programs on a shared bus."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from wsan_nav.tools.cli.navigate import add_ugv_options, params_from_args
from wsan_nav.tools.cli.options import add_deployment_options, deployment_from_args
from wsan_nav.tools.hil.launcher import HilError, run_hil, signal_to_interrupt
from wsan_nav.tools.hil.mission import (
    compare_in_process,
    load_mission,
    make_mission,
    rehearsal_scenario,
    write_mission,
)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "hil", help="rehearse a mission: nodes, plant and UGV as separate programs"
    )
    add_deployment_options(parser)
    add_ugv_options(parser)
    group = parser.add_argument_group("rehearsal")
    group.add_argument("--mission", type=Path, metavar="FILE", help="run this mission file")
    group.add_argument(
        "--mission-out", type=Path, metavar="FILE", help="write the mission file and stop"
    )
    group.add_argument(
        "--interface",
        default="remote",
        help="remote: python-can-remote servers on 127.0.0.1 (default); socketcan: vcan0-2; "
        "any other python-can interface that spans processes, with the three channels",
    )
    group.add_argument("--channel", help="network channel (default: vcan0, or a new server)")
    group.add_argument("--radio-channel", help="the UGV's radio channel (vcan1)")
    group.add_argument("--ugv-channel", help="the UGV's internal channel (vcan2)")
    group.add_argument(
        "--node-programs", type=int, default=2, help="node programs to split the field over (2)"
    )
    group.add_argument("--trace", type=Path, metavar="FILE", help="merged trace (.log, .asc, ...)")
    group.add_argument("--workdir", type=Path, help="reports and logs (default: a temporary one)")
    group.add_argument("--timeout", type=float, default=600.0, help="seconds per stage (600)")
    group.add_argument(
        "--check",
        action="store_true",
        help="also run the mission in-process and compare levels, triplets and path",
    )
    group.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def _channels(args: argparse.Namespace) -> dict[str, str] | None:
    given = {"network": args.channel, "radio": args.radio_channel, "ugv": args.ugv_channel}
    if all(value is None for value in given.values()):
        return None
    missing = [name for name, value in given.items() if value is None]
    if missing:
        raise ValueError("give all of --channel, --radio-channel and --ugv-channel, or none")
    return given


def run(args: argparse.Namespace) -> int:
    if args.mission is not None:
        if not args.mission.exists():
            raise ValueError(f"--mission: {args.mission}: no such file")
        mission = load_mission(args.mission)
    else:
        params = replace(params_from_args(args), ugv_channel=None)
        mission = make_mission(deployment_from_args(args), args.seed, params)
    if args.mission_out is not None:
        write_mission(mission, args.mission_out)
        return 0
    channels = _channels(args)
    signal_to_interrupt()
    with tempfile.TemporaryDirectory(prefix="wsan-hil-") as scratch:
        workdir = args.workdir or Path(scratch)
        workdir.mkdir(parents=True, exist_ok=True)
        mission_path = write_mission(mission, workdir / "mission.json")
        try:
            summary = run_hil(
                mission_path,
                workdir,
                args.interface,
                channels,
                args.node_programs,
                args.trace,
                args.timeout,
                log=lambda text: print(f"wsan hil: {text}", file=sys.stderr, flush=True),
            )
        except HilError as error:
            print(f"wsan hil: error: {error}", file=sys.stderr)
            return 1
    differences = compare_in_process(mission, summary) if args.check else {}
    if args.check:
        summary["differences_from_in_process"] = differences
    if args.trace is not None:
        scenario = rehearsal_scenario(mission, summary)
        args.trace.with_suffix(".json").write_text(json.dumps(scenario, indent=1))
    shown = {k: v for k, v in summary.items() if k not in ("levels", "path", "reports", "minima")}
    print(json.dumps(shown) if args.json else _format(shown))
    for aspect, detail in differences.items():
        print(f"wsan hil: {aspect} differ from the in-process run: {detail}", file=sys.stderr)
    return 0 if summary["reached"] and not differences else 1


def _format(summary: dict) -> str:
    lines = [f"{key}: {value}" for key, value in summary.items() if key != "triplets"]
    lines.append(f"triplets: {len(summary['triplets'])}")
    return "\n".join(lines)
