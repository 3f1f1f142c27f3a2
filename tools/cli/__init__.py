"""The ``wsan`` command line: one subcommand per module, like cantools' CLI."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Iterator, Sequence

import can

from wsan_nav.tools.cli import bench, hil, levels, navigate, node, plant, sweep, trace, ugv
from wsan_nav.ugv.plant.deployment import DeploymentError

SUBCOMMANDS = (levels, navigate, trace, bench, sweep, hil, node, plant, ugv)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``wsan`` and all its subcommands."""
    parser = _Parser(prog="wsan", description=__doc__)
    subparsers = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in SUBCOMMANDS:
        module.add_subparser(subparsers)
    return parser


def _interrupt(*_: object) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def _signals_interrupt() -> Iterator[None]:
    """SIGTERM (and SIGINT, even where a shell started the job with it ignored) raise
    ``KeyboardInterrupt``, so that a stopped run takes the one clean path: files
    written atomically are left as they were, recorders leave a partial file. The
    previous handlers are back afterwards (``main`` may run inside a test)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    numbers = (signal.SIGINT, signal.SIGTERM)
    previous = {number: signal.signal(number, _interrupt) for number in numbers}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``wsan`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with _signals_interrupt():
            return args.func(args)
    except (DeploymentError, ValueError, OSError, can.CanError) as error:
        print(f"wsan {args.command}: error: {error}".replace("\n", " "), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"wsan {args.command}: interrupted", file=sys.stderr)
        return 130
