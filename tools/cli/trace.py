"""``wsan trace``: decode, stats, verify and replay recorded traces."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.trace import TraceProblem
from wsan_nav.tools.trace.records import Record, decoded_records, load
from wsan_nav.tools.trace.replay import replay
from wsan_nav.tools.trace.stats import trace_stats
from wsan_nav.tools.trace.verify import verify


def _bitrates(text: str) -> tuple[int, ...]:
    scale = {"k": 1_000, "m": 1_000_000}
    try:
        rates = tuple(
            int(float(part[:-1]) * scale[part[-1]]) if part[-1] in scale else int(part)
            for part in (item.strip().lower() for item in text.split(","))
        )
    except (ValueError, IndexError):
        raise argparse.ArgumentTypeError(
            f"expected bitrates like 125k,500000,1M, got {text!r}"
        ) from None
    if not rates or min(rates) <= 0:
        raise argparse.ArgumentTypeError("bitrates must be positive")
    return rates


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("trace", help="inspect, verify and replay frame traces")
    commands = parser.add_subparsers(dest="trace_command", required=True, parser_class=type(parser))

    decode = commands.add_parser("decode", help="one line per frame")
    decode.add_argument("file", type=Path)
    decode.add_argument("--node", type=int, action="append", help="only frames sent by this id")
    decode.add_argument("--message", action="append", help="only this message name")
    decode.add_argument("--since", type=float, help="only frames at or after this time (s)")
    decode.add_argument("--until", type=float, help="only frames at or before this time (s)")
    decode.set_defaults(func=run_decode)

    stats = commands.add_parser("stats", help="frames by type, node and phase; bus load")
    stats.add_argument("file", type=Path)
    stats.add_argument("--nodes", type=int, help="number of nodes (default: senders seen)")
    stats.add_argument(
        "--bitrate",
        type=_bitrates,
        default=(125_000, 250_000, 500_000, 1_000_000),
        help="bitrates for the bus load, e.g. 125k,250k,500k,1M (all four)",
    )
    stats.add_argument("--window", type=_positive, default=0.01, help="load window in s (0.01)")
    stats.add_argument("--per-node", action="store_true", help="list every node")
    stats.add_argument("--json", action="store_true", help="print one JSON object")
    stats.set_defaults(func=run_stats)

    check = commands.add_parser("verify", help="re-derive and check a run from trace + scenario")
    check.add_argument("file", type=Path)
    check.add_argument("--scenario", type=Path, required=True, help="the --scenario-out file")
    check.set_defaults(func=run_verify)

    play = commands.add_parser("replay", help="play a trace onto a python-can bus")
    play.add_argument("file", type=Path)
    play.add_argument("--interface", help="python-can interface (default: config, else virtual)")
    play.add_argument("--channel", help="python-can channel")
    play.add_argument("--fast", action="store_true", help="as fast as possible, not in real time")
    play.add_argument(
        "--only", metavar="CHANNEL", help="only frames of this trace channel (net, ugv)"
    )
    play.set_defaults(func=run_replay)


def _report(problem: TraceProblem) -> None:
    print(f"line {problem.line}: {problem.message}", file=sys.stderr)


def format_record(record: Record) -> str:
    """One human-readable line for a frame."""
    signals = " ".join(f"{name}={value}" for name, value in record.signals.items())
    sender = "UGV" if record.sender == 32766 and record.channel != "ugv" else str(record.sender)
    return f"{record.timestamp:12.6f} {record.channel:<4} {sender:>6} {record.name:<12} {signals}"


def run_decode(args: argparse.Namespace) -> int:
    problems = 0
    for item in decoded_records(args.file):
        if isinstance(item, TraceProblem):
            problems += 1
            _report(item)
            continue
        if args.node and item.sender not in args.node:
            continue
        if args.message and item.name not in args.message:
            continue
        if args.since is not None and item.timestamp < args.since:
            continue
        if args.until is not None and item.timestamp > args.until:
            continue
        print(format_record(item))
    return 1 if problems else 0


def run_stats(args: argparse.Namespace) -> int:
    records, problems = load(args.file)
    for problem in problems:
        _report(problem)
    stats = trace_stats(records, args.nodes, args.bitrate, args.window)
    if args.json:
        data = {k: v for k, v in vars(stats).items() if k != "load_windows"}
        data["problems"] = [{"line": p.line, "message": p.message} for p in problems]
        print(json.dumps(data))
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
    try:
        scenario = json.loads(args.scenario.read_text())
    except FileNotFoundError:
        raise OSError(f"{args.scenario}: no such file") from None
    except json.JSONDecodeError as error:
        raise ValueError(f"{args.scenario}: not JSON ({error})") from None
    if not isinstance(scenario, dict):
        raise ValueError(f"{args.scenario}: not a scenario")
    records, problems = load(args.file)
    checks = verify(records, problems, scenario)
    for check in checks:
        print(f"{'PASS' if check.passed else 'FAIL'}  {check.name}: {check.detail}")
    failed = sum(not c.passed for c in checks)
    print(f"{len(checks) - failed} passed, {failed} failed")
    return 1 if failed else 0


def run_replay(args: argparse.Namespace) -> int:
    config = resolve_bus_config(args.interface, args.channel)
    sent, problems = replay(args.file, config, realtime=not args.fast, only=args.only)
    for problem in problems:
        _report(problem)
    print(f"replayed {sent} frames onto {config.interface} {config.channel}")
    return 1 if problems else 0
