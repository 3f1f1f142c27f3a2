"""Progress of a long single run on stderr (``wsan navigate``, ``levels``, ``dbc export``).

A run names its stages as it enters them (``stage``), each with a probe: a function
that reads how far the run has got from the run's own state (nodes with a level, the
UGV's steps, the emulated clock) and changes nothing. A thread of this module calls
the probe and redraws the bar a few times a second; the run never calls into the bar
per frame or per step, and never waits for it, so its results and traces are the same
with progress on or off (``tests/test_progress.py``) and a delivery costs what it did.
The thread spends at most about 1% of the run's time on probes: a probe that takes
longer (a count over 20,000 nodes) is called less often.

Shown only where someone watches: off when stderr is not a terminal, or with
``--quiet``. The bar is erased when the run ends, leaving the output as it was.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tqdm import tqdm

#: how far a stage has got: a count, and a few words after it ("12000 ms emulated")
Probe = Callable[[], tuple[int, str]]

INTERVAL_S = 0.25  # the most often a bar is redrawn
PROBE_SHARE = 0.01  # the most of the run's time the probes may take


def add_quiet_option(parser: argparse.ArgumentParser) -> None:
    """``--quiet``: no progress on stderr (it is off anyway when stderr is no terminal)."""
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar on stderr")


class Progress:
    """The stages of one run, drawn on stderr while it runs (a no-op when off)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._lock = threading.Lock()
        self._bar: tqdm | None = None
        self._probe: Probe | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def stage(self, name: str, probe: Probe | None = None, total: int | None = None) -> None:
        """The run enters stage ``name``; ``probe`` says how far it has got (of
        ``total``, if known). Without a probe the bar shows the time spent in it."""
        if not self.enabled:
            return
        from tqdm import tqdm

        if probe is None:
            form = "{desc} [{elapsed}]"
        elif total is None:
            form = "{desc}: {n_fmt}{postfix} [{elapsed}]"  # tqdm puts ", " before a postfix
        else:
            form = "{desc}: |{bar:20}| {n_fmt}/{total_fmt}{postfix} [{elapsed}]"
        with self._lock:
            self._close_bar()
            self._bar = tqdm(
                desc=name,
                total=total,
                bar_format=form,
                file=sys.stderr,
                leave=False,
                dynamic_ncols=True,
                mininterval=INTERVAL_S,
            )
            self._probe = probe
        if self._thread is None:
            self._thread = threading.Thread(target=self._redraw, name="progress", daemon=True)
            self._thread.start()

    def close(self) -> None:
        """The run is over: stop redrawing and erase the bar."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        with self._lock:
            self._close_bar()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _close_bar(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def _redraw(self) -> None:
        """Probe and redraw, waiting after each probe a hundred times the time this
        thread spent on it (at least ``INTERVAL_S``; its own time: not the wait for
        the interpreter lock, which the run holds meanwhile)."""
        wait = INTERVAL_S
        while not self._stop.wait(wait):
            began = time.thread_time()
            with self._lock:
                if self._bar is None:
                    continue
                if self._probe is not None:
                    try:
                        count, words = self._probe()
                    except Exception:  # state caught mid-change: the next look will do
                        continue
                    self._bar.n = count
                    self._bar.set_postfix_str(words, refresh=False)
                self._bar.refresh()
            wait = max(INTERVAL_S, (time.thread_time() - began) / PROBE_SHARE)


#: a run with nobody watching
NO_PROGRESS = Progress(enabled=False)


def progress_for(args: argparse.Namespace) -> Progress:
    """The progress of a command's run: on unless ``--quiet`` or stderr is no terminal."""
    return Progress(enabled=not args.quiet and sys.stderr.isatty())
