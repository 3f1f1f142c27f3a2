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
import queue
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
    """The stages of one run, drawn on stderr while it runs (a no-op when off).

    Only the thread of this object draws: the run's thread, where a Ctrl-C interrupts
    whatever it is doing, only posts the stages (``SimpleQueue.put``, safe anywhere),
    so a signal can never leave tqdm half-drawn or one of its locks held."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._stages: queue.SimpleQueue = queue.SimpleQueue()  # then None: the end
        self._thread: threading.Thread | None = None

    def stage(self, name: str, probe: Probe | None = None, total: int | None = None) -> None:
        """The run enters stage ``name``; ``probe`` says how far it has got (of
        ``total``, if known). Without a probe the bar shows the time spent in it."""
        if not self.enabled:
            return
        self._stages.put((name, probe, total))
        if self._thread is None:
            self._thread = threading.Thread(target=self._draw, name="progress", daemon=True)
            self._thread.start()

    def close(self) -> None:
        """The run is over (or interrupted, anywhere): the bar is erased on return."""
        self._stages.put(None)
        if self._thread is not None and self._thread.is_alive():
            self._thread.join()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _draw(self) -> None:
        """Open a bar per stage; between stages, probe and redraw, waiting after each
        probe a hundred times the time this thread spent on it (at least
        ``INTERVAL_S``; its own time, not the wait for the interpreter lock)."""
        bar, probe, wait = None, None, INTERVAL_S
        while True:
            try:
                stage = self._stages.get(timeout=wait)
            except queue.Empty:
                pass
            else:
                if bar is not None:
                    bar.close()
                if stage is None:
                    return
                bar, probe = _bar(*stage), stage[1]
            began = time.thread_time()
            if probe is not None:
                try:
                    count, words = probe()
                except Exception:  # state caught mid-change: the next look will do
                    continue
                bar.n = count
                bar.set_postfix_str(words, refresh=False)
            bar.refresh()
            wait = max(INTERVAL_S, (time.thread_time() - began) / PROBE_SHARE)


def _bar(name: str, probe: Probe | None, total: int | None) -> tqdm:
    """A stage's bar on stderr, erased when closed."""
    from tqdm import tqdm

    if probe is None:
        form = "{desc} [{elapsed}]"
    elif total is None:
        form = "{desc}: {n_fmt}{postfix} [{elapsed}]"  # tqdm puts ", " before a postfix
    else:
        form = "{desc}: |{bar:20}| {n_fmt}/{total_fmt}{postfix} [{elapsed}]"
    tqdm.monitor_interval = 0  # no monitor thread of tqdm's: the thread above redraws
    return tqdm(
        desc=name,
        total=total,
        bar_format=form,
        file=sys.stderr,
        leave=False,
        dynamic_ncols=True,
        mininterval=INTERVAL_S,
    )


#: a run with nobody watching
NO_PROGRESS = Progress(enabled=False)


def progress_for(args: argparse.Namespace) -> Progress:
    """The progress of a command's run: on unless ``--quiet`` or stderr is no terminal."""
    return Progress(enabled=not args.quiet and sys.stderr.isatty())
