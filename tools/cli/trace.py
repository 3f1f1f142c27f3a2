"""``wsan trace``: decode, stats, verify, animate and replay recorded traces."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import sys
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from wsan_nav.bus.channels import CHANNELS, INTERNAL
from wsan_nav.bus.wire import parse_bitrate
from wsan_nav.dbc import SENDER_MASK, load_database
from wsan_nav.dbc.concrete import ugv_names
from wsan_nav.dbc.protocol import choices
from wsan_nav.tools.cli import SUBCOMMANDS, Once
from wsan_nav.tools.cli.options import options_given, positive, refuse_ignored, whole_number
from wsan_nav.tools.files import dumps_json, read_json
from wsan_nav.tools.provenance import result_json
from wsan_nav.tools.trace.busload import DEFAULT_BITRATES
from wsan_nav.tools.trace.exits import EXIT_MEANINGS

if TYPE_CHECKING:
    import can

    from wsan_nav.bus.factory import BusConfig
    from wsan_nav.bus.trace import TraceProblem
    from wsan_nav.tools.trace.records import Record
    from wsan_nav.tools.trace.replay import Replay



@functools.cache
def message_names() -> tuple[str, ...]:
    """Names a decoded record can have: every message of the DBC but the end record."""
    from wsan_nav.bus.trace import END_RECORD

    return tuple(m.name for m in load_database().messages if m.name != END_RECORD)


def _one_bitrate(part: str) -> int:
    try:
        return parse_bitrate(part.strip())
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _bitrates(text: str) -> dict[str | None, tuple[int, ...]]:
    """``125k,500000,1M`` for every channel, or per channel ``net=500k,ugv=125k``
    (both: the plain ones for the channels not named): channel (None: the others) ->
    its bitrates. A channel named twice, or a bitrate given twice, is refused: each
    would look like a choice that counts."""
    rates: dict[str | None, list[int]] = {}
    try:
        for item in text.split(","):
            channel, _, rate = item.rpartition("=")
            channel = channel.strip() or None
            if channel is not None and channel not in CHANNELS:
                raise argparse.ArgumentTypeError(
                    f"unknown channel {channel!r} in {text!r} (channels: {', '.join(CHANNELS)})"
                )
            if channel is not None and channel in rates:
                raise argparse.ArgumentTypeError(
                    f"channel {channel} named twice in {text!r}: name each channel once "
                    "(several bitrates for every channel: 125k,500k)"
                )
            bitrate = _one_bitrate(rate)
            if bitrate in rates.setdefault(channel, []):
                raise argparse.ArgumentTypeError(f"bitrate {rate.strip()} given twice in {text!r}")
            rates[channel].append(bitrate)
    except (ValueError, IndexError, OverflowError):
        raise argparse.ArgumentTypeError(
            f"expected bitrates like 125k,500000,1M or net=500k,ugv=125k, got {text!r}"
        ) from None
    return {channel: tuple(values) for channel, values in rates.items()}


def _pairs(text: str) -> list[tuple[str, str]]:
    """``a=b,c=d`` as pairs, each side non-empty, each trace channel (the left side)
    known and named once."""
    pairs = []
    for item in text.split(","):
        channel, equals, value = (side.strip() for side in item.partition("="))
        if not (channel and equals and value):
            raise argparse.ArgumentTypeError(
                f"expected CHANNEL=VALUE items such as net=..., got {item.strip()!r} in {text!r}"
            )
        if channel not in CHANNELS:
            raise argparse.ArgumentTypeError(
                f"unknown trace channel {channel!r} (channels: {', '.join(CHANNELS)})"
            )
        if channel in (c for c, _ in pairs):
            raise argparse.ArgumentTypeError(f"channel {channel!r} given twice in {text!r}")
        pairs.append((channel, value))
    return pairs


def _bus_map(text: str) -> dict[str, str]:
    """``--map net=vcan0,ugv=vcan1``: trace channel -> the bus channel it is played on."""
    return dict(_pairs(text))


def _channel_numbers(text: str) -> dict[int, str]:
    """``--channels net=1,ugv=2``: the number a numbered format gives each channel ->
    that channel."""
    numbers: dict[int, str] = {}
    for channel, value in _pairs(text):
        try:
            number = int(value)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected a channel number, got {value!r} for {channel}"
            ) from None
        if number < 0 or number in numbers:
            why = "negative" if number < 0 else f"also {numbers.get(number)}'s"
            raise argparse.ArgumentTypeError(f"channel number {number} for {channel} is {why}")
        numbers[number] = channel
    return numbers


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _fps(text: str) -> float:
    value = positive(text)
    if value > 100:
        raise argparse.ArgumentTypeError(f"at most 100 frames per second, got {text!r}")
    return value


def _dpi(text: str) -> int:
    return whole_number(text, 20, 300)


def _count(text: str) -> int:
    return whole_number(text, 1)


def _sender(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a sender id, got {text!r}") from None
    if not 0 <= value <= SENDER_MASK:
        raise argparse.ArgumentTypeError(f"sender ids are 0..{SENDER_MASK}, got {text!r}")
    return value


def _message_name(text: str) -> str:
    if text not in message_names():
        raise argparse.ArgumentTypeError(
            f"unknown message {text!r}; the DBC's are {', '.join(message_names())}"
        )
    return text


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("trace", help=SUBCOMMANDS["trace"])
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
    _channels_option(decode)
    decode.set_defaults(func=run_decode)

    stats = commands.add_parser("stats", help="frames by type, node and phase; bus load")
    stats.add_argument("file", type=Path)
    stats.add_argument("--nodes", type=_count, help="number of nodes (default: senders seen)")
    stats.add_argument(
        "--bitrate",
        type=_bitrates,
        action=Once,
        default={None: DEFAULT_BITRATES},
        help="bitrates for the bus load: 125k,250k,500k,1M (all four), or per channel "
        "net=500k,ugv=125k (a channel not named has none)",
    )
    stats.add_argument(
        "--window", type=positive, default=0.01, help="load window in s (0.01; at least a bit)"
    )
    stats.add_argument(
        "--canbusload",
        action="store_true",
        help="also every window as canbusload -e prints an interval: frames, bits, payload "
        "bits, %% (--window 1: its 1 s intervals)",
    )
    listing = stats.add_mutually_exclusive_group()  # the JSON object lists every node
    listing.add_argument("--per-node", action="store_true", help="list every node")
    _channels_option(stats)
    listing.add_argument("--json", action="store_true", help="print one JSON object")
    stats.set_defaults(func=run_stats)

    check = commands.add_parser(
        "verify",
        help="re-derive and check a run from trace + scenario",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_verify_epilog(),
    )
    check.add_argument("file", type=Path)
    check.add_argument("--scenario", type=Path, required=True, help="the --scenario-out file")
    check.add_argument(
        "--strict",
        action="store_true",
        help="fail (exit 1) on a SKIP or an UNCHECKED too: pass only what was checked in full",
    )
    check.add_argument(
        "--json", action="store_true", help="print one JSON object: checks, counts, exit status"
    )
    check.add_argument(
        "--junit",
        type=Path,
        metavar="FILE",
        help="also write a JUnit XML report, one testcase per check (written complete or not "
        "at all)",
    )
    _channels_option(check)
    check.set_defaults(func=run_verify)

    movie = commands.add_parser(
        "animate",
        help="render the mission from trace + scenario: a GIF, an MP4 or a folder of PNGs",
        description="The mission as it happened: nodes coloured by the level their LEVEL "
        "frames carry (the flood spreading from the target), each phase's triplet A/B/C "
        "with its frequencies, the UGV and its path, the listener readings, the bus load "
        "per channel, and node faults (SIM_EVENT) where and when they happen. The flood "
        "plays slower than the rest (--flood-speed): it lasts a few emulated ms.",
    )
    movie.add_argument("file", type=Path)
    movie.add_argument("--scenario", type=Path, required=True, help="the run's --scenario-out file")
    movie.add_argument(
        "-o",
        "--out",
        required=True,
        metavar="OUT",
        help="run.gif, run.mp4 (needs the imageio-ffmpeg package), still.png (the run at "
        "--to) or frames/ (a PNG per frame and times.json); written complete or not at all",
    )
    movie.add_argument("--fps", type=_fps, help="video frames per second (10)")
    movie.add_argument(
        "--speed",
        type=positive,
        help="emulated seconds per second of video (1: as fast as the run)",
    )
    movie.add_argument(
        "--flood-speed",
        type=positive,
        help="the same during the flood (default: the flood lasts 3 s of video)",
    )
    movie.add_argument("--from", dest="start", type=_number, help="start at this emulated time (s)")
    movie.add_argument("--to", dest="end", type=_number, help="end at this emulated time (s)")
    movie.add_argument("--dpi", type=_dpi, default=80, help="resolution, 20..300 (80: 880x560)")
    movie.set_defaults(func=run_animate)

    play = commands.add_parser("replay", help="play a trace onto a python-can bus")
    play.add_argument("file", type=Path)
    play.add_argument(
        "--interface", help="python-can interface (default: python-can config, else radio)"
    )
    play.add_argument("--channel", help="python-can channel")
    play.add_argument("--fast", action="store_true", help="as fast as possible, not in real time")
    which = play.add_mutually_exclusive_group()
    which.add_argument(
        "--only",
        metavar="CHANNEL",
        choices=CHANNELS,
        help=f"only frames of this trace channel ({', '.join(CHANNELS)})",
    )
    which.add_argument(
        "--map",
        type=_bus_map,
        action=Once,
        metavar="CHANNEL=BUS,...",
        help="each trace channel onto its own bus channel (same --interface), e.g. "
        "net=vcan0,ugv=vcan1, as canplayer vcan0=net0 vcan1=ugv1; channels not named "
        "are not played",
    )
    play.add_argument(
        "--loop",
        type=_count,
        nargs="?",
        const=0,
        default=1,
        metavar="N",
        help="play the trace N times (no N: until Ctrl-C), the time base restarting "
        "each time, as canplayer -l",
    )
    _channels_option(play)
    play.set_defaults(func=run_replay)


def _channels_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--channels",
        type=_channel_numbers,
        action=Once,
        metavar="CHANNEL=NUMBER,...",
        help="which number is which channel in a format that numbers them (.asc, .blf, "
        ".trc, .mf4 from 1; an .mf4 written before from 0; as the file holds them), e.g. "
        "net=1,ugv=2; other numbers are told from the message type",
    )


def _report(problem: TraceProblem) -> None:
    print(f"line {problem.line}: {problem.message}", file=sys.stderr)


def _no_match(filters: list[str]) -> None:
    print(f"no frame matches {' '.join(filters)}", file=sys.stderr)


def _none_matched(filters: list[str]) -> None:
    """The filters that matched no frame, each on its own, on one line."""
    print(f"no frame matches {', nor '.join(filters)}", file=sys.stderr)


def _records(args: argparse.Namespace) -> Iterator[Record | TraceProblem]:
    """The trace's records and problems, channels renumbered by ``--channels``."""
    from wsan_nav.tools.trace.records import Record, decoded_records
    from wsan_nav.tools.trace.replay import channel_numbering

    numbering = None if args.channels is None else channel_numbering(args.file, args.channels)
    for item in decoded_records(args.file):
        if numbering is not None and isinstance(item, Record):
            frame = numbering(item.frame)
            item = dataclasses.replace(item, channel=frame.channel, frame=frame)
        yield item


def _load(args: argparse.Namespace) -> tuple[list[Record], list[TraceProblem]]:
    from wsan_nav.bus.trace import TraceProblem
    from wsan_nav.tools.trace.records import within_memory

    records: list[Record] = []
    problems: list[TraceProblem] = []
    for item in within_memory(_records(args), args.file):
        (problems if isinstance(item, TraceProblem) else records).append(item)
    return records, problems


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


def _decode_filters(
    args: argparse.Namespace,
) -> tuple[list[tuple[str, Callable[[Record], bool]]], Callable[[Record], bool]]:
    """Each filter as given on the command line with its own test, and the test they
    make together (a frame passes one of several ``--node`` or ``--message``)."""
    if args.since is not None and args.until is not None and args.since > args.until:
        raise ValueError(f"--since {args.since} is after --until {args.until}: no time is both")
    nodes, names = set(args.node or ()), set(args.message or ())
    given: list[tuple[str, Callable[[Record], bool]]] = [
        (f"--node {n}", lambda r, n=n: r.sender == n) for n in args.node or ()
    ]
    given += [(f"--message {m}", lambda r, m=m: r.name == m) for m in args.message or ()]
    if args.since is not None:
        given.append((f"--since {args.since}", lambda r: r.timestamp >= args.since))
    if args.until is not None:
        given.append((f"--until {args.until}", lambda r: r.timestamp <= args.until))

    def wanted(record: Record) -> bool:
        return (
            (not nodes or record.sender in nodes)
            and (not names or record.name in names)
            and (args.since is None or record.timestamp >= args.since)
            and (args.until is None or record.timestamp <= args.until)
        )

    return given, wanted


def run_decode(args: argparse.Namespace) -> int:
    from wsan_nav.bus.trace import TraceProblem

    given, wanted = _decode_filters(args)
    matched = Counter[str]()
    problems = shown = 0
    for item in _records(args):
        if isinstance(item, TraceProblem):
            problems += 1
            _report(item)
            continue
        if not shown:  # until a frame is shown: which filter matches some frame alone
            matched.update(text for text, test in given if test(item))
        if wanted(item):
            shown += 1
            print(format_record(item, args.raw, args.choices))
    if given and not shown:
        unmatched = [text for text, _ in given if not matched[text]]
        if unmatched:
            _none_matched(unmatched)
        else:  # each matches some frame, none all of them
            _no_match([text for text, _ in given])
    return 1 if problems or (given and not shown) else 0


#: Problems ``stats`` lists one by one; past them it counts them (a file of bad lines
#: is summed up, not held in memory).
MAX_LISTED_PROBLEMS = 1000


@dataclasses.dataclass
class _Problems:
    """Problems as ``stats`` keeps them: the first ``MAX_LISTED_PROBLEMS`` (and those
    added ``always``, after them), and how many."""

    listed: list[TraceProblem] = dataclasses.field(default_factory=list)
    count: int = 0

    def add(self, problem: TraceProblem, always: bool = False) -> None:
        self.count += 1
        if always or len(self.listed) < MAX_LISTED_PROBLEMS:
            self.listed.append(problem)


def run_stats(args: argparse.Namespace) -> int:
    fastest = max(rate for rates in args.bitrate.values() for rate in rates)
    bit_s = 1 / fastest
    if args.window < bit_s:
        raise ValueError(
            f"--window {args.window} s is shorter than one bit at {fastest} bit/s ({bit_s:g} s)"
        )
    collector, problems, not_ours, no_end = _collect_stats(args)
    stats = collector.result(args.nodes)
    note = None
    if not stats.frames or stats.ours * 2 > stats.frames:  # wsan-nav's, or none: its problems
        for problem in not_ours.listed:
            problems.add(problem)
        problems.count += not_ours.count - len(not_ours.listed)
        problems.listed.sort(key=lambda problem: problem.line)  # in file order
        if no_end is not None:
            problems.add(no_end, always=True)  # the last line: whether the trace is whole
    else:  # a capture of another bus: only what every trace has
        note = _capture_note(stats, no_end is not None)
    windows = collector.canbusload() if args.canbusload else None
    if args.json:
        data = dict(vars(stats))
        data["problems"] = [{"line": p.line, "message": p.message} for p in problems.listed]
        data["problems_not_listed"] = problems.count - len(problems.listed)
        data["note"] = note
        if windows is not None:
            data["canbusload"] = windows
        print(result_json(data))
        return 1 if problems.count else 0
    for problem in problems.listed[:MAX_LISTED_PROBLEMS]:
        _report(problem)
    if problems.count > len(problems.listed):
        print(f"... and {problems.count - len(problems.listed)} more problems", file=sys.stderr)
    for problem in problems.listed[MAX_LISTED_PROBLEMS:]:
        _report(problem)
    _print_stats(stats, problems.count, note, args.per_node)
    _print_bus_load(stats, args.window)
    if windows is not None:
        _print_canbusload(windows, args.window)
    return 1 if problems.count else 0


def _collect_stats(args: argparse.Namespace):
    """One pass over the trace: the statistics' collector, the trace's problems, the
    frames not in the DBC (problems only in a trace of wsan-nav's frames) and the
    missing end record's problem (the same), if any."""
    from wsan_nav.bus.trace import INCOMPLETE, TraceProblem, read_trace
    from wsan_nav.firmware.frames import Codec
    from wsan_nav.tools.trace.records import decode, within_memory
    from wsan_nav.tools.trace.replay import channel_numbering
    from wsan_nav.tools.trace.stats import StatsCollector

    numbering = None if args.channels is None else channel_numbering(args.file, args.channels)
    collector = StatsCollector(args.bitrate, args.window, args.canbusload)
    problems, not_ours, no_end, codec = _Problems(), _Problems(), None, Codec()
    items = read_trace(args.file)
    if args.canbusload:  # keeps a line per window that holds frames: verify's limit
        items = within_memory(items, args.file)
    for item in items:
        if isinstance(item, TraceProblem):
            if item.message.startswith(f"{INCOMPLETE}: no end-of-trace record"):
                no_end = item
            else:
                problems.add(item)
            continue
        frame = item if numbering is None else numbering(item)
        record = decode(frame, codec)
        if isinstance(record, TraceProblem):
            not_ours.add(record)
            record = None
        collector.add(frame, record)
    return collector, problems, not_ours, no_end


def _capture_note(stats, no_end: bool) -> str:
    """What ``stats`` says of a capture most of whose frames are not wsan-nav's."""
    end = "; no end-of-trace record, none expected" if no_end else ""
    return (
        f"a capture of another bus: {stats.ours} of {stats.frames} frames are messages of the "
        f"DBC{end}; by type, node and phase and Alg. 1 (wsan-nav's senders) left out"
    )


def _print_stats(stats, problems: int, note: str | None, per_node: bool) -> None:
    print(
        f"frames           {stats.frames} over {stats.duration_s:.3f} s "
        f"({', '.join(f'{c}: {n}' for c, n in sorted(stats.channels.items()))})"
    )
    print(f"unreadable       {problems}")
    _print_ids(stats)
    if note is not None:
        print(f"note             {note}")
        return
    print("by type          " + ", ".join(f"{k} {v}" for k, v in stats.by_type.items()))
    counts = sorted(stats.by_node.values())
    if counts:
        top = sorted(stats.by_node.items(), key=lambda kv: (-kv[1], kv[0]))[:5]
        print(
            f"by node          {len(counts)} senders, mean {sum(counts) / len(counts):.2f}, "
            f"max {counts[-1]} (top: {', '.join(f'{n}:{c}' for n, c in top)})"
        )
    if per_node:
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


#: Ids ``stats`` prints by their rates (``--json``: every id).
_TOP_IDS = 5


def _print_ids(stats) -> None:
    """The ids sent most, with their rates over the trace."""
    top = sorted(stats.by_id.items(), key=lambda kv: (-kv[1]["frames"], kv[0]))[:_TOP_IDS]
    shown = ", ".join(
        f"{key} {rates['frames']}"
        + ("" if rates["per_s"] is None else f" ({rates['per_s']:.1f}/s)")
        for key, rates in top
    )
    others = f", {stats.other_ids} frames of further ids" if stats.other_ids else ""
    print(f"by id            {len(stats.by_id)} ids{others} (top: {shown})")


def _print_bus_load(stats, window_s: float) -> None:
    print(f"bus load         windows of {window_s} s; bits counted {stats.bit_counting}")
    if stats.late_frames:
        print(
            f"                 {stats.late_frames} frames stamped before a later window: in "
            "the totals, but a peak may leave them out"
        )
    print(
        "                 peak busy: the busiest window by the frames' time on the wire in it"
        " (each frame's time ending at its timestamp);"
    )
    print(
        "                 peak received: by the bits of the frames stamped in it, as "
        "canbusload counts an interval"
    )
    for channel, by_rate in stats.bus_load.items():
        for rate, usage in by_rate.items():
            flag = "  OVER CAPACITY" if usage["busy_peak"] > 1 else ""
            print(
                f"  {channel:<4} {int(rate):>8} bit/s  frames {int(usage['frames']):>7}  "
                f"bits {int(usage['bits']):>9}  mean {100 * usage['mean']:6.2f} %  "
                f"peak busy {100 * usage['busy_peak']:7.2f} % "
                f"(at {usage['busy_peak_at_s']:.3f} s)  "
                f"peak received {100 * usage['peak']:7.2f} %{flag}"
            )


def _print_canbusload(windows: dict[str, dict[str, list[list[float]]]], window_s: float) -> None:
    print(
        f"canbusload -e    every window of {window_s} s that holds frames: start, "
        "channel@bitrate, frames, bits, payload bits, %"
    )
    for channel, by_rate in windows.items():
        for rate, lines in by_rate.items():
            for start, count, bits, payload, percent in lines:
                print(
                    f"  {start:12.6f} {channel}@{rate} {count:5d} {bits:7d} {payload:6d} "
                    f"{percent:3d}%"
                )


def _verify_epilog() -> str:
    statuses = "\n".join(f"  {status}  {meaning}" for status, meaning in EXIT_MEANINGS.items())
    return (
        "verdicts: PASS holds; FAIL: the trace and the scenario disagree, or the protocol\n"
        "broke a promise of its mode; WARN: a true fact the run reported; SKIP: means\n"
        "nothing in this mode; UNCHECKED: applies, but this trace lets verify check it\n"
        "only in part (a claim of the scenario included).\n\nexit status:\n" + statuses + "\n"
    )


def run_verify(args: argparse.Namespace) -> int:
    from wsan_nav.tools.files import atomic_output, check_outputs
    from wsan_nav.tools.trace.verify import verify
    from wsan_nav.tools.trace.verify.checks import exit_status
    from wsan_nav.tools.trace.verify.model import layout_problem
    from wsan_nav.tools.trace.verify.report import as_json, junit, summary_line

    inputs = {"the trace": args.file, "--scenario": args.scenario}
    given = check_outputs({"--junit": args.junit}, inputs)
    scenario = read_json(args.scenario, "scenario")
    problem = layout_problem(scenario)
    if problem is not None:  # refused before the trace is read: no verdict on it
        raise ValueError(f"{args.scenario}: {problem}")
    records, problems = _load(args)
    checks = verify(records, problems, scenario)
    if "--junit" in given:
        with atomic_output(args.junit, "wb") as report:
            report.write(junit(checks, args.strict, str(args.file)))
    if args.json:
        print(dumps_json(as_json(checks, args.strict, str(args.file), str(args.scenario))))
    else:
        for check in checks:
            print(f"{check.status}  {check.name}: {check.detail}")
        print(summary_line(checks))
    return exit_status(checks, args.strict)


#: the options of a video (or a folder of frames), which mean nothing to one still
_VIDEO_OPTIONS = {"fps": "--fps", "speed": "--speed", "flood_speed": "--flood-speed"}


def run_animate(args: argparse.Namespace) -> int:
    import time

    from wsan_nav.tools.view.animate import STILL, Timing, animate, check_output, output_kind
    from wsan_nav.tools.view.fields import field_of_scenario

    check_output(args.out, {"trace": args.file, "--scenario": args.scenario})
    began = time.perf_counter()
    if output_kind(args.out) == STILL:
        refuse_ignored(options_given(args, _VIDEO_OPTIONS), "on a still (.png): the run at --to")
    field = field_of_scenario(args.scenario)
    given = {"fps": args.fps, "speed": args.speed, "flood_speed": args.flood_speed}
    given.update(start_s=args.start, end_s=args.end)
    timing = Timing(**{name: value for name, value in given.items() if value is not None})
    made = animate(args.file, field, args.out, timing, dpi=args.dpi)
    for problem in made.problems:
        _report(problem)
    flood = ""
    if made.flood_end_s is not None:
        flood = f", the flood (to {made.flood_end_s:.3f} s) slower"
    shown = f"{made.frames} frames at {timing.fps:g} fps, {made.start_s:.3f}-{made.end_s:.3f} s"
    if made.kind == STILL:
        shown, flood = f"a still at {made.end_s:.3f} s", ""
    took = time.perf_counter() - began
    print(f"{made.path}: {shown} of the run{flood}; {made.trace_frames} trace frames, {took:.1f} s")
    return 1 if made.problems else 0


def run_replay(args: argparse.Namespace) -> int:
    from wsan_nav.bus.factory import resolve_bus_config
    from wsan_nav.tools.trace.replay import Replay, channel_numbering, play

    if args.map is not None:
        refuse_ignored(
            options_given(args, {"channel": "--channel"}), "with --map, which names the buses"
        )
    numbering = None if args.channels is None else channel_numbering(args.file, args.channels)
    loops = args.loop or None  # --loop alone: for ever
    if args.map is None:
        configs = {args.only: resolve_bus_config(args.interface, args.channel)}
    else:
        configs = {
            label: resolve_bus_config(args.interface, target) for label, target in args.map.items()
        }
    progress = Replay()
    buses: dict[str | None, can.BusABC] = {}
    opened: dict[str, can.BusABC] = {}  # one bus per bus channel, shared by the labels on it
    try:
        for label, config in configs.items():
            key = f"{config.interface} {config.channel}"
            buses[label] = opened[key] = opened.get(key) or config.open()
        if loops is None:  # for ever: say how it ends (and that it has begun)
            print(f"wsan trace: replaying {args.file} until Ctrl-C", file=sys.stderr, flush=True)
        play(args.file, buses, progress, realtime=not args.fast, loops=loops, numbering=numbering)
    except KeyboardInterrupt:
        _replay_summary(progress, configs, loops, args.map is not None, interrupted=True)
        raise
    finally:
        for bus in opened.values():
            bus.shutdown()
    return _replay_summary(progress, configs, loops, args.map is not None)


def _replay_summary(
    progress: Replay,
    configs: dict[str | None, BusConfig],
    loops: int | None,
    mapped: bool,
    interrupted: bool = False,
) -> int:
    """Print what the replay did (stdout), then its problems and each filter (``--only``,
    an item of ``--map``) that matched no frame (stderr); the exit status."""
    for problem in progress.problems:
        _report(problem)
    done = f" in {progress.loops} loops" if loops != 1 and progress.loops > 1 else ""
    if not mapped:
        [config] = configs.values()
        line = f"replayed {progress.total} frames onto {config.interface} {config.channel}{done}"
    else:
        line = f"replayed {progress.total} frames{done}: " + ", ".join(
            f"{label} {progress.sent[label]} onto {config.interface} {config.channel}"
            for label, config in configs.items()
        )
        if progress.skipped:
            which = ", ".join(f"{label} {n}" for label, n in sorted(progress.skipped.items()))
            line += (
                f"; {sum(progress.skipped.values())} frames of channels not in --map "
                f"skipped ({which})"
            )
    print(line + ("; interrupted" if interrupted else ""), flush=True)
    if interrupted:
        return 130
    if mapped:
        unmatched = [
            f"--map {label}={config.channel}"
            for label, config in configs.items()
            if not progress.sent[label]
        ]
    else:
        unmatched = [f"--only {label}" for label in configs if label and not progress.total]
    if unmatched:
        _none_matched(unmatched)
    elif not progress.total:
        print("no frame to replay", file=sys.stderr)
    return 1 if progress.problems or not progress.total or unmatched else 0
