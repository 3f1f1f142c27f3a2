"""``wsan hil``: the whole mission as separate programs on a shared bus."""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import threading
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING

from wsan_nav.bus.outputs import output_target
from wsan_nav.tools.cli import SUBCOMMANDS
from wsan_nav.tools.cli.navigate import (
    add_ugv_options,
    params_from_args,
    print_never_applied,
    ugv_options_given,
)
from wsan_nav.tools.cli.options import (
    add_deployment_options,
    add_fault_options,
    add_watch_option,
    check_run_outputs,
    deployment_file,
    deployment_from_args,
    deployment_options_given,
    mode_from_args,
    mode_options_given,
    options_given,
    refuse_ignored,
    seed_from_args,
    serving_address,
)
from wsan_nav.tools.files import OutputError, holding, write_json
from wsan_nav.tools.provenance import result_json

if TYPE_CHECKING:
    from wsan_nav.tools.mission import Mission

#: what a rehearsal runs with unless told (None in the options: "not given")
INTERFACE, NODE_PROGRAMS, STAGE_TIMEOUT_S = "remote", 2, 600.0
#: the options of a run, which mean nothing to --mission-out (it only writes the file)
_RUN_OPTIONS = {
    "interface": "--interface",
    "node_programs": "--node-programs",
    "timeout": "--timeout",
    "trace": "--trace",
    "workdir": "--workdir",
    "watch": "--watch",
    "channel": "--channel",
    "radio_channel": "--radio-channel",
    "ugv_channel": "--ugv-channel",
    "check": "--check",
    "json": "--json",
}


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value <= threading.TIMEOUT_MAX:
        raise argparse.ArgumentTypeError(
            f"expected seconds in (0, {threading.TIMEOUT_MAX:.0f}], got {text!r}"
        )
    return value


def _programs(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number of programs >= 1, got {text!r}")
    return value


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("hil", help=SUBCOMMANDS["hil"])
    add_deployment_options(parser)
    add_ugv_options(parser)
    add_fault_options(parser)
    group = parser.add_argument_group("rehearsal")
    group.add_argument("--mission", type=Path, metavar="FILE", help="run this mission file")
    group.add_argument(
        "--mission-out", type=Path, metavar="FILE", help="write the mission file and stop"
    )
    group.add_argument(
        "--interface",
        help=f"{INTERFACE}: python-can-remote servers on 127.0.0.1 (default); socketcan: vcan0-2; "
        "any other python-can interface that spans processes, with the three channels",
    )
    group.add_argument("--channel", help="network channel (default: vcan0, or a new server)")
    group.add_argument("--radio-channel", help="the UGV's radio channel (vcan1)")
    group.add_argument("--ugv-channel", help="the UGV's internal channel (vcan2)")
    group.add_argument(
        "--node-programs",
        type=_programs,
        help=f"node programs to split the field over ({NODE_PROGRAMS})",
    )
    group.add_argument(
        "--trace",
        type=Path,
        metavar="FILE",
        help="merged trace (.log, .asc, ...), and its scenario next to it (FILE.json)",
    )
    add_watch_option(
        group, "also serve the live view (wsan watch) there, attached before the field powers on"
    )
    group.add_argument("--workdir", type=Path, help="reports and logs (default: a temporary one)")
    group.add_argument("--timeout", type=_seconds, help=f"seconds per stage ({STAGE_TIMEOUT_S:g})")
    group.add_argument(
        "--check",
        action="store_true",
        default=None,
        help="also run the mission in-process and compare levels, triplets and path",
    )
    group.add_argument("--json", action="store_true", default=None, help="print one JSON object")
    parser.set_defaults(func=run)


def _channels(args: argparse.Namespace) -> dict[str, str] | None:
    given = {"--channel": args.channel, "--radio-channel": args.radio_channel}
    given["--ugv-channel"] = args.ugv_channel
    if all(value is None for value in given.values()):
        return None
    if any(value is None for value in given.values()):
        raise ValueError("give all of --channel, --radio-channel and --ugv-channel, or none")
    options = list(given)
    for i, option in enumerate(options):
        for other in options[i + 1 :]:
            if given[option] == given[other]:
                raise ValueError(f"{option} and {other} are the same channel {given[option]}")
    return dict(zip(("network", "radio", "ugv"), given.values(), strict=True))


WORKDIR_LOCK = "hil.lock"  # held while a rehearsal runs; marks a folder as one's


def _check_workdir(workdir: Path | None, trace: Path | None) -> None:
    """--workdir: a folder that is there or can be made, that holds no output, and
    that is empty or a rehearsal's own (its lock file says so): the programs write
    their reports and logs there, and would replace anybody else's files."""
    if workdir is None:
        return
    if workdir.exists() and not workdir.is_dir():
        raise OutputError(f"--workdir: {workdir} is not a folder")
    if trace is not None and workdir.resolve() in trace.resolve().parents:
        raise OutputError(f"--trace {trace} is inside --workdir, where the programs write theirs")
    if workdir.is_dir() and any(workdir.iterdir()) and not (workdir / WORKDIR_LOCK).exists():
        raise OutputError(
            f"--workdir: {workdir} holds other files; give an empty folder, a new one, "
            "or one an earlier rehearsal used"
        )
    if not workdir.exists() and not workdir.parent.is_dir():
        raise OutputError(f"--workdir: {workdir}: folder {workdir.parent} does not exist")
    try:  # the only reliable test: make a file there (and remove it)
        with tempfile.NamedTemporaryFile(dir=workdir if workdir.exists() else workdir.parent):
            pass
    except OSError as error:
        raise OutputError(f"--workdir: {workdir}: cannot write there ({error.strerror})") from None


def _check_outputs(args: argparse.Namespace) -> None:
    """Every output, before anything is read or started."""
    if args.mission_out is not None:
        refuse_ignored(options_given(args, _RUN_OPTIONS), "with --mission-out, which only writes")
    if args.trace is not None and output_target(args.trace, "--trace").stdout:
        raise OutputError("--trace: a rehearsal's trace is a file: its scenario goes next to it")
    scenario = None if args.trace is None else args.trace.with_suffix(".json")
    check_run_outputs(
        {
            "--mission-out": args.mission_out,
            "--trace": args.trace,
            "--trace's scenario": scenario,
        },
        {"--mission": args.mission, "--deployment": deployment_file(args)},
    )
    _check_workdir(args.workdir, args.trace)


def _mission(args: argparse.Namespace) -> Mission:
    """The mission a file or the options describe, checked alike (and one UGV)."""
    from wsan_nav.tools.mission import check_rehearsable, load_mission, make_mission

    if args.mission is None:
        deployment = deployment_from_args(args)
        params = params_from_args(args, deployment)
        mission = make_mission(deployment, seed_from_args(args), params, **mode_from_args(args))
    else:
        given = deployment_options_given(args) + ugv_options_given(args)
        refuse_ignored(given + mode_options_given(args), "with --mission")
        mission = load_mission(args.mission)
    check_rehearsable(
        mission, f"--ugvs {mission.params.ugvs}" if args.mission is None else str(args.mission)
    )
    return mission


def run(args: argparse.Namespace) -> int:
    from wsan_nav.tools.hil.launcher import HilError, node_ranges, run_hil
    from wsan_nav.tools.hil.mission import (
        compare_in_process,
        expected_differences,
        rehearsal_scenario,
    )
    from wsan_nav.tools.mission import write_mission

    channels = _channels(args)
    _check_outputs(args)
    watch = None if args.watch is None else serving_address(args.watch, "--watch")
    mission = _mission(args)
    if args.mission_out is not None:
        write_mission(mission, args.mission_out)
        return 0
    programs = args.node_programs or NODE_PROGRAMS
    node_ranges(mission.deployment.n, programs)
    with tempfile.TemporaryDirectory(prefix="wsan-hil-") as scratch:
        workdir = args.workdir or Path(scratch)
        workdir.mkdir(exist_ok=True)
        try:
            with holding(workdir, WORKDIR_LOCK, "rehearsal"):
                mission_path = write_mission(mission, workdir / "mission.json")
                summary = run_hil(
                    mission_path,
                    workdir,
                    args.interface or INTERFACE,
                    channels,
                    programs,
                    args.trace,
                    args.timeout or STAGE_TIMEOUT_S,
                    log=lambda text: print(f"wsan hil: {text}", file=sys.stderr, flush=True),
                    watch=None if watch is None else "{}:{}".format(*watch),
                )
        except HilError as error:
            print(f"wsan hil: error: {error}", file=sys.stderr)
            return 1
    differences = compare_in_process(mission, summary) if args.check else {}
    lost = _tx_dropped(summary)
    if args.check and lost:
        differences["tx_dropped"] = lost
    expected = expected_differences(mission)
    if args.check:
        summary["differences_from_in_process"] = differences
        summary["expected_differences"] = {a: expected[a] for a in differences if a in expected}
    if args.trace is not None:
        write_json(args.trace.with_suffix(".json"), rehearsal_scenario(mission, summary))
    shown = {k: v for k, v in summary.items() if k not in ("levels", "path", "reports", "minima")}
    print(result_json(shown) if args.json else format_summary(summary))
    if lost and not args.check:
        print(f"wsan hil: {lost}", file=sys.stderr)
    for aspect, detail in differences.items():
        why = f" (expected: {expected[aspect]})" if aspect in expected else ""
        print(f"wsan hil: {aspect} differ from the in-process run: {detail}{why}", file=sys.stderr)
    never_applied = summary.get("never_applied", [])
    if never_applied:
        end = f"step {summary['steps']}"
        print_never_applied("hil", never_applied, summary["faults_refused"], end)
    unexpected = [aspect for aspect in differences if aspect not in expected]
    return 0 if summary["reached"] and not unexpected and not never_applied else 1


def _tx_dropped(summary: dict) -> str | None:
    """In words, the frames the programs gave up on a full transmit queue (None if
    none): frames the in-process run sent and the rehearsal lost, never an expected
    difference."""
    if not summary.get("tx_dropped"):
        return None
    where = ", ".join(f"{name}: {n}" for name, n in summary["tx_dropped_by_program"].items())
    return f"{summary['tx_dropped']} frame(s) given up on a full transmit queue ({where})"


def format_summary(summary: dict) -> str:
    """The one-screen summary, in the rows of ``wsan navigate``'s."""
    (x, y), (u, v) = summary["path"][0], summary["path"][-1]
    r_text = "n/a" if summary["R"] is None else f"{summary['R']:.4f}"
    minima, violations = summary["lemma1_checked"], summary["lemma1_violations"]
    field_checked = summary["lemma1_field_checked"]
    outcome = summary["outcome"] + (
        f" (B = target {summary['target']})" if summary["reached"] else ""
    )
    lines = [
        f"field             {len(summary['levels'])} nodes in {summary['node_programs']} node "
        f"programs, levels_match_bfs {str(summary['levels_match_bfs']).lower()}",
        f"start -> end      ({x:.1f}, {y:.1f}) -> ({u:.1f}, {v:.1f})",
        f"outcome           {outcome}",
        f"phases, steps     {summary['phases']}, {summary['steps']}",
        f"distance d        {summary['distance']:.1f}",
        f"shortest d*       {summary['shortest']:.1f}   R = d/d* = {r_text}",
        f"Lemma 1           {minima - violations}/{minima} stops within r_c of the actuating "
        f"members ({violations} violations)",
        f"  at the field    {field_checked - summary['lemma1_field_violations']}/{field_checked} "
        f"continuous minima within r_c ({summary['phases_not_fully_on']} phases not exactly on)",
        f"node faults       {_faults_line(summary)}",
        f"transmit queues   {summary['tx_full_retries']} retries when full, "
        f"{summary['tx_dropped']} frames given up",
        "exit statuses     "
        + ", ".join(f"{name} {status}" for name, status in summary["exit_statuses"].items()),
    ]
    if "watch" in summary:
        lines.append(f"watched at        {_watch_line(summary['watch'], len(summary['levels']))}")
    if "differences_from_in_process" in summary:
        lines.append(f"in one process    {_check_line(summary)}")
    return "\n".join(lines)


def _faults_line(summary: dict) -> str:
    """The node faults applied, by kind, and how many never applied (stderr says which)."""
    kinds = Counter(entry["kind"] for entry in summary["faults_applied"])
    applied = f"{sum(kinds.values())} applied" + (
        f" ({', '.join(f'{kind} {n}' for kind, n in sorted(kinds.items()))})" if kinds else ""
    )
    pending = len(summary["never_applied"])
    return applied + (f", {pending} never applied" if pending else "")


def _watch_line(watch: dict, nodes: int) -> str:
    return (
        f"{watch['url']}: {watch['frames']} frames, levels of {watch['nodes_with_a_level']}/"
        f"{nodes} nodes, {watch['phases']} phases, {watch['steps']} steps, "
        f"{watch['pictures']} pictures"
    )


def _check_line(summary: dict) -> str:
    differences = summary["differences_from_in_process"]
    if not differences:
        return "the same levels, triplets, path, outcome and node faults"
    expected = summary["expected_differences"]
    parts = [f"{aspect}{' (expected)' if aspect in expected else ''}" for aspect in differences]
    return f"{', '.join(parts)} differ (stderr says how)"
