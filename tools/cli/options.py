"""Options shared by the subcommands: deployment, runtime, bus, faults and outputs.

Every option is checked before anything starts: its value by the library's own
checks (a ``ParamError`` is renamed to the option that set it), combinations that
would silently ignore an option are refused, and every output is checked (and
never two on one path) before the run spends its time. Adding the options imports
only light modules; what builds a field, a bus or a fault plan is imported when the
options are used.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import socketserver
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from wsan_nav.bus.delays import DEFAULT_DELAYS, delays_text, parse_delays
from wsan_nav.bus.faults import ChannelFaults
from wsan_nav.bus.wire import UNTIMED, Bitrates
from wsan_nav.tools.cli import Once
from wsan_nav.tools.files import check_outputs, check_regular_file
from wsan_nav.tools.security import SPECS, check_attacks, parse_attack
from wsan_nav.tools.timing import RUNTIMES
from wsan_nav.ugv.adc import ParamError
from wsan_nav.ugv.plant.limits import DEFAULT_AREA, DEFAULT_NODES, check_seed

if TYPE_CHECKING:
    from wsan_nav.bus.factory import BusConfig
    from wsan_nav.tools.faults import NodeFault
    from wsan_nav.ugv.plant.deployment import Deployment

DEFAULT_SEED = 1
MAX_JITTER_MS = 60_000  # a delay beyond a minute is a lost frame, not jitter

#: The option that sets each deployment parameter (``ParamError.name``).
DEPLOYMENT_OPTIONS = {
    "nodes": "--nodes",
    "width": "--area width",
    "height": "--area height",
    "rc": "--rc",
    "density": "--density",
    "targets": "--targets",
    "seed": "--seed",
}


@contextlib.contextmanager
def naming(options: Mapping[str, str]) -> Iterator[None]:
    """Turn a ``ParamError`` into a one-line error naming the option that set the
    parameter (``rho`` -> ``--rho must be ...``)."""
    try:
        yield
    except ParamError as error:
        if error.name not in options:
            raise
        raise ValueError(f"{options[error.name]} {error.problem}") from None


def _argument_type(parse):
    """An argparse type from a parser that raises ValueError (its message kept)."""

    def convert(text: str):
        try:
            return parse(text)
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None

    convert.__name__ = parse.__name__
    return convert


def _area(text: str) -> tuple[float, float]:
    try:
        width, height = (float(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    return width, height


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text!r}")
    return value


def _fault(text: str) -> NodeFault:
    """A node fault, ``KIND:NODE@WHEN`` (as ``tools.faults`` reads it)."""
    from wsan_nav.tools.faults import parse_fault

    return parse_fault(text)


def _bitrates(text: str) -> Bitrates:
    try:
        return Bitrates.parse(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _pair(text: str) -> tuple[float, float]:
    try:
        enter, leave = (_probability(part) for part in text.split(","))
    except (ValueError, argparse.ArgumentTypeError):
        raise argparse.ArgumentTypeError(
            f"expected ENTER,EXIT probabilities in [0, 1], got {text!r}"
        ) from None
    return enter, leave


def _jitter(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_JITTER_MS:
        raise argparse.ArgumentTypeError(f"expected 0..{MAX_JITTER_MS} ms, got {text!r}")
    return value


def add_deployment_options(parser: argparse.ArgumentParser) -> None:
    """--nodes, --area, --rc/--density, --deployment, --targets, --seed, --resample.

    Their defaults are None, so that an option given where it has no effect (a
    deployment file, a lattice fixed by --rc, a mission file) can be refused."""
    group = parser.add_argument_group("deployment")
    group.add_argument("--nodes", type=int, help=f"number of nodes ({DEFAULT_NODES})")
    group.add_argument(
        "--area", type=_area, metavar="WxH", help="field size ({:g}x{:g})".format(*DEFAULT_AREA)
    )
    radius = group.add_mutually_exclusive_group()
    radius.add_argument("--rc", type=float, help="communication radius r_c")
    radius.add_argument(
        "--density", type=float, help="network density n*pi*r_c^2/area (10 if no --rc)"
    )
    group.add_argument(
        "--deployment",
        default="random",
        metavar="|".join([*DEPLOYMENTS, "FILE"]),
        help=", ".join(help for _, help in DEPLOYMENTS.values()) + ", or a JSON file",
    )
    group.add_argument("--targets", type=int, help="number of target nodes (1)")
    group.add_argument(
        "--seed", type=int, help=f"seed of deployment and asynchrony, 0..2^32-1 ({DEFAULT_SEED})"
    )
    group.add_argument(
        "--resample",
        action="store_true",
        default=None,
        help="redraw a random deployment until every node can reach a target",
    )


def add_runtime_options(parser: argparse.ArgumentParser) -> None:
    """--runtime, --delays, --interface, --channel, --bitrate, --trace."""
    group = parser.add_argument_group("runtime and bus")
    group.add_argument("--runtime", choices=RUNTIMES, default="sched", help="sched or threads")
    group.add_argument(
        "--delays",
        type=_argument_type(parse_delays),
        metavar="MIN-MAX",
        help="sched's delivery delays: each frame reaches each receiver MIN..MAX ms after it "
        f"was sent, drawn from the seed ({delays_text(DEFAULT_DELAYS)}; 1-1: all equal, so "
        "Algorithm 1 floods as synchronous BFS); threads deliver on the wall clock",
    )
    group.add_argument(
        "--interface", help="python-can interface (default: python-can config, else radio)"
    )
    group.add_argument("--channel", help="python-can channel (default: one private to the run)")
    group.add_argument(
        "--bitrate",
        type=_bitrates,
        action=Once,
        default=UNTIMED,
        metavar="RATE",
        help="bit-time the channels: 500k for both, or net=500k,ugv=125k (default: frames "
        "take no time on the bus)",
    )
    group.add_argument(
        "--trace",
        type=Path,
        metavar="FILE",
        help="record every frame (.log candump, .asc, .blf, .csv, .trc)",
    )


def add_fault_options(parser: argparse.ArgumentParser) -> None:
    """--loss, --burst, --jitter, --duplicate, --reorder, --fail, --hardened, --attack."""
    group = parser.add_argument_group("protocol mode, faults and attacks")
    group.add_argument("--loss", type=_probability, help="loss probability per delivery (0)")
    group.add_argument(
        "--burst",
        type=_pair,
        metavar="ENTER,EXIT",
        help="bursty loss: Gilbert-Elliott P(good->bad),P(bad->good)",
    )
    group.add_argument("--jitter", type=_jitter, metavar="MS", help="extra delay 0..MS (0)")
    group.add_argument("--duplicate", type=_probability, help="duplicate probability (0)")
    group.add_argument("--reorder", type=_probability, help="reorder probability (0)")
    group.add_argument(
        "--fail",
        action="append",
        type=_argument_type(_fault),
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
        type=_argument_type(parse_attack),
        default=[],
        metavar="SPEC",
        help=f"one of {SPECS} (repeatable)",
    )
    group.add_argument(
        "--auth", action="store_true", help="authenticate every radio frame (SecOC: MAC, freshness)"
    )


def mode_from_args(args: argparse.Namespace) -> dict:
    """The fields of a ``Mission`` (beyond field, seed and UGV) that the fault,
    hardening, authentication and attack options describe, and --delays where the
    command has the runtime options (a rehearsal's programs have not: real time)."""
    channel, node_faults = faults_from_args(args)
    mode = {
        "hardened": args.hardened,
        "auth": args.auth,
        "channel": channel,
        "faults": tuple(node_faults),
        "attacks": tuple(args.attack),
    }
    if "delays" in args:
        mode["delays"] = args.delays or DEFAULT_DELAYS
    return mode


#: option destination -> the ``Mission`` field it sets, and the ``ChannelFaults``
#: fields of a channel option (a channel option given is compared field by field)
MODE_OPTIONS = {
    "loss": ("channel", ("loss",)),
    "burst": ("channel", ("burst_enter", "burst_exit")),
    "jitter": ("channel", ("jitter_ms",)),
    "duplicate": ("channel", ("duplicate",)),
    "reorder": ("channel", ("reorder",)),
    "fail": ("faults", ()),
    "hardened": ("hardened", ()),
    "auth": ("auth", ()),
    "attack": ("attacks", ()),
}


def mode_options_given(args: argparse.Namespace) -> list[str]:
    """The fault, hardening, authentication and attack options given (at any value:
    their defaults are None, False or [], which no given option has)."""
    given = [dest for dest in MODE_OPTIONS if _given(getattr(args, dest))]
    return [f"--{dest}" for dest in given]


def _given(value: object) -> bool:
    return value is not None and value is not False and value != []


def faults_from_args(args: argparse.Namespace) -> tuple[ChannelFaults, list[NodeFault]]:
    """The channel faults and node faults the options describe."""
    enter, leave = args.burst if args.burst else (0.0, 0.5)
    try:
        channel = ChannelFaults(
            loss=args.loss or 0.0,
            burst_enter=enter,
            burst_exit=leave,
            jitter_ms=args.jitter or 0,
            duplicate=args.duplicate or 0.0,
            reorder=args.reorder or 0.0,
        )
    except ValueError as error:  # the options' types checked every value but this pair
        raise ValueError(f"--burst: {error}") from None
    return channel, list(args.fail)


def check_faults_fit(args: argparse.Namespace, deployment: Deployment, navigation: bool) -> None:
    """Refuse faults that could never apply: --fail and --attack on nodes not in this
    field, and (without ``navigation``) faults on the triplet or at a UGV step."""
    from wsan_nav.tools.faults import check_faults

    faults_from_args(args)  # the channel faults' own checks
    with _prefixed("--fail"):
        check_faults(args.fail, deployment.n, navigation)
    with _prefixed("--attack"):
        check_attacks(list(args.attack), deployment.n)


@contextlib.contextmanager
def _prefixed(option: str) -> Iterator[None]:
    try:
        yield
    except ValueError as error:
        raise ValueError(f"{option} {error}") from None


def options_given(args: argparse.Namespace, options: Mapping[str, str]) -> list[str]:
    """Of ``options`` (destination -> option), those given: their default is None."""
    return [option for dest, option in options.items() if getattr(args, dest, None) is not None]


_SHAPE_OPTIONS = {
    "nodes": "--nodes",
    "area": "--area",
    "rc": "--rc",
    "density": "--density",
    "targets": "--targets",
    "resample": "--resample",
}


def deployment_options_given(args: argparse.Namespace) -> list[str]:
    """The deployment options given on the command line (--deployment: not random)."""
    given = options_given(args, {**_SHAPE_OPTIONS, "seed": "--seed"})
    return given + (["--deployment"] if args.deployment != "random" else [])


def refuse_ignored(given: list[str], reason: str) -> None:
    """Refuse options that would be silently ignored (``reason`` says why)."""
    if given:
        raise ValueError(f"{given[0]} has no effect {reason}")


def seed_from_args(args: argparse.Namespace) -> int:
    """--seed, checked (numpy and the firmware's 32-bit PRNG take it as it is)."""
    seed = DEFAULT_SEED if args.seed is None else args.seed
    with naming(DEPLOYMENT_OPTIONS):
        return check_seed(seed)


def deployment_file(args: argparse.Namespace) -> str | None:
    """The deployment file --deployment names (None for random and lattice)."""
    return None if args.deployment in DEPLOYMENTS else args.deployment


def _random(args: argparse.Namespace, shape: dict) -> Deployment:
    """Uniform random positions (``--resample``: until every node reaches a target)."""
    from wsan_nav.ugv.plant.deployment import random_deployment

    return random_deployment(
        shape["nodes"],
        shape["width"],
        shape["height"],
        args.rc,
        args.density,
        shape["targets"],
        shape["seed"],
        bool(args.resample),
    )


def _lattice(args: argparse.Namespace, shape: dict) -> Deployment:
    """The triangle lattice of Fig. 3 (its edge is --rc, or set by --nodes)."""
    from wsan_nav.ugv.plant.deployment import lattice_deployment

    refuse_ignored(options_given(args, {"density": "--density"}), "on the lattice: give --rc")
    refuse_ignored(options_given(args, {"resample": "--resample"}), "on the lattice")
    if args.rc is not None:
        refuse_ignored(
            options_given(args, {"nodes": "--nodes"}),
            "on a lattice of edge --rc: --area and --rc fix the number of nodes",
        )
    return lattice_deployment(
        shape["nodes"], shape["width"], shape["height"], args.rc, shape["targets"], shape["seed"]
    )


#: --deployment KIND -> how the options build it, and its help (else: a JSON file)
DEPLOYMENTS: dict[str, tuple[Callable[[argparse.Namespace, dict], Deployment], str]] = {
    "random": (_random, "uniform random"),
    "lattice": (_lattice, "the triangle lattice of Fig. 3"),
}


def deployment_from_args(args: argparse.Namespace) -> Deployment:
    """Build the deployment the options describe (refusing options it would ignore)."""
    from wsan_nav.ugv.plant.deployment import load_deployment

    width, height = args.area or DEFAULT_AREA
    shape = {
        "nodes": DEFAULT_NODES if args.nodes is None else args.nodes,
        "width": width,
        "height": height,
        "targets": 1 if args.targets is None else args.targets,
        "seed": seed_from_args(args),
    }
    if args.deployment in DEPLOYMENTS:
        make, _ = DEPLOYMENTS[args.deployment]
        with naming(DEPLOYMENT_OPTIONS):
            return make(args, shape)
    refuse_ignored(
        options_given(args, _SHAPE_OPTIONS), f"with the deployment file {args.deployment}"
    )
    check_regular_file(Path(args.deployment), "--deployment")
    return load_deployment(args.deployment)


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    """The bus configuration the options (and python-can's config) describe."""
    from wsan_nav.bus.factory import resolve_bus_config

    return resolve_bus_config(args.interface, args.channel)


def plot_formats() -> set[str]:
    """The file suffixes matplotlib can save a figure as (nothing is drawn)."""
    from matplotlib.backend_bases import FigureCanvasBase

    return {f".{name}" for name in FigureCanvasBase.get_supported_filetypes()}


def check_run_outputs(
    outputs: Mapping[str, Path | None],
    inputs: Mapping[str, Path | str | None] | None = None,
    traces: tuple[str, ...] = ("--trace",),
    plots: tuple[str, ...] = ("--plot",),
) -> None:
    """Before a run: every output can be written where it goes, no two on one file,
    none on an input file (``tools.files.check_outputs``), a trace's suffix is a trace
    format that can go there and a plot's one matplotlib writes."""
    from wsan_nav.bus.trace import check_trace_output

    for option in traces:
        if outputs.get(option) is not None:
            check_trace_output(outputs[option], option)
    for option in plots:
        path = outputs.get(option)
        if path is not None and Path(path).suffix.lower() not in plot_formats():
            raise ValueError(
                f"{option}: {path}: matplotlib writes {', '.join(sorted(plot_formats()))}"
            )
    check_outputs(outputs, inputs)


# the live view (wsan watch, wsan navigate --watch)
DEFAULT_LISTEN = "127.0.0.1:8765"
WATCH_FPS = 4.0  # pictures a second, at most, unless told


def listen_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (port 0: any free one) or a bare port on 127.0.0.1."""
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT or PORT, got {text!r}")
    return host or "127.0.0.1", number


def positive(text: str) -> float:
    """A positive, finite number (an option's type)."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def whole_number(text: str, low: int, high: float = float("inf")) -> int:
    """An integer in ``low``..``high`` (an option's type, through a lambda or partial)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not low <= value <= high:
        span = f"at least {low}" if high == float("inf") else f"{low}..{high}"
        raise argparse.ArgumentTypeError(f"must be {span}, got {text!r}")
    return value


class _Probe(socketserver.TCPServer):
    allow_reuse_address = True  # as http.server's servers: a port just closed is free


def serving_address(address: tuple[str, int], option: str) -> tuple[str, int]:
    """The address a page will be served at, tried before anything starts: a port in
    use or a host not of this machine is refused, naming ``option``; port 0 becomes a
    free port, so that where the page is can be said before the server is up."""
    host, port = address
    try:
        with _Probe(address, socketserver.BaseRequestHandler) as probe:
            return host, probe.server_address[1]
    except OSError as error:
        why = error.strerror or str(error)
        raise ValueError(f"{option} {host}:{port}: cannot serve a page there ({why})") from None


def add_watch_option(group: argparse._ActionsContainer, help: str) -> None:  # noqa: A002
    """``--watch [HOST:PORT]``: serve a live view (``wsan navigate``, ``wsan hil``)."""
    group.add_argument(
        "--watch",
        type=listen_address,
        nargs="?",
        const=listen_address(DEFAULT_LISTEN),
        metavar="HOST:PORT",
        help=f"{help} ({DEFAULT_LISTEN}; port 0: any free one)",
    )


def pictures_per_second(text: str) -> float:
    value = positive(text)
    if value > 30:
        raise argparse.ArgumentTypeError(f"at most 30 pictures a second, got {text!r}")
    return value
