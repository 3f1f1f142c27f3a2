"""Child processes that never outlive the command that started them."""

from __future__ import annotations

import ctypes
import signal
import sys

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Ask the kernel to send this process SIGTERM when its parent dies (Linux's
    parent-death signal), even if the parent is SIGKILLed. Call it in the child: between
    fork and exec (``preexec_fn``) or first thing in a pool worker."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
