"""Sweeps on a Dask cluster: connect, check every worker, hand ``run_sweep`` an executor.

A Dask worker runs the trials with whatever code its own Python has installed, and a
task it cannot unpickle (no ``wsan_nav`` there) takes the worker down without a word
to the client: the sweep then waits at 0 % for ever. The scheduler unpickles the tasks
too, and one that cannot fails the first trial with a RuntimeError of many lines. So
before any trial is submitted, the scheduler and each worker run a small function of
this package (``client.run``, which answers even for a worker that cannot unpickle it)
that reports its code: one that cannot, or a worker that runs another commit, is named
in a one-line error; a scheduler without workers is too, after ``WAIT_S``. Errors are
``ValueError("--dask: ...")``, the CLI's one-line refusals.

This module imports ``distributed`` only when a sweep connects, and nothing heavy at
import: workers import it to run the check.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
from collections.abc import Iterator
from concurrent.futures import Executor
from dataclasses import dataclass

#: seconds a scheduler may have no worker before the sweep gives up (workers started
#: with the sweep need a few to join)
WAIT_S = 30.0
_INSTALL = "pip install '.[dask]' from a checkout of it, in the Python that runs it"


@dataclass(frozen=True)
class Cluster:
    """The cluster a sweep runs on: its scheduler, and each checked worker's threads."""

    scheduler: str
    threads: dict[str, int]

    def __str__(self) -> str:
        workers, threads = len(self.threads), sum(self.threads.values())
        return (
            f"{workers} Dask worker{'s' * (workers != 1)} "
            f"({threads} thread{'s' * (threads != 1)}) at {self.scheduler}"
        )


@contextlib.contextmanager
def dask_executor(
    address: str, workers: int | None, experiment: str, allow_other_code: bool = False
) -> Iterator[tuple[Executor, Cluster]]:
    """An executor on the scheduler at ``address``, or on a cluster of ``workers`` (2)
    single-threaded processes on this machine for ``"local"``, once every worker has
    passed ``check_workers``. Meanwhile the workers' chores are spaced out (``_CHORES``);
    at the end they are restored, and the client (and a local cluster) closed."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ValueError(
            "--dask needs the 'distributed' package: pip install 'wsan-nav[dask]'"
        ) from None
    with contextlib.ExitStack() as stack:
        for name in _DASK_LOGGERS:  # for good (reports may come after the client closed);
            logging.getLogger(name).addFilter(_QUIET)  # added twice, a filter is there once
        cluster, expected = None, 1
        if address == "local":
            expected = workers or 2
            stack.callback(logging.disable, logging.root.manager.disable)  # once it is closed
            with _sigint_ignored():
                cluster = LocalCluster(processes=True, n_workers=expected, threads_per_worker=1)
            stack.callback(cluster.close)
        client = Client(cluster or address)
        stack.callback(client.close)
        if cluster is not None:  # (first: its end is the sweep's, and says nothing more)
            stack.callback(_hush_closing, client)
        checked = check_workers(client, experiment, allow_other_code, expected)
        client.run(_quieten, on_error="ignore")
        if cluster is None:  # (a local cluster ends with the sweep)
            stack.callback(_restore_workers, client)
        yield client.get_executor(), checked


def check_workers(
    client, experiment: str, allow_other_code: bool = False, at_least: int = 1
) -> Cluster:
    """The cluster, once its scheduler can unpickle ``experiment``'s trials, ``at_least``
    workers have joined (ValueError after ``WAIT_S``), and each of them can run the
    trials with this code (ValueError naming one that cannot, or that runs other code,
    unless ``allow_other_code``)."""
    from wsan_nav.tools.sweep import code_id

    address, ours = client.scheduler.address, code_id()
    try:  # it unpickles the tasks (RuntimeError, many lines, at the first trial)
        client.run_on_scheduler(_worker_code, experiment)
    except Exception as error:
        raise ValueError(
            f"--dask: the scheduler at {address} cannot unpickle wsan-nav's {experiment} "
            f"trials ({_reason(error)}): install this code there ({ours}: {_INSTALL})"
        ) from None
    try:
        client.wait_for_workers(at_least, timeout=WAIT_S)
    except (TimeoutError, asyncio.TimeoutError):
        joined = len(client.scheduler_info(n_workers=-1)["workers"])
        raise ValueError(
            f"--dask: the scheduler at {address} has {joined or 'no'} "
            f"worker{'s' * (joined != 1)} after {WAIT_S:g} s"
            + (f" (wanted {at_least})" if joined else "")
            + f": start them with 'dask worker {address} --nthreads 1'"
        ) from None
    codes = client.run(_worker_code, experiment, on_error="return")
    failed = {worker: code for worker, code in codes.items() if isinstance(code, BaseException)}
    if failed:
        worker, error = next(iter(failed.items()))
        raise ValueError(
            f"--dask: worker {worker}{_more(failed)} cannot run wsan-nav's {experiment} "
            f"trials ({_reason(error)}): install this code there ({ours}: {_INSTALL})"
        )
    other = {worker: code for worker, code in codes.items() if code != ours}
    if other and not allow_other_code:
        worker, code = next(iter(other.items()))
        raise ValueError(
            f"--dask: worker {worker}{_more(other)} runs other code ({code}; this is "
            f"{ours}): install this code there ({_INSTALL}), or allow other code "
            "(--allow-other-code)"
        )
    info = client.scheduler_info(n_workers=-1)["workers"]
    threads = {worker: info[worker]["nthreads"] for worker in codes if worker in info}
    return Cluster(address, threads)


def _worker_code(experiment: str) -> str:
    """Run on the scheduler and on each worker: import what a trial of ``experiment``
    runs on, and return the code a worker's rows would carry. It is pickled by
    reference, so a process without this package fails to unpickle it: that failure is
    the answer."""
    from wsan_nav.tools.experiments import experiment as experiment_module
    from wsan_nav.tools.sweep import code_id

    experiment_module(experiment)
    return code_id()


#: a worker's periodic chores while it runs trials: ms between two (None: stopped).
#: Each wakes the worker's event-loop thread, which takes the GIL from the trial's, and
#: with distributed's defaults (a profile sample every 10 ms, a tick every 20 ms, a
#: memory check every 100 ms) a trial was switched out 12 times as often as in a
#: process of its own, and on a busy machine each switch waits for a core: 36 trials of
#: fig5 took 21.5 s for 15.1 s of CPU (6.2 s waiting for one), 14.6 s for 14.1 at these
_CHORES = {"profile": None, "tick": 1000, "memory_monitor": 1000}


def _quieten(dask_worker) -> None:
    """Run on each worker (by ``client.run``, in its event loop): space out its chores,
    keeping their settings to restore."""
    saved = getattr(dask_worker, "_wsan_chores", None)
    if saved is not None:  # another sweep's, still running
        return
    dask_worker._wsan_chores = saved = {}
    for name, ms in _CHORES.items():
        callback = dask_worker.periodic_callbacks.get(name)
        if callback is not None:
            saved[name] = (callback.callback_time, callback.is_running())
            if ms is None:
                callback.stop()
            else:
                callback.callback_time = ms


def _restore(dask_worker) -> None:
    """Run on each worker at the end: its chores as they were."""
    for name, (ms, running) in (getattr(dask_worker, "_wsan_chores", None) or {}).items():
        callback = dask_worker.periodic_callbacks.get(name)
        if callback is not None:
            callback.callback_time = ms
            if running and not callback.is_running():
                callback.start()
    dask_worker._wsan_chores = None


def _restore_workers(client) -> None:
    """The cluster outlives the sweep: give its workers their chores back (a worker
    that is gone, or a scheduler, is left as it is)."""
    with contextlib.suppress(Exception):
        client.run(_restore, on_error="ignore")


def _more(workers: dict) -> str:
    return f" (and {len(workers) - 1} more)" if len(workers) > 1 else ""


def _reason(error: BaseException) -> str:
    """The error on one line (distributed wraps one it met before the function ran, an
    unpickling failure, in a plain Exception whose text is the original's repr)."""
    text = str(error) if type(error) is Exception else f"{type(error).__name__}: {error}"
    text = text.replace("\n", " ")
    return text if len(text) <= 200 else text[:200] + "..."


_DASK_LOGGERS = ("tornado.application", "distributed.client", "distributed.scheduler")


class _CancelledByUs(logging.Filter):
    """At Ctrl-C the sweep cancels its futures, and distributed reports each one it was
    gathering as an error (a traceback from tornado's callback, "Couldn't gather keys"):
    they are the sweep's own doing, and its one line says what happened."""

    def filter(self, record: logging.LogRecord) -> bool:
        error = record.exc_info[1] if record.exc_info else None
        if type(error).__name__ in ("FutureCancelledError", "CancelledError"):
            return False
        return not record.getMessage().startswith("Couldn't gather")


_QUIET = _CancelledByUs()


def _hush_closing(client) -> None:
    """A local cluster is the sweep's own, and so is its end (at Ctrl-C, trials still
    running): whatever its processes log as they close is about that end, which the
    sweep's one line reports. They logged tracebacks of it (a heartbeat or a result on
    its way to a scheduler already gone: CommClosedError, dask/distributed#7105; a
    nanny unregistering its worker) and warnings (each running trial's task cancelled,
    a worker killed after 4 s). So every process of it logs nothing more: its workers,
    its nannies, and this one (the scheduler's and the client's) until it is closed.
    Best effort: a process that cannot be reached is quiet already."""
    for nanny in (False, True):
        with contextlib.suppress(Exception):
            client.run(_log_nothing, nanny=nanny, on_error="ignore")
    _log_nothing()


def _log_nothing() -> None:
    """Run on each worker and nanny of a local cluster as the sweep ends (``client.run``),
    and in the sweep's process."""
    logging.disable(logging.CRITICAL)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Processes started meanwhile ignore SIGINT (Python keeps an inherited SIG_IGN): at
    Ctrl-C, the terminal signals every process of the sweep, and only the sweep acts."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
