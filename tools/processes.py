"""How commands and their child processes end.

A signal raises ``Stopped`` (a ``KeyboardInterrupt``) in the main thread, so files
written atomically stay as they were and recorders leave a partial file; the exit
status is 128 + the signal's number, as a shell reports a process the signal ended
(130 for Ctrl-C, 143 for SIGTERM). Children (rehearsal programs, sweep workers) ask the
kernel to end them with their parent, however it ends.
"""

from __future__ import annotations

import contextlib
import ctypes
import signal
import sys
import threading
from collections.abc import Iterator

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Ask the kernel to send this process SIGTERM when its parent dies (Linux's
    parent-death signal), even if the parent is SIGKILLed. Call it in the child: between
    fork and exec (``preexec_fn``) or first thing in a pool worker."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


class Stopped(KeyboardInterrupt):
    """A command stopped by a signal."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def exit_status(interrupt: KeyboardInterrupt) -> int:
    """128 + the signal that stopped the command (a plain Ctrl-C: SIGINT)."""
    return 128 + getattr(interrupt, "signum", signal.SIGINT)


def _stop(signum: int, _frame: object) -> None:
    raise Stopped(signum)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """SIGINT (even where a shell started the job with it ignored) and SIGTERM raise
    ``Stopped`` while inside; the previous handlers are back afterwards (``main`` may
    run inside a test)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    numbers = (signal.SIGINT, signal.SIGTERM)
    previous = {number: signal.signal(number, _stop) for number in numbers}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
