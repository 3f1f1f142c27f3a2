"""Sweeps on a Dask cluster, checked before any trial is submitted: a worker that cannot
run this code (a task it cannot unpickle takes it down silently, and the sweep would
wait at 0 % for ever), a worker running other code, a scheduler with no worker, and
``--dask local --workers N`` really starting N workers."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time

import pytest

import wsan_nav.tools.cluster as cluster
import wsan_nav.tools.sweep as sweep
from tests.test_sweep import _one_line_error, _status, _tiny
from wsan_nav.tools.experiments import fig4

distributed = pytest.importorskip("distributed")

pytestmark = pytest.mark.timeout(180)  # the code before these checks waited for ever

# a worker's Python as a machine without this package has it (no nanny: the worker
# is this process, so what the prelude did holds for the trials' process too)
WITHOUT_PACKAGE = "import sys; sys.modules['wsan_nav'] = None"
OTHER_CODE = "import wsan_nav.tools.sweep as s; s.code_id = lambda: 'f00dcafe'"


@pytest.fixture
def scheduler():
    """A scheduler in this process with no worker of its own, on TCP (other processes'
    workers join it)."""
    with distributed.LocalCluster(
        n_workers=0, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=":0"
    ) as local:
        yield local.scheduler_address


def _worker(address: str, prelude: str) -> tuple[subprocess.Popen, str]:
    """A ``dask worker`` process that runs ``prelude`` first; it and its address, once
    it has joined the scheduler."""
    with distributed.Client(address) as client:
        before = set(client.scheduler_info(n_workers=-1)["workers"])
        process = subprocess.Popen(
            [
                sys.executable,
                "-c",
                f"{prelude}; from distributed.cli.dask_worker import main; main()",
                address,
                "--no-nanny",
                "--nthreads",
                "1",
                "--no-dashboard",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and process.poll() is None:
            joined = set(client.scheduler_info(n_workers=-1)["workers"]) - before
            if joined:
                return process, joined.pop()
            time.sleep(0.2)
    process.kill()
    raise AssertionError("the worker did not join")


@pytest.mark.parametrize(
    "prelude, problem",
    [
        (WITHOUT_PACKAGE, "cannot run wsan-nav's fig4 trials (ModuleNotFoundError"),
        (OTHER_CODE, "runs other code (f00dcafe; this is "),
    ],
)
def test_a_worker_that_cannot_run_this_code_is_named_before_any_trial(
    tmp_path, capsys, scheduler, prelude, problem
):
    worker, address = _worker(scheduler, prelude)
    try:
        out = tmp_path / "out"
        message = _one_line_error(*_status(_tiny("fig4", out, "--dask", scheduler), capsys))
        # the worker is still there: nothing it could not run was sent to it
        alive = worker.poll() is None
    finally:
        worker.kill()
        worker.wait()
    assert message.startswith(f"wsan sweep: error: --dask: worker {address} {problem}"), message
    assert "install this code there" in message
    assert alive
    assert not (out / "results.csv").exists()


def test_a_scheduler_that_cannot_unpickle_the_trials_is_named(tmp_path, capsys):
    """It would fail the first trial with a RuntimeError of many lines (a traceback)."""
    scheduler_file = tmp_path / "scheduler.json"
    scheduler = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"{WITHOUT_PACKAGE}; from distributed.cli.dask_scheduler import main; main()",
            *("--host", "127.0.0.1", "--port", "0", "--no-dashboard"),
            *("--scheduler-file", str(scheduler_file)),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        address = _address(scheduler_file)
        out = tmp_path / "out"
        message = _one_line_error(*_status(_tiny("fig4", out, "--dask", address), capsys))
    finally:
        scheduler.kill()
        scheduler.wait()
    assert message.startswith(
        f"wsan sweep: error: --dask: the scheduler at {address} cannot unpickle wsan-nav's "
        "fig4 trials (ModuleNotFoundError"
    ), message
    assert not (out / "results.csv").exists()


def _address(scheduler_file, timeout_s: float = 60.0) -> str:
    """The address a starting scheduler writes into its file (whole: it may be half)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError, ValueError, KeyError):
            return json.loads(scheduler_file.read_text())["address"]
        time.sleep(0.1)
    raise AssertionError("the scheduler did not start")


def test_a_scheduler_without_workers_is_a_one_line_error(tmp_path, capsys, scheduler, monkeypatch):
    monkeypatch.setattr(cluster, "WAIT_S", 1.0)
    out = tmp_path / "out"
    message = _one_line_error(*_status(_tiny("fig4", out, "--dask", scheduler), capsys))
    assert message == (
        f"wsan sweep: error: --dask: the scheduler at {scheduler} has no workers after 1 s: "
        f"start them with 'dask worker {scheduler} --nthreads 1'"
    )
    assert not (out / "results.csv").exists()


def test_dask_local_starts_as_many_workers_as_asked(tmp_path, capsys):
    status, stderr = _status(_tiny("fig4", tmp_path, "--dask", "local", "--workers", "3"), capsys)
    assert status == 0, stderr
    assert "wsan sweep: on 3 Dask workers (3 threads) at tcp://127.0.0.1:" in stderr, stderr


def test_workers_chores_are_spaced_out_while_a_sweep_runs_and_restored_after(tmp_path):
    """Each chore of a worker's event loop takes the GIL from the trial (tools/cluster.py
    _CHORES); a cluster that outlives the sweep gets them back as they were."""
    with distributed.LocalCluster(
        n_workers=1, processes=False, threads_per_worker=1, dashboard_address=":0"
    ) as local:
        (worker,) = local.workers.values()
        chores = worker.periodic_callbacks

        def state():
            return {
                name: (chores[name].callback_time, chores[name].is_running())
                for name in ("profile", "tick", "memory_monitor")
            }

        before = state()
        assert before["tick"] == (20, True) and before["profile"][1], before
        with cluster.dask_executor(local.scheduler_address, None, "fig4") as (executor, _):
            during = state()
            trials = fig4.plan((8.0,), trials=1, series=("1-10",))
            run = sweep.run_sweep(trials, tmp_path, executor=executor, progress=False)
        assert state() == before
    assert during["profile"][1] is False
    assert during["tick"][0] == during["memory_monitor"][0] == 1000
    assert len(run) == 1


def test_a_local_cluster_logs_nothing_as_it_closes():
    """dask/distributed#7105 and the like: as a local cluster closes, its processes
    logged tracebacks (a heartbeat in flight: CI, the README's --dask local example;
    CommClosedError after Ctrl-C) and warnings. Its workers, its nannies and the sweep's
    process log nothing more, even if some of them cannot be reached."""
    import logging

    from wsan_nav.tools.cluster import _hush_closing, _log_nothing

    class Client:
        runs: list = []

        def run(self, function, nanny=False, on_error="raise"):
            self.runs.append((function, nanny, on_error))
            if nanny:
                raise OSError("a nanny already gone")

    before = logging.root.manager.disable
    try:
        _hush_closing(Client())
        assert Client.runs == [(_log_nothing, False, "ignore"), (_log_nothing, True, "ignore")]
        assert not logging.getLogger("distributed.worker").isEnabledFor(logging.CRITICAL)
    finally:
        logging.disable(before)
