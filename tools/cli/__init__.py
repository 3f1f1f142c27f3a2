"""The ``wsan`` command line: one subcommand per module, like cantools' CLI.

Each module is imported on its own (``importlib``): one that cannot be imported (a
broken optional piece) leaves the others working, and its command says why. A module
and its ``add_subparser`` import only light modules (no python-can, cantools, numpy,
networkx or matplotlib): what a command runs on is imported when it runs, so that
``--help`` answers at once.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
from collections.abc import Sequence

from wsan_nav.tools.processes import exit_status, stop_on_signals

#: each subcommand (its module ``tools/cli/NAME.py``) and its line in ``wsan --help``
SUBCOMMANDS = {
    "levels": "Algorithm 1: level assignment over CAN",
    "navigate": "Algorithm 2: drive the UGV to a target",
    "trace": "inspect, verify and replay frame traces",
    "bench": "benchmarks against issue 15's goals: startup, radio vs virtual, scaling, floor",
    "sweep": "the paper's experiments, resumable and parallel",
    "hil": "rehearse a mission: nodes, plant and UGV as separate programs",
    "master": "send a rehearsal's time (SYNC/FUP) and inject its node faults",
    "node": "run the firmware of some nodes on a shared bus",
    "attack": "run a mission's attackers on a shared bus",
    "plant": "run the world of a mission on shared buses",
    "ugv": "run the UGV controller on shared buses",
    "dbc": "CAN databases: export one for a deployment",
    "watch": "a live view of a rehearsal, as a web page on 127.0.0.1",
}


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        """As argparse's; what ``Once`` notes on the namespace is taken off at the end."""
        namespace, rest = super().parse_known_args(args, namespace)
        vars(namespace).pop(Once.SEEN, None)
        return namespace, rest

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


class Once(argparse._StoreAction):
    """The action of an option of several items (``--map net=vcan0,ugv=vcan1``): given
    twice, argparse would keep the last and drop the items of the first without a word
    (a CAN engineer used to ``canplayer vcan0=net0 vcan1=ugv1`` expects them all), so
    the second is refused, and the message says to give them in one."""

    SEEN = "_wsan_options_seen"  # on the namespace being parsed: the destinations set

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        seen = vars(namespace).setdefault(self.SEEN, set())
        if option_string is not None and self.dest in seen:
            parser.error(
                f"argument {'/'.join(self.option_strings)}: given twice, and only the last "
                "would count; give its items in one, comma-separated"
            )
        seen.add(self.dest)
        super().__call__(parser, namespace, values, option_string)


class _Version(argparse.Action):
    """``--version``: the version, commit and CAN libraries, looked up only when asked
    (the commit may ask git: ``--help`` does not)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs) -> None:
        kwargs.update(nargs=0, default=argparse.SUPPRESS)
        super().__init__(option_strings, argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from wsan_nav.tools.provenance import version_line

        print(version_line())  # on stdout, as argparse's own version action
        parser.exit()


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of ``wsan`` and all its subcommands, or, given the ``command`` a
    command line names, that one in full and the others by name and help line only:
    their modules are not even imported (``wsan --help`` imports none)."""
    parser = _Parser(
        prog="wsan",
        description="Distributed UGV navigation over CAN: emulate, trace, verify, rehearse.",
    )
    parser.add_argument(
        "--version",
        action=_Version,
        help="print the version and commit (and the versions of python-can, cantools, Python)",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, line in SUBCOMMANDS.items():
        if command not in (None, name):
            subparsers.add_parser(name, help=line)
            continue
        try:
            module = importlib.import_module(f"wsan_nav.tools.cli.{name}")
        except ImportError as error:
            unavailable(subparsers, name, error)
            continue
        module.add_subparser(subparsers)
    return parser


def named_command(argv: Sequence[str]) -> str:
    """The subcommand a command line names (its first word), or "" for none: the
    parser then lists them all without importing one."""
    return argv[0] if argv and argv[0] in SUBCOMMANDS else ""


def unavailable(
    subparsers: argparse._SubParsersAction, name: str, error: Exception, prog: str = "wsan"
) -> None:
    """A command (or a sweep's experiment) that cannot be loaded: it says why, and
    exits 2 (no option prefix: whatever follows the name is taken, and the reason
    given)."""
    reason = f"unavailable: {_one_line(error) or repr(error)}"
    sub = subparsers.add_parser(name, help=reason, add_help=False, prefix_chars="\0")
    sub.add_argument("rest", nargs=argparse.REMAINDER)

    def explain(args: argparse.Namespace) -> int:
        print(f"{prog} {name}: error: {reason}", file=sys.stderr)
        return 2

    sub.set_defaults(func=explain)


def _one_line(error: Exception, limit: int = 400) -> str:
    """The error on one line, a huge echoed input cut short."""
    text = str(error).replace("\n", " ")
    return text if len(text) <= limit else text[:limit] + f"... ({len(text):,} characters)"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``wsan`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(named_command(argv)).parse_args(argv)
    try:
        with stop_on_signals():
            status = args.func(args)
            sys.stdout.flush()  # a reader gone shows here, not at exit
            return status
    except BrokenPipeError as error:
        if not _reader_gone():  # a socket or a device: an error like any other
            print(f"wsan {args.command}: error: {_one_line(error)}", file=sys.stderr)
            return 2
        _quiet_streams()
        return CLOSED_PIPE_STATUS
    except ImportError as error:  # a piece the command runs on is missing, or broken
        print(f"wsan {args.command}: error: unavailable: {_one_line(error)}", file=sys.stderr)
        return 2
    except _refused() as error:
        print(f"wsan {args.command}: error: {_one_line(error)}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"wsan {args.command}: error: out of memory", file=sys.stderr)
        return 2
    except KeyboardInterrupt as interrupt:
        print(f"wsan {args.command}: interrupted", file=sys.stderr)
        return exit_status(interrupt)


#: what a command killed by SIGPIPE exits with in a shell: 128 + the signal's number
CLOSED_PIPE_STATUS = 128 + signal.SIGPIPE


def _reader_gone() -> bool:
    """Whether standard output is a pipe whose reader closed it (``| head``): Python
    ignores SIGPIPE, so a command learns it from a write's ``BrokenPipeError``, which a
    socket to a bus server raises too."""
    import select

    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poller.poll(0))
    except (AttributeError, OSError, ValueError):  # no poll, or no standard output
        return False


def _quiet_streams() -> None:
    """End quietly, as standard tools do when their reader goes (no traceback, no error
    line): the standard streams go to ``/dev/null``, so nothing fails again at exit
    (Python's documentation, "Note on SIGPIPE")."""
    import os

    devnull = os.open(os.devnull, os.O_WRONLY)
    for stream in (sys.stdout, sys.stderr):
        os.dup2(devnull, stream.fileno())
    os.close(devnull)


def _refused() -> tuple[type[Exception], ...]:
    """The errors a command reports in one line: bad input (``ValueError``, which
    ``DeploymentError`` and ``ParamError`` are), the system's refusals, and python-can's
    (looked up only when a command imported python-can: none is raised otherwise)."""
    can = sys.modules.get("can")
    return (ValueError, OSError) + ((can.CanError,) if can is not None else ())
