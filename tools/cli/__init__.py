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
import sys
from collections.abc import Sequence

from wsan_nav.tools.processes import exit_status, stop_on_signals

SUBCOMMANDS = (
    "levels",
    "navigate",
    "trace",
    "bench",
    "sweep",
    "hil",
    "master",
    "node",
    "attack",
    "plant",
    "ugv",
    "dbc",
)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``wsan`` and all its subcommands."""
    parser = _Parser(
        prog="wsan",
        description="Distributed UGV navigation over CAN: emulate, trace, verify, rehearse.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"wsan_nav.tools.cli.{name}")
        except ImportError as error:
            unavailable(subparsers, name, error)
            continue
        module.add_subparser(subparsers)
    return parser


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
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with stop_on_signals():
            return args.func(args)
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


def _refused() -> tuple[type[Exception], ...]:
    """The errors a command reports in one line: bad input (``ValueError``, which
    ``DeploymentError`` and ``ParamError`` are), the system's refusals, and python-can's
    (looked up only when a command imported python-can: none is raised otherwise)."""
    can = sys.modules.get("can")
    return (ValueError, OSError) + ((can.CanError,) if can is not None else ())
