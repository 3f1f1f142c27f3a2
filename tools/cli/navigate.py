"""``wsan navigate``: Algorithm 1, then Algorithm 2 takes the UGV to a target."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from wsan_nav.tools.cli.options import (
    add_deployment_options,
    add_fault_options,
    add_runtime_options,
    bus_config_from_args,
    deployment_from_args,
    fault_kwargs,
)
from wsan_nav.tools.navigate import NavigationParams, NavigationResult, run_navigation
from wsan_nav.tools.scenario import navigation_scenario
from wsan_nav.ugv.adc import TRANSFERS, AdcSpec


def _point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y, got {text!r}") from None
    return x, y


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("navigate", help="Algorithm 2: drive the UGV to a target")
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
    parser.set_defaults(func=run)


def add_ugv_options(parser: argparse.ArgumentParser) -> None:
    """The UGV, its listeners and ADC, and the actuators' physics."""
    ugv = parser.add_argument_group("UGV and actuators")
    ugv.add_argument("--listeners", type=int, default=8, help="listeners on the circle, 3..64 (8)")
    ugv.add_argument("--rho", type=float, default=5.0, help="listener circle radius (5)")
    ugv.add_argument("--step", type=float, help="step length (default: rho)")
    ugv.add_argument("--m", type=float, default=2.0, help="path-loss exponent, >= 1 (2)")
    ugv.add_argument("--a", type=float, default=1.0, help="actuation amplitude (1)")
    ugv.add_argument("--ra", type=float, help="actuation range (default: 2 r_c)")
    ugv.add_argument(
        "--start", type=_point, metavar="X,Y", help="UGV start (default: near the edge)"
    )
    ugv.add_argument(
        "--beacon",
        choices=("triplet", "single"),
        default="triplet",
        help="triplet A, B, C (the paper) or single B (the prior work's baseline)",
    )
    adc = parser.add_argument_group("listener ADC")
    adc.add_argument("--adc-bits", type=int, default=12, help="resolution, 4..16 bits (12)")
    adc.add_argument(
        "--adc-transfer", choices=TRANSFERS, default="log", help="log (RSSI) or linear"
    )
    adc.add_argument(
        "--adc-full-scale", type=float, default=1.0, help="field value of the top code"
    )
    adc.add_argument("--adc-range-db", type=float, default=60.0, help="log: dB below full scale")
    adc.add_argument("--adc-noise", type=float, default=0.0, help="noise std dev in LSB (0)")
    adc.add_argument("--adc-period", type=int, default=10, help="sample period in ms (10)")


def params_from_args(args: argparse.Namespace) -> NavigationParams:
    """The UGV parameters the options describe (validated by the plant and the ADC)."""
    if args.adc_period < 1:
        raise ValueError(f"--adc-period must be at least 1 ms, got {args.adc_period}")
    for name in ("rho", "step", "a", "ra"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise ValueError(f"--{name} must be positive, got {value}")
    if not 3 <= args.listeners <= 64:
        raise ValueError(f"--listeners must be 3..64, got {args.listeners}")
    if not args.m >= 1:
        raise ValueError(f"--m must be >= 1, got {args.m}")
    spec = AdcSpec(
        bits=args.adc_bits,
        transfer=args.adc_transfer,
        full_scale=args.adc_full_scale,
        dynamic_range_db=args.adc_range_db,
        noise_lsb=args.adc_noise,
    )
    return NavigationParams(
        listeners=args.listeners,
        rho=args.rho,
        step=args.step,
        m=args.m,
        a=args.a,
        ra=args.ra,
        adc=spec,
        adc_period_ms=args.adc_period,
        start=args.start,
        ugv_channel=getattr(args, "ugv_channel", None),
        single_beacon=args.beacon == "single",
    )


def run(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    deployment = deployment_from_args(args)
    if params.ra is not None and params.ra < 2 * deployment.rc:
        raise ValueError(
            f"--ra must be at least 2 r_c = {2 * deployment.rc:.2f} (the paper's r_a >= 2 r_c)"
        )
    bus_config = bus_config_from_args(args)
    result = run_navigation(
        deployment,
        bus_config,
        args.runtime,
        args.seed,
        params,
        args.trace,
        **fault_kwargs(args),
    )
    if args.scenario_out:
        args.scenario_out.write_text(json.dumps(navigation_scenario(deployment, result), indent=1))
    if args.plot:
        from wsan_nav.tools.plot import plot_navigation

        plot_navigation(deployment, result, args.plot)
    print(json.dumps(result.summary()) if args.json else format_summary(result))
    return 0 if result.reached else 1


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
        f"{result.lemma1_checked} local minima within r_c of A, B, C "
        f"({result.lemma1_violations} violations)",
        f"frames            {result.frames}: {by_type}",
        f"Alg. 2 msgs/node  mean {alg2['mean']:.3f}, max {alg2['max']:.0f}",
        f"ADC readings      {result.zero_readings} zero, {result.saturated_readings} saturated",
        f"wall time         {result.wall_s:.3f} s (levels {levels.wall_s:.3f} s)",
    ]
    return "\n".join(lines)
