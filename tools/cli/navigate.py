"""``wsan navigate``: Algorithm 1, then Algorithm 2 takes the UGV to a target."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from wsan_nav.bus.wire import bitrate_text
from wsan_nav.tools.cli import SUBCOMMANDS
from wsan_nav.tools.cli.options import (
    WATCH_FPS,
    add_deployment_options,
    add_fault_options,
    add_runtime_options,
    add_watch_option,
    bus_config_from_args,
    check_faults_fit,
    check_run_outputs,
    deployment_file,
    deployment_from_args,
    mode_from_args,
    naming,
    options_given,
    pictures_per_second,
    positive,
    refuse_ignored,
    seed_from_args,
    serving_address,
)
from wsan_nav.tools.files import write_json
from wsan_nav.tools.params import NavigationParams
from wsan_nav.tools.progress import add_quiet_option, progress_for
from wsan_nav.tools.provenance import result_json
from wsan_nav.ugv.adc import TRANSFERS, AdcSpec
from wsan_nav.ugv.controller.stepping import STEPPINGS

if TYPE_CHECKING:
    from wsan_nav.bus.factory import BusConfig
    from wsan_nav.tools.mission import Mission
    from wsan_nav.tools.navigate import NavigationResult
    from wsan_nav.tools.progress import Progress
    from wsan_nav.ugv.plant.deployment import Deployment

#: The option of each ``NavigationParams`` field, and of each ``AdcSpec`` field.
PARAM_OPTIONS = {
    "listeners": "--listeners",
    "rho": "--rho",
    "step": "--step",
    "m": "--m",
    "a": "--a",
    "ra": "--ra",
    "start": "--start",
    "other_starts": "--start",
    "adc_period_ms": "--adc-period",
    "ugvs": "--ugvs",
    "beacon": "--beacon",
    "stepping": "--stepping",
    "tolerance": "--tolerance",
}
ADC_OPTIONS = {
    "bits": "--adc-bits",
    "transfer": "--adc-transfer",
    "full_scale": "--adc-full-scale",
    "dynamic_range_db": "--adc-range-db",
    "noise_lsb": "--adc-noise",
}
UGV_OPTIONS = {**PARAM_OPTIONS, **ADC_OPTIONS}
#: the live view's options, which mean something with --watch only
_WATCHING = {"watch_speed": "--watch-speed", "watch_fps": "--watch-fps"}
WATCH_SPEED = 1.0  # emulated seconds per second: the mission's own pace


def _point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y, got {text!r}") from None
    return x, y


def _beacon(text: str) -> str:
    """A beacon mode of the DBC's ``Beacon`` table (read when a value is given)."""
    from wsan_nav.ugv.controller.controller import BEACONS

    if text not in BEACONS:
        choices = ", ".join(map(repr, BEACONS))
        raise argparse.ArgumentTypeError(f"invalid choice: {text!r} (choose from {choices})")
    return text


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("navigate", help=SUBCOMMANDS["navigate"])
    add_deployment_options(parser)
    add_runtime_options(parser)
    add_fault_options(parser)
    add_ugv_options(parser)
    parser.add_argument(
        "--ugv-channel", help="channel of the UGV's internal bus (default: CHANNEL-ugv)"
    )
    out = parser.add_argument_group("output")
    out.add_argument("--plot", type=Path, metavar="FILE.png", help="draw the path like Fig. 3")
    out.add_argument("--scenario-out", type=Path, metavar="FILE", help="write the scenario as JSON")
    out.add_argument("--json", action="store_true", help="print one JSON object")
    add_quiet_option(out)
    live = parser.add_argument_group("live view (a web page: see wsan watch)")
    add_watch_option(
        live,
        "serve the run's live view while it runs, the emulation held back to --watch-speed; "
        "the run itself is the same",
    )
    live.add_argument(
        "--watch-speed",
        type=positive,
        help=f"emulated seconds per second while watched ({WATCH_SPEED:g}: the mission's own pace)",
    )
    live.add_argument(
        "--watch-fps",
        type=pictures_per_second,
        help=f"at most this many pictures a second, up to 30 ({WATCH_FPS:g})",
    )
    parser.set_defaults(func=run)


def add_ugv_options(parser: argparse.ArgumentParser) -> None:
    """The UGV, its listeners and ADC, and the actuators' physics. Their defaults
    are ``NavigationParams``'s and ``AdcSpec``'s (None here: "not given")."""
    p, adc_spec = NavigationParams, AdcSpec
    ugv = parser.add_argument_group("UGV and actuators")
    ugv.add_argument(
        "--listeners", type=int, help=f"listeners on the circle, 3..64 ({p.listeners})"
    )
    ugv.add_argument("--rho", type=float, help=f"listener circle radius ({p.rho:g})")
    ugv.add_argument("--step", type=float, help="step length (default: rho)")
    ugv.add_argument("--m", type=float, help=f"path-loss exponent, >= 1 ({p.m:g})")
    ugv.add_argument("--a", type=float, help=f"actuation amplitude ({p.a:g})")
    ugv.add_argument("--ra", type=float, help="actuation range, >= 2 r_c (default: 2 r_c)")
    ugv.add_argument(
        "--ugvs",
        type=int,
        help="UGVs navigating at once, up to one per UGV of the DBC, each with its own id "
        "and frequencies there (UGV F1-F3, UGV2 F4-F6) (1)",
    )
    ugv.add_argument(
        "--start",
        type=_point,
        action="append",
        metavar="X,Y",
        help="UGV start, once per UGV in order (default: near the edge, apart)",
    )
    ugv.add_argument(
        "--beacon",
        type=_beacon,
        help="who actuates: triplet A, B, C (the paper, the default); single: B alone; "
        "hop: B's next hop alone (the prior work's node-to-node guidance)",
    )
    ugv.add_argument(
        "--stepping",
        choices=STEPPINGS,
        help="fixed: the paper's step toward the lowest listener (the default); adaptive: "
        "Newton's step to the minimum fitted from the ring, long where the field is far from it",
    )
    ugv.add_argument(
        "--tolerance",
        type=float,
        help="adaptive stepping: a minimum once the step to it is shorter (default: rho/100)",
    )
    adc = parser.add_argument_group("listener ADC")
    adc.add_argument(
        "--adc-bits",
        type=int,
        help=f"resolution, 4 bits up to the width of the DBC's ADC_SAMPLE codes ({adc_spec.bits})",
    )
    adc.add_argument(
        "--adc-transfer", choices=TRANSFERS, help=f"log (RSSI) or linear ({adc_spec.transfer})"
    )
    adc.add_argument(
        "--adc-full-scale",
        type=float,
        help=f"field value of the top code ({adc_spec.full_scale:g})",
    )
    adc.add_argument(
        "--adc-range-db",
        type=float,
        help=f"log: dB below full scale ({adc_spec.dynamic_range_db:g})",
    )
    adc.add_argument("--adc-noise", type=float, help="noise std dev in LSB (0)")
    adc.add_argument(
        "--adc-period", type=int, help=f"sample period in ms, 1..60000 ({p.adc_period_ms})"
    )


def _dest(option: str) -> str:
    return option[2:].replace("-", "_")


def _values_given(args: argparse.Namespace, options: dict[str, str]) -> dict:
    """Field -> value of the ``options`` (field -> option) given on the command line."""
    values = {field: getattr(args, _dest(option)) for field, option in options.items()}
    return {field: value for field, value in values.items() if value is not None}


def ugv_options_given(args: argparse.Namespace) -> list[str]:
    """The UGV options given on the command line."""
    return options_given(args, {_dest(option): option for option in UGV_OPTIONS.values()})


def params_from_args(
    args: argparse.Namespace, deployment: Deployment, ugv_channel: str | None = None
) -> NavigationParams:
    """The UGV parameters the options describe, checked as a mission file's are
    (``NavigationParams`` and ``check_against`` the field); errors name the option."""
    if args.adc_transfer == "linear":
        refuse_ignored(
            options_given(args, {"adc_range_db": "--adc-range-db"}),
            "with --adc-transfer linear: a dynamic range in dB is the log transfer's",
        )
    with naming(ADC_OPTIONS):
        adc = AdcSpec(**_values_given(args, ADC_OPTIONS))
    kwargs = _values_given(args, PARAM_OPTIONS)
    kwargs.pop("other_starts", None)
    if "start" in kwargs:  # --start once per UGV: the first UGV's, then the others'
        first, *others = kwargs["start"]
        kwargs.update(start=first, other_starts=tuple(others))
    with naming(PARAM_OPTIONS):
        params = NavigationParams(adc=adc, ugv_channel=ugv_channel, **kwargs)
        params.check_against(deployment)
    return params


def run(args: argparse.Namespace) -> int:
    from wsan_nav.tools.mission import run_mission
    from wsan_nav.tools.scenario import navigation_scenario

    if args.watch is None:
        refuse_ignored(options_given(args, _WATCHING), "without --watch")
    watch = None if args.watch is None else serving_address(args.watch, "--watch")
    check_run_outputs(
        {"--trace": args.trace, "--scenario-out": args.scenario_out, "--plot": args.plot},
        {"--deployment": deployment_file(args)},
    )
    mission, bus_config = mission_from_args(args)
    deployment = mission.deployment
    with progress_for(args) as progress:
        if watch is None:
            result = run_mission(mission, bus_config, args.runtime, args.trace, progress=progress)
        else:
            result = _watched(mission, bus_config, args, watch, progress)
    if args.scenario_out:
        write_json(args.scenario_out, navigation_scenario(deployment, result))
    if args.plot:
        from wsan_nav.tools.plot import plot_navigation

        plot_navigation(deployment, result, args.plot)
    print(result_json(result.summary()) if args.json else format_summary(result))
    if result.never_applied:
        print_never_applied(
            "navigate",
            result.never_applied,
            result.faults.get("refused", []),
            f"step {result.steps}, {result.end_ms} ms",
        )
    return 0 if result.reached and not result.never_applied else 1


def print_never_applied(command: str, pending: list[str], refused: list[dict], end: str) -> None:
    """Name on stderr the planned faults that never applied, each with why."""
    from wsan_nav.tools.faults import never_applied_reasons

    reasons = never_applied_reasons(pending, refused, end)
    print(f"wsan {command}: planned faults never applied: {'; '.join(reasons)}", file=sys.stderr)


def _watched(
    mission: Mission,
    bus_config: BusConfig,
    args: argparse.Namespace,
    watch: tuple[str, int],
    progress: Progress,
):
    """Run ``mission`` with its live view served at ``watch`` (``--watch``) while it runs."""
    from wsan_nav.tools.mission import run_mission
    from wsan_nav.tools.view.fields import field_of
    from wsan_nav.tools.view.live import LiveView, serve

    if mission.params.ugvs > 1:
        raise ValueError("--watch shows one UGV: watch with --ugvs 1")
    fps, pace = args.watch_fps or WATCH_FPS, args.watch_speed or WATCH_SPEED
    view = LiveView(field_of(mission), fps=fps, pace=pace)
    server = serve(view, *watch)
    host, port = server.server_address[:2]
    print(f"wsan navigate: watch at http://{host}:{port}/", file=sys.stderr, flush=True)
    try:
        return run_mission(
            mission, bus_config, args.runtime, args.trace, view=view, progress=progress
        )
    finally:
        server.shutdown()


def mission_from_args(args: argparse.Namespace) -> tuple[Mission, BusConfig]:
    """The mission ``wsan navigate`` runs and the bus it runs on, every value checked."""
    from wsan_nav.tools.mission import Mission

    deployment = deployment_from_args(args)
    params = params_from_args(args, deployment, args.ugv_channel)
    if args.trace is not None and params.ugvs > 1:
        raise ValueError("--trace records one UGV's internal channel: trace with --ugvs 1")
    check_faults_fit(args, deployment, navigation=True)
    bus_config = bus_config_from_args(args)
    if args.ugv_channel is not None and args.ugv_channel == bus_config.channel:
        raise ValueError(f"--ugv-channel {args.ugv_channel} is the network's channel too")
    mission = Mission(
        deployment, seed_from_args(args), params, bitrates=args.bitrate, **mode_from_args(args)
    )
    return mission, bus_config


def _outcome_detail(result: NavigationResult) -> str:
    if result.reached:
        return f" (B = target {result.target})"
    if result.outcome == "hijacked":
        return f" (B = node {result.target}, an attacker, not a target)"
    return ""


def format_summary(result: NavigationResult) -> str:
    """The one-screen summary."""
    levels = result.levels
    by_type = ", ".join(f"{name} {count}" for name, count in result.frames_by_type.items())
    alg2 = result.alg2_messages_per_node
    r_text = "n/a" if result.R is None else f"{result.R:.4f}"
    lines = [
        f"field             {levels.nodes} nodes, {levels.edges} edges, r_c {levels.rc:.2f}, "
        f"density {levels.density:.2f}, target(s) {', '.join(map(str, levels.targets))}",
        f"levels            max {levels.max_level}, {levels.broadcasts} broadcasts "
        f"({levels.messages_per_node['mean']:.2f}/node), "
        f"levels_match_bfs {str(levels.levels_match_bfs).lower()}",
        f"UGV               {result.params['listeners']} listeners, rho {result.params['rho']}, "
        f"step {result.params['step']}, m {result.params['m']}, "
        f"ADC {result.params['adc']['bits']}-bit {result.params['adc']['transfer']}",
        f"start -> end      ({result.start[0]:.1f}, {result.start[1]:.1f}) -> "
        f"({result.end[0]:.1f}, {result.end[1]:.1f})",
        f"outcome           {result.outcome}" + _outcome_detail(result),
        f"phases, steps     {result.phases}, {result.steps}",
        f"distance d        {result.distance:.1f}",
        f"shortest d*       {result.shortest:.1f}   R = d/d* = {r_text}",
        f"straight line     {result.straight:.1f}",
        f"Lemma 1           {result.lemma1_checked - result.lemma1_violations}/"
        f"{result.lemma1_checked} stops within r_c of the actuating members "
        f"({result.lemma1_violations} violations)",
        f"  at the field    {result.lemma1_field_checked - result.lemma1_field_violations}/"
        f"{result.lemma1_field_checked} continuous minima within r_c "
        f"({result.phases_not_fully_on} phases not exactly on)",
        f"actuators         {result.frequency_conflicts} frequency conflicts, "
        f"{result.actuators_on_at_end} on at the end",
        f"frames            {result.frames}: {by_type}",
        f"Alg. 2 msgs/node  mean {alg2['mean']:.3f}, max {alg2['max']:.0f}",
        f"ADC readings      {result.zero_readings} zero, {result.saturated_readings} saturated",
        f"wall time         {result.wall_s:.3f} s (levels {levels.wall_s:.3f} s)",
    ]
    if len(result.ugvs) > 1:  # one line per UGV for the path lines (the first UGV's)
        violations = sum(row["lemma1_violations"] for row in result.ugvs)
        checked = sum(row["lemma1_checked"] for row in result.ugvs)
        lines[3:10] = [
            f"outcome           {result.outcome} "
            f"({sum(row['reached'] for row in result.ugvs)} of {len(result.ugvs)} UGVs reached)",
            *(_ugv_line(row) for row in result.ugvs),
            f"Lemma 1           {checked - violations}/{checked} local minima of all UGVs "
            f"within r_c of A, B, C ({violations} violations)",
        ]
    lines.extend(bus_line(channel, report) for channel, report in result.bus.items())
    return "\n".join(lines)


def bus_line(channel: str, report: dict) -> str:
    """A bit-timed channel: its load and the frame type that waited longest for it."""
    waits = report["queueing"]
    worst = max(waits, key=lambda name: waits[name]["worst_ms"], default=None)
    waited = f", worst wait {worst} {waits[worst]['worst_ms']:.1f} ms" if worst else ""
    return (
        f"bus {channel:<13} {bitrate_text(report['bitrate'])} bit/s: load "
        f"{report['load']:.1%} (peak 10 ms {report['peak_load_10ms']:.1%}){waited}"
    )


def _ugv_line(row: dict) -> str:
    r_text = "n/a" if row["R"] is None else f"{row['R']:.4f}"
    (x, y), (u, v) = row["start"], row["end"]
    return (
        f"UGV {row['ugv_id']:<14}{row['outcome']}, B {row['target']}, {row['phases']} phases, "
        f"{row['steps']} steps, R {r_text}, ({x:.1f}, {y:.1f}) -> ({u:.1f}, {v:.1f})"
    )
