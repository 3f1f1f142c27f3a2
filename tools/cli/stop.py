"""Stopping a command: Ctrl-C and SIGTERM take one clean path.

A signal raises ``Stopped`` (a ``KeyboardInterrupt``) in the main thread, so files
written atomically stay as they were and recorders leave a partial file; the exit
status is 128 + the signal's number, as a shell reports a process the signal ended
(130 for Ctrl-C, 143 for SIGTERM).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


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
