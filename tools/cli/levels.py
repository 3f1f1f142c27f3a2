"""``wsan levels``: run Algorithm 1 and check every level against networkx BFS."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from wsan_nav.tools.cli import SUBCOMMANDS
from wsan_nav.tools.cli.options import (
    add_deployment_options,
    add_fault_options,
    add_runtime_options,
    bus_config_from_args,
    check_faults_fit,
    check_run_outputs,
    deployment_file,
    deployment_from_args,
    mode_from_args,
    seed_from_args,
)
from wsan_nav.tools.files import write_json
from wsan_nav.tools.params import NavigationParams
from wsan_nav.tools.progress import add_quiet_option, progress_for
from wsan_nav.tools.provenance import result_json

if TYPE_CHECKING:
    from wsan_nav.tools.levels import LevelsResult


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("levels", help=SUBCOMMANDS["levels"])
    add_deployment_options(parser)
    add_runtime_options(parser)
    add_fault_options(parser)
    parser.add_argument(
        "--scenario-out", type=Path, metavar="FILE", help="write the deployment and levels"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_quiet_option(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wsan_nav.tools.mission import Mission, run_mission_levels
    from wsan_nav.tools.scenario import levels_scenario

    check_run_outputs(
        {"--trace": args.trace, "--scenario-out": args.scenario_out},
        {"--deployment": deployment_file(args)},
    )
    rates = args.bitrate
    if rates.ugv is not None and rates.ugv != rates.net:  # ugv=RATE, not one for both
        raise ValueError(
            f"--bitrate {rates}: ugv= has no effect without a UGV (Algorithm 1 is the network's)"
        )
    deployment = deployment_from_args(args)
    check_faults_fit(args, deployment, navigation=False)
    bus_config = bus_config_from_args(args)
    mission = Mission(
        deployment,
        seed_from_args(args),
        NavigationParams(),
        bitrates=args.bitrate,
        **mode_from_args(args),
    )
    with progress_for(args) as progress:
        result = run_mission_levels(mission, bus_config, args.runtime, args.trace, progress)
    if args.scenario_out:
        write_json(args.scenario_out, levels_scenario(deployment, result))
    print(result_json(result.summary()) if args.json else format_summary(result))
    _never_applied(result)
    return 0 if result.levels_match_bfs else 1


def _never_applied(result: LevelsResult) -> None:
    """Name on stderr the planned faults that never applied (a reboot of a node removed
    first): the levels' verdict stands, but the run was not the one asked for."""
    from wsan_nav.tools.cli.navigate import print_never_applied  # not for --help
    from wsan_nav.tools.faults import NodeFault

    pending = [str(NodeFault(**entry)) for entry in result.faults.get("pending", [])]
    if pending:
        refused = result.faults.get("refused", [])
        print_never_applied("levels", pending, refused, f"{result.clock_ms} ms")


def format_summary(result: LevelsResult) -> str:
    """The human-readable summary."""
    mpn = result.messages_per_node
    lines = [
        f"nodes             {result.nodes} ({result.edges} edges, r_c {result.rc:.2f}, "
        f"density {result.density:.2f})",
        f"targets           {', '.join(map(str, result.targets))}",
        f"runtime           {result.runtime} on {result.interface}",
        f"max level         {result.max_level}"
        + (f"  ({result.unreachable} nodes cannot reach a target)" if result.unreachable else ""),
        f"broadcasts        {result.broadcasts}",
        f"messages per node mean {mpn['mean']:.2f}, max {mpn['max']:.0f}",
        f"frames on the bus {result.frames} sent, {result.deliveries} delivered",
        f"dropped frames    {sum(result.dropped.values())}",
        f"emulated time     {result.clock_ms} ms",
        f"wall time         {result.wall_s:.3f} s",
        f"levels_match_bfs  {str(result.levels_match_bfs).lower()}"
        + ("" if result.finished else f"  ({result.end_reason})"),
    ]
    from wsan_nav.tools.cli.navigate import bus_line  # navigate's options: not for --help

    lines.extend(bus_line(channel, report) for channel, report in result.bus.items())
    return "\n".join(lines)
