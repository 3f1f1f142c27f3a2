"""``wsan trace``: decode, stats, verify and replay recorded traces."""

from __future__ import annotations

import argparse
import functools
import math
import os
import signal
import sys
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.trace import CHANNELS, END_RECORD, INTERNAL, TraceProblem
from wsan_nav.dbc import SENDER_MASK, load_database
from wsan_nav.dbc.concrete import ugv_names
from wsan_nav.dbc.protocol import choices
from wsan_nav.tools.files import dumps_json, read_json
from wsan_nav.tools.trace.records import Record, decoded_records, load
from wsan_nav.tools.trace.replay import replay
from wsan_nav.tools.trace.stats import trace_stats
from wsan_nav.tools.trace.verify import FAIL, PASS, SKIP, WARN, verify

#: What a command killed by SIGPIPE exits with in a shell: 128 + the signal's number.
CLOSED_PIPE_STATUS = 128 + signal.SIGPIPE
#: Names a decoded record can have: every message of the DBC but the end record.
MESSAGE_NAMES = tuple(m.name for m in load_database().messages if m.name != END_RECORD)


#: CAN FD's fastest data phase; a classic CAN bus runs at most 1 Mbit/s.
MAX_BITRATE = 8_000_000


def _bitrates(text: str) -> tuple[int, ...]:
    scale = {"k": 1_000, "m": 1_000_000}
    try:
        rates = tuple(
            int(float(part[:-1]) * scale[part[-1]]) if part[-1] in scale else int(part)
            for part in (item.strip().lower() for item in text.split(","))
        )
    except (ValueError, IndexError, OverflowError):
        raise argparse.ArgumentTypeError(
            f"expected bitrates like 125k,500000,1M, got {text!r}"
        ) from None
    if not rates or min(rates) <= 0 or max(rates) > MAX_BITRATE:
        raise argparse.ArgumentTypeError(f"bitrates must be 1..{MAX_BITRATE:,} bit/s")
    return rates


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _positive(text: str) -> float:
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text!r}")
    return value


def _sender(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a sender id, got {text!r}") from None
    if not 0 <= value <= SENDER_MASK:
        raise argparse.ArgumentTypeError(f"sender ids are 0..{SENDER_MASK}, got {text!r}")
    return value


def _message_name(text: str) -> str:
    if text not in MESSAGE_NAMES:
        raise argparse.ArgumentTypeError(
            f"unknown message {text!r}; the DBC's are {', '.join(MESSAGE_NAMES)}"
        )
    return text


def _quiet_on_closed_pipe(run: Callable[[argparse.Namespace], int]):
    """End a printing command quietly when its reader closes the pipe (``| head``),
    as standard tools do: no traceback, no error line, the SIGPIPE exit status.

    Python ignores SIGPIPE, so the write raises ``BrokenPipeError``; the standard
    streams then go to ``/dev/null``, so that nothing fails again at exit (Python's
    documentation, "Note on SIGPIPE").
    """

    @functools.wraps(run)
    def quiet(args: argparse.Namespace) -> int:
        try:
            status = run(args)
            sys.stdout.flush()
            return status
        except BrokenPipeError:
            devnull = os.open(os.devnull, os.O_WRONLY)
            for stream in (sys.stdout, sys.stderr):
                os.dup2(devnull, stream.fileno())
            os.close(devnull)
            return CLOSED_PIPE_STATUS

    return quiet


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("trace", help="inspect, verify and replay frame traces")
    commands = parser.add_subparsers(dest="trace_command", required=True, parser_class=type(parser))

    decode = commands.add_parser("decode", help="one line per frame")
    decode.add_argument("file", type=Path)
    decode.add_argument("--node", type=_sender, action="append", help="only frames sent by this id")
    decode.add_argument(
        "--message", type=_message_name, action="append", help="only this message name"
    )
    decode.add_argument("--since", type=_number, help="only frames at or after this time (s)")
    decode.add_argument("--until", type=_number, help="only frames at or before this time (s)")
    decode.add_argument(
        "--raw", action="store_true", help="also the frame as candump writes it (ID#DATA)"
    )
    decode.add_argument(
        "--choices",
        action="store_true",
        help="values by their value-table names (Frequency=F1, Dest=UGV), as cantools",
    )
    decode.set_defaults(func=_quiet_on_closed_pipe(run_decode))

    stats = commands.add_parser("stats", help="frames by type, node and phase; bus load")
    stats.add_argument("file", type=Path)
    stats.add_argument("--nodes", type=_count, help="number of nodes (default: senders seen)")
    stats.add_argument(
        "--bitrate",
        type=_bitrates,
        default=(125_000, 250_000, 500_000, 1_000_000),
        help="bitrates for the bus load, e.g. 125k,250k,500k,1M (all four)",
    )
    stats.add_argument(
        "--window", type=_positive, default=0.01, help="load window in s (0.01; at least a bit)"
    )
    stats.add_argument("--per-node", action="store_true", help="list every node")
    stats.add_argument("--json", action="store_true", help="print one JSON object")
    stats.set_defaults(func=_quiet_on_closed_pipe(run_stats))

    check = commands.add_parser("verify", help="re-derive and check a run from trace + scenario")
    check.add_argument("file", type=Path)
    check.add_argument("--scenario", type=Path, required=True, help="the --scenario-out file")
    check.set_defaults(func=_quiet_on_closed_pipe(run_verify))

    play = commands.add_parser("replay", help="play a trace onto a python-can bus")
    play.add_argument("file", type=Path)
    play.add_argument(
        "--interface", help="python-can interface (default: python-can config, else radio)"
    )
    play.add_argument("--channel", help="python-can channel")
    play.add_argument("--fast", action="store_true", help="as fast as possible, not in real time")
    play.add_argument(
        "--only",
        metavar="CHANNEL",
        choices=CHANNELS,
        help=f"only frames of this trace channel ({', '.join(CHANNELS)})",
    )
    play.set_defaults(func=run_replay)


def _report(problem: TraceProblem) -> None:
    print(f"line {problem.line}: {problem.message}", file=sys.stderr)


def _no_match(filters: list[str]) -> None:
    print(f"no frame matches {' '.join(filters)}", file=sys.stderr)


def format_record(record: Record, raw: bool = False, names: bool = False) -> str:
    """One human-readable line for a frame; ``raw``: with its id and bytes as candump
    writes them; ``names``: values by their value-table names."""
    signals = " ".join(
        f"{name}={_value_name(record.name, name, value) if names else value}"
        for name, value in record.signals.items()
    )
    sender = str(record.sender)
    if record.channel != INTERNAL and record.sender in ugv_names():
        sender = ugv_names()[record.sender]
    line = f"{record.timestamp:12.6f} {record.channel:<4} {sender:>6} {record.name:<12} {signals}"
    if raw:
        frame = record.frame
        line += f"  {frame.can_id:0{8 if frame.extended else 3}X}#{frame.data.hex().upper()}"
    return line


@functools.cache
def _value_names(message: str, signal: str) -> dict[int, str]:
    return {value: name for name, value in choices(message, signal).items()}


def _value_name(message: str, signal: str, value: int) -> str | int:
    """A signal's value by its name in the DBC's value table, if it has one."""
    return _value_names(message, signal).get(value, value)


def _decode_filters(args: argparse.Namespace) -> tuple[list[str], Callable[[Record], bool]]:
    """The filters as given on the command line, and the test they make."""
    if args.since is not None and args.until is not None and args.since > args.until:
        raise ValueError(f"--since {args.since} is after --until {args.until}: no time is both")
    nodes, names = set(args.node or ()), set(args.message or ())
    given = [f"--node {n}" for n in args.node or ()] + [
        f"--message {m}" for m in args.message or ()
    ]
    given += [
        f"--{name} {getattr(args, name)}"
        for name in ("since", "until")
        if getattr(args, name) is not None
    ]

    def wanted(record: Record) -> bool:
        return (
            (not nodes or record.sender in nodes)
            and (not names or record.name in names)
            and (args.since is None or record.timestamp >= args.since)
            and (args.until is None or record.timestamp <= args.until)
        )

    return given, wanted


def run_decode(args: argparse.Namespace) -> int:
    given, wanted = _decode_filters(args)
    problems = shown = 0
    for item in decoded_records(args.file):
        if isinstance(item, TraceProblem):
            problems += 1
            _report(item)
        elif wanted(item):
            shown += 1
            print(format_record(item, args.raw, args.choices))
    if given and not shown:
        _no_match(given)
    return 1 if problems or (given and not shown) else 0


def run_stats(args: argparse.Namespace) -> int:
    bit_s = 1 / max(args.bitrate)
    if args.window < bit_s:
        raise ValueError(
            f"--window {args.window} s is shorter than one bit at {max(args.bitrate)} bit/s "
            f"({bit_s:g} s)"
        )
    records, problems = load(args.file)
    for problem in problems:
        _report(problem)
    stats = trace_stats(records, args.nodes, args.bitrate, args.window)
    if args.json:
        data = dict(vars(stats))
        data["problems"] = [{"line": p.line, "message": p.message} for p in problems]
        print(dumps_json(data))
        return 1 if problems else 0
    print(
        f"frames           {stats.frames} over {stats.duration_s:.3f} s "
        f"({', '.join(f'{c}: {n}' for c, n in sorted(stats.channels.items()))})"
    )
    print(f"unreadable       {len(problems)}")
    print("by type          " + ", ".join(f"{k} {v}" for k, v in stats.by_type.items()))
    counts = sorted(stats.by_node.values())
    if counts:
        top = sorted(stats.by_node.items(), key=lambda kv: (-kv[1], kv[0]))[:5]
        print(
            f"by node          {len(counts)} senders, mean {sum(counts) / len(counts):.2f}, "
            f"max {counts[-1]} (top: {', '.join(f'{n}:{c}' for n, c in top)})"
        )
    if args.per_node:
        for node, count in stats.by_node.items():
            print(f"  node {node:>5}  {count}")
    print("by phase")
    for phase, by_type in stats.by_phase.items():
        print(
            f"  {phase:>6}  {sum(by_type.values()):>6}  "
            + ", ".join(f"{k} {v}" for k, v in by_type.items())
        )
    mpn = stats.alg1_messages_per_node
    print(
        f"Alg. 1 msgs/node {mpn['mean']:.3f} mean, {mpn['max']:.0f} max "
        f"({stats.alg1_messages} LEVEL frames, {stats.nodes} nodes)"
    )
    print(f"bus load         window {args.window} s (exact frame bits with stuffing)")
    for channel, by_rate in stats.bus_load.items():
        for rate, usage in by_rate.items():
            flag = "  OVER CAPACITY" if usage["peak"] > 1 else ""
            print(
                f"  {channel:<4} {int(rate):>8} bit/s  mean {100 * usage['mean']:6.2f} %  "
                f"peak {100 * usage['peak']:7.2f} %{flag}"
            )
    return 1 if problems else 0


def run_verify(args: argparse.Namespace) -> int:
    scenario = read_json(args.scenario, "scenario")
    records, problems = load(args.file)
    checks = verify(records, problems, scenario)
    for check in checks:
        print(f"{check.status}  {check.name}: {check.detail}")
    count = Counter(check.status for check in checks)
    print(
        f"{count[PASS]} passed, {count[SKIP]} skipped, {count[WARN]} warnings, {count[FAIL]} failed"
    )
    return 1 if count[FAIL] else 0


def run_replay(args: argparse.Namespace) -> int:
    config = resolve_bus_config(args.interface, args.channel)
    sent, problems = replay(args.file, config, realtime=not args.fast, only=args.only)
    for problem in problems:
        _report(problem)
    print(f"replayed {sent} frames onto {config.interface} {config.channel}")
    if args.only is not None and not sent:
        _no_match([f"--only {args.only}"])
    return 1 if problems or not sent else 0
