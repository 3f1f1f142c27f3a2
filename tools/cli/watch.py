"""``wsan watch``: a live view of a rehearsal, served as a web page on 127.0.0.1."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from wsan_nav.tools.cli import SUBCOMMANDS
from wsan_nav.tools.cli.options import (
    DEFAULT_LISTEN,
    listen_address,
    pictures_per_second,
    positive,
)

#: the longest a frame on the UGV's channel waits for the viewer while the network is quiet
WAIT_S = 0.02


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "watch",
        help=SUBCOMMANDS["watch"],
        description="Attach to a live rehearsal's buses (read only) and serve its view as "
        "a web page: nodes coloured by level, the triplet, the UGV and its path, the "
        "listener readings and the bus load. Every frame is taken into the view; pictures "
        "are drawn only as the page asks, of the newest state, so a slow picture skips "
        "frames instead of queuing them. Ends when the buses close, after --idle or "
        "--duration, or at Ctrl-C or TERM (exit 0: how a viewer ends; --save and --report "
        "are written then too). wsan hil --watch starts it before the field powers on.",
    )
    parser.add_argument(
        "--mission", type=Path, required=True, help="the rehearsal's mission file (where nodes are)"
    )
    parser.add_argument(
        "--interface", default="remote", help="python-can interface: remote (default), socketcan"
    )
    parser.add_argument(
        "--channel", required=True, help="the network channel (a remote server's HOST:PORT, vcan0)"
    )
    parser.add_argument(
        "--ugv-channel", help="the UGV's internal channel (listener readings and moves)"
    )
    parser.add_argument(
        "--listen",
        type=listen_address,
        default=listen_address(DEFAULT_LISTEN),
        metavar="HOST:PORT",
        help=f"serve the page here ({DEFAULT_LISTEN}; port 0: any free one)",
    )
    parser.add_argument(
        "--fps",
        type=pictures_per_second,
        default=4.0,
        help="at most this many pictures a second, up to 30 (4)",
    )
    parser.add_argument(
        "--idle", type=positive, help="end once no frame came for this many seconds"
    )
    parser.add_argument("--duration", type=positive, help="end after this many seconds")
    parser.add_argument("--save", type=Path, help="write the last picture here (.png) at the end")
    parser.add_argument("--json", action="store_true", help="print the view's numbers at the end")
    parser.add_argument(
        "--report",
        type=Path,
        help="write the view's numbers here at the end (as a program of wsan hil --watch: "
        "it then says 'ready' once the page is served)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import can

    from wsan_nav.bus.channels import INTERNAL, NETWORK
    from wsan_nav.bus.factory import resolve_bus_config
    from wsan_nav.bus.timesync import TimeSlave
    from wsan_nav.tools.cli.rehearsal import status
    from wsan_nav.tools.files import check_outputs, write_json
    from wsan_nav.tools.provenance import result_json
    from wsan_nav.tools.view.fields import field_of_mission
    from wsan_nav.tools.view.live import LiveView, serve

    check_outputs({"--save": args.save, "--report": args.report}, {"--mission": args.mission})
    if args.save is not None and args.save.suffix.lower() != ".png":
        raise ValueError(f"--save: {args.save}: the picture is a .png")
    field = field_of_mission(args.mission)
    time_base = TimeSlave()  # stamps are the rehearsal's time, as its devices read it
    view = LiveView(field, clock=time_base.seconds, observe=time_base.consume, fps=args.fps)
    server = serve(view, *args.listen)  # first: a busy port is refused before any bus opens
    host, port = server.server_address[:2]
    try:
        view.tap(resolve_bus_config(args.interface, args.channel).open(), NETWORK)
        if args.ugv_channel is not None:
            view.tap(resolve_bus_config(args.interface, args.ugv_channel).open(), INTERNAL)
        print(f"wsan watch: http://{host}:{port}/", flush=True)
        if args.report is not None:
            status("ready")
        ended = _follow(view, args)
    except can.CanError as error:
        ended = f"the bus closed ({error})"
    except KeyboardInterrupt:  # Ctrl-C, TERM: how a viewer is ended; it saves and reports
        ended = "stopped"
    finally:
        server.shutdown()
        _close_quietly(view)
    if args.save is not None:
        from wsan_nav.tools.files import atomic_output

        picture = view.png()
        with atomic_output(args.save, "wb") as handle:
            handle.write(picture)
    summary = view.summary()
    if args.report is not None:
        write_json(args.report, {"ended": ended, "url": f"http://{host}:{port}/", **summary})
    if args.json:
        print(result_json({"ended": ended, **summary}))
    else:
        known = sum(level is not None for level in summary["levels"][: field.field_nodes])
        print(
            f"wsan watch: {ended}; {summary['frames']} frames, levels of {known}/"
            f"{field.field_nodes} nodes, {summary['phases']} phases, "
            f"{max(0, len(summary['path']) - 1)} steps, {summary['pictures']} pictures"
        )
    return 0


def _follow(view, args: argparse.Namespace) -> str:
    """Read the buses until the run is over for the viewer; why it ended."""
    began = last_frame = time.monotonic()
    seen = 0
    while True:
        view.poll(wait_s=WAIT_S)  # asleep on the network's socket until a frame comes
        now = time.monotonic()
        if view.state.frames != seen:
            seen, last_frame = view.state.frames, now
        if args.duration is not None and now - began >= args.duration:
            return f"{args.duration:g} s passed"
        if args.idle is not None and seen and now - last_frame >= args.idle:
            return f"no frame for {args.idle:g} s"


def _close_quietly(view) -> None:
    try:
        view.close()
    except Exception as error:  # a server that died: nothing to close any more
        print(f"wsan watch: closing the buses: {error}", file=sys.stderr)
