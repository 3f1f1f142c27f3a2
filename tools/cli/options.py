"""Options shared by the subcommands: deployment, runtime and bus."""

from __future__ import annotations

import argparse
from pathlib import Path

from wsan_nav.bus.factory import BusConfig, resolve_bus_config
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.bus.trace import check_trace_path
from wsan_nav.tools.faults import NodeFault, parse_fault
from wsan_nav.tools.network import RUNTIMES
from wsan_nav.tools.security import parse_attack
from wsan_nav.ugv.plant.deployment import (
    DEFAULT_AREA,
    DEFAULT_NODES,
    Deployment,
    DeploymentError,
    lattice_deployment,
    load_deployment,
    random_deployment,
)


def _area(text: str) -> tuple[float, float]:
    try:
        width, height = (float(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    return width, height


def add_deployment_options(parser: argparse.ArgumentParser) -> None:
    """--nodes, --area, --rc/--density, --deployment, --targets, --seed, --resample."""
    group = parser.add_argument_group("deployment")
    group.add_argument("--nodes", type=int, default=DEFAULT_NODES, help="number of nodes (400)")
    group.add_argument(
        "--area", type=_area, default=DEFAULT_AREA, metavar="WxH", help="field size (800x600)"
    )
    radius = group.add_mutually_exclusive_group()
    radius.add_argument("--rc", type=float, help="communication radius r_c")
    radius.add_argument(
        "--density", type=float, help="network density n*pi*r_c^2/area (10 if no --rc)"
    )
    group.add_argument(
        "--deployment",
        default="random",
        metavar="random|lattice|FILE",
        help="uniform random, the triangle lattice of Fig. 3, or a JSON file",
    )
    group.add_argument("--targets", type=int, default=1, help="number of target nodes (1)")
    group.add_argument("--seed", type=int, default=1, help="seed of deployment and asynchrony")
    group.add_argument(
        "--resample",
        action="store_true",
        help="redraw a random deployment until every node can reach a target",
    )


def add_runtime_options(parser: argparse.ArgumentParser) -> None:
    """--runtime, --interface, --channel."""
    group = parser.add_argument_group("runtime and bus")
    group.add_argument("--runtime", choices=RUNTIMES, default="sched", help="sched or threads")
    group.add_argument(
        "--interface", help="python-can interface (default: python-can config, else virtual)"
    )
    group.add_argument("--channel", help="python-can channel (default: a private virtual one)")
    group.add_argument(
        "--trace",
        type=Path,
        metavar="FILE",
        help="record every frame (.log candump, .asc, .blf, .csv, .trc)",
    )


def _pair(text: str) -> tuple[float, float]:
    try:
        enter, leave = (float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected ENTER,EXIT probabilities, got {text!r}"
        ) from None
    return enter, leave


def add_fault_options(parser: argparse.ArgumentParser) -> None:
    """--loss, --burst, --jitter, --duplicate, --reorder, --fail, --hardened."""
    group = parser.add_argument_group("faults and hardening (cooperative scheduler)")
    group.add_argument("--loss", type=float, default=0.0, help="loss probability per delivery")
    group.add_argument(
        "--burst",
        type=_pair,
        metavar="ENTER,EXIT",
        help="bursty loss: Gilbert-Elliott P(good->bad),P(bad->good)",
    )
    group.add_argument("--jitter", type=int, default=0, metavar="MS", help="extra delay 0..MS")
    group.add_argument("--duplicate", type=float, default=0.0, help="duplicate probability")
    group.add_argument("--reorder", type=float, default=0.0, help="reorder probability")
    group.add_argument(
        "--fail",
        action="append",
        default=[],
        metavar="KIND:NODE@WHEN",
        help="node fault, e.g. crash:17@500ms, remove:B@step40, "
        "crash:random5%%@step30, reboot:12@900ms (repeatable)",
    )
    group.add_argument(
        "--hardened",
        action="store_true",
        help="soft-state levels, rate limits (default: the paper's protocol)",
    )
    group.add_argument(
        "--attack",
        action="append",
        default=[],
        metavar="SPEC",
        help="sinkhole@X,Y (a fake target) or replay:NODE (repeatable)",
    )
    group.add_argument(
        "--auth", action="store_true", help="authenticated levels (SecOC-style MAC, freshness)"
    )


def fault_kwargs(args: argparse.Namespace) -> dict:
    """The keyword arguments of ``run_levels``/``run_navigation`` that the fault,
    hardening and attack options describe."""
    channel, node_faults = faults_from_args(args)
    return {
        "faults": channel,
        "node_faults": node_faults,
        "hardened": args.hardened,
        "attacks": [parse_attack(text) for text in args.attack],
        "auth": args.auth,
    }


def faults_from_args(args: argparse.Namespace) -> tuple[ChannelFaults, list[NodeFault]]:
    """The channel faults and node faults the options describe."""
    enter, leave = args.burst if args.burst else (0.0, 0.5)
    channel = ChannelFaults(
        loss=args.loss,
        burst_enter=enter,
        burst_exit=leave,
        jitter_ms=args.jitter,
        duplicate=args.duplicate,
        reorder=args.reorder,
    )
    return channel, [parse_fault(text) for text in args.fail]


def deployment_from_args(args: argparse.Namespace) -> Deployment:
    """Build the deployment the options describe."""
    width, height = args.area
    if args.deployment == "random":
        return random_deployment(
            args.nodes, width, height, args.rc, args.density, args.targets, args.seed, args.resample
        )
    if args.deployment == "lattice":
        if args.density is not None:
            raise DeploymentError("the lattice takes --rc (its edge length), not --density")
        return lattice_deployment(args.nodes, width, height, args.rc, args.targets, args.seed)
    if not Path(args.deployment).exists():
        raise DeploymentError(f"--deployment: {args.deployment}: no such file")
    return load_deployment(args.deployment)


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    """The bus configuration the options (and python-can's config) describe."""
    if args.trace is not None:
        check_trace_path(args.trace)
    return resolve_bus_config(args.interface, args.channel)
