"""Sweeps end to end: CSV, summary, PNG; resume; executors; the baseline; and the
hostile cases: stopped mid-run, two at once, the wrong folder, bad values, other code."""

from __future__ import annotations

import csv
import ctypes
import importlib.metadata
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import time
from decimal import Decimal, localcontext
from pathlib import Path

import pytest

import wsan_nav.tools.sweep as sweep
from tests.conftest import alive, children, wsan
from wsan_nav.tools.cli import main
from wsan_nav.tools.experiments import faults, fig4, fig5
from wsan_nav.tools.experiments.planning import wilson
from wsan_nav.tools.files import read_json
from wsan_nav.tools.provenance import commit

CLI = [sys.executable, "-m", "wsan_nav.tools.cli"]
# fig4 at every density, 100 trials each: minutes of work, to be stopped after a few rows
LONG_FIG4 = ["sweep", "fig4", "--trials", "100", "--delays", "1-10", "--workers", "2"]
LONG_FIG4 += ["--no-progress"]
INTERRUPTED = re.compile(
    r"^wsan sweep: interrupted; (\d+) of 1000 trials saved, rerun the same command to resume$"
)
TINY = {  # the smallest sweep of each experiment: one trial
    "fig4": ["--densities", "8", "--delays", "1-10"],
    "fig5": ["--densities", "8", "--listeners", "8", "--no-baseline"],
    "faults": ["--losses", "0", "--fails", "0", "--attacks", "none", "--modes", "paper"],
}


def _rows(path):
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _but_wall(rows):
    return {row["key"]: {k: v for k, v in row.items() if k != "wall_s"} for row in rows}


def _tiny(experiment, out, *extra):
    return ["sweep", experiment, "--trials", "1", "--out", str(out), "--no-progress"] + [
        *TINY[experiment],
        *extra,
    ]


def _status(args, capsys) -> tuple[int, str]:
    """``wsan ARGS`` in this process: its exit status and its stderr."""
    capsys.readouterr()  # what came before
    try:
        status = main(args)
    except SystemExit as exit:  # argparse
        status = exit.code
    return status, capsys.readouterr().err


def _one_line_error(status, stderr) -> str:
    assert status == 2 and "Traceback" not in stderr, stderr
    assert len(stderr.strip().splitlines()) == 1, stderr
    return stderr.strip()


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _started(process, out, rows=1, timeout=120.0) -> set[int]:
    """Wait for ``rows`` rows in ``out``'s results.csv; the pids of the process's workers."""
    results, deadline = out / "results.csv", time.monotonic() + timeout
    while time.monotonic() < deadline and process.poll() is None:
        if results.exists() and len(results.read_bytes().splitlines()) > rows:
            return children(process.pid)
        time.sleep(0.05)
    process.kill()
    raise AssertionError(f"no row within {timeout:.0f} s: {process.communicate()[1]}")


def _survivors(pids, within_s=5.0) -> list[int]:
    deadline = time.monotonic() + within_s
    while any(alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return [pid for pid in pids if alive(pid)]


@pytest.mark.parametrize("experiment", ["fig4", "fig5"])
def test_tiny_sweep_end_to_end(tmp_path, experiment, capsys):
    out = tmp_path / experiment
    args = [
        "sweep",
        experiment,
        "--densities",
        "6,12",
        "--trials",
        "2",
        "--out",
        str(out),
        "--no-progress",
        "--workers",
        "2",
    ]
    if experiment == "fig5":
        args += ["--listeners", "4,16"]
    else:
        args += ["--delays", "1-10"]
    assert main(args) == 0
    rows = _rows(out / "results.csv")
    expected = 4 if experiment == "fig4" else 2 * 2 * 2 + 2 * 2 * 2  # + the two baselines
    assert len(rows) == expected and len({r["key"] for r in rows}) == expected
    assert (out / f"{experiment}.png").read_bytes()[:4] == b"\x89PNG"
    summary = _rows(out / "summary.csv")
    assert summary and (out / "summary.md").read_text().startswith(f"# {experiment}")
    if experiment == "fig4":
        assert all(r["levels_match_bfs"] == "True" for r in rows)
        assert [float(s["density"]) for s in summary] == [6.0, 12.0]
    else:
        triplet = [r for r in rows if r["beacon"] == "triplet"]
        assert all(r["reached"] == "True" and r["lemma1_violations"] == "0" for r in triplet)
        shares = [
            float(s["p_i"]) for s in summary if s["beacon"] == "triplet" and s["listeners"] == "4"
        ]
        assert sum(shares) == pytest.approx(1.0)
        assert "| beacon |" in capsys.readouterr().out


def test_resume_reruns_only_the_trial_of_a_torn_last_line(tmp_path, monkeypatch):
    trials = fig4.plan((8.0, 10.0), trials=2, series=("1-10",))
    sweep.run_sweep(trials, tmp_path, progress=False)
    path = tmp_path / "results.csv"
    before = _rows(path)
    text = path.read_text()
    path.write_text(text[: text.rstrip().rfind(",")])  # torn in the last row's last value
    ran = []
    real = sweep.run_trial
    monkeypatch.setattr(sweep, "run_trial", lambda trial: ran.append(trial.key) or real(trial))
    rows = sweep.run_sweep(trials, tmp_path, progress=False)
    assert ran == [before[-1]["key"]]
    assert _but_wall(rows) == _but_wall(_rows(path)) == _but_wall(before)
    ran.clear()
    sweep.run_sweep(trials, tmp_path, progress=False)
    assert ran == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize(
    "number, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGKILL, -9)]
)
def test_a_stopped_parallel_sweep_leaves_no_worker_and_a_whole_csv(tmp_path, number, status):
    """SIGINT goes to the whole process group, as Ctrl-C in a terminal sends it."""
    out = tmp_path / "fig4"
    process = subprocess.Popen(
        [*CLI, *LONG_FIG4, "--out", str(out)],
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        workers = _started(process, out)
        if number == signal.SIGINT:
            os.killpg(process.pid, number)
        else:
            process.send_signal(number)
        _, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert len(workers) == 2
    assert _survivors(workers) == []
    assert process.returncode == status, stderr
    rows = _rows(out / "results.csv")
    if number != signal.SIGKILL:
        saved = INTERRUPTED.match(stderr.strip())
        assert saved and int(saved[1]) == len(rows), stderr
        assert (out / "results.csv").read_bytes().endswith(b"\n")
        assert all(None not in row.values() and None not in row for row in rows)
    run = read_json(out / "manifest.json")["runs"][-1]
    if number == signal.SIGKILL:
        assert run["status"] == "started" and run["finished"] is None
    else:
        assert run["status"] == "interrupted" and run["rows_added"] == len(rows)
    # a rerun resumes: the rows kept, none twice, the plan completed
    assert main([*_tiny("fig4", out), "--densities", "6", "--trials", "3"]) == 0
    again = _rows(out / "results.csv")
    keys = [row["key"] for row in again]
    assert len(set(keys)) == len(keys)
    assert {trial.key for trial in fig4.plan((6.0,), trials=3, series=("1-10",))} <= set(keys)
    assert _but_wall(rows).items() <= _but_wall(again).items()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_on_a_local_dask_sweep_leaves_no_worker_and_no_traceback(tmp_path):
    pytest.importorskip("distributed")
    out = tmp_path / "fig4"
    args = [word for word in LONG_FIG4 if word not in ("--workers", "2")]
    process = subprocess.Popen(
        [*CLI, *args, "--dask", "local", "--out", str(out)],
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        family = _started(process, out, timeout=180)
        family |= {pid for child in family for pid in children(child)}  # nannies' workers
        os.killpg(process.pid, signal.SIGINT)
        _, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == 130, stderr
    # the sweep's two lines, and nothing of distributed's (the cluster's end is the sweep's)
    lines = stderr.strip().splitlines()
    assert len(lines) == 2, stderr
    started, interrupted = lines
    assert started.startswith("wsan sweep: on 2 Dask workers (2 threads) at tcp://"), stderr
    assert INTERRUPTED.match(interrupted), stderr
    assert _survivors(family, within_s=10) == []


def test_a_second_sweep_into_the_same_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "fig4"
    first = subprocess.Popen(
        [*CLI, *LONG_FIG4, "--out", str(out)], stderr=subprocess.PIPE, text=True
    )
    try:
        _started(first, out)
        status, stderr = _status(_tiny("fig4", out), capsys)
        rows = _rows(out / "results.csv")
    finally:
        first.terminate()
        first.communicate(timeout=60)
    message = _one_line_error(status, stderr)
    assert f"--out {out}: another sweep (pid {first.pid}) is writing there" in message
    assert len({row["key"] for row in rows}) == len(rows)


def test_a_folder_of_another_experiment_or_version_is_refused(tmp_path, capsys):
    out = tmp_path / "fig4"
    assert main(_tiny("fig4", out)) == 0
    before = _files(out)
    message = _one_line_error(*_status(_tiny("fig5", out), capsys))
    assert message == f"wsan sweep: error: --out {out}: holds a fig4 sweep, not fig5"
    (out / "manifest.json").unlink()  # the CSV's columns tell the experiment too
    assert "holds a fig4 sweep, not fig5" in _one_line_error(*_status(_tiny("fig5", out), capsys))
    # a results.csv of an older version (no commit column) is not resumed either
    rows = _rows(out / "results.csv")
    with (out / "results.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, [name for name in rows[0] if name != "commit"])
        writer.writeheader()
        writer.writerows([{k: v for k, v in row.items() if k != "commit"} for row in rows])
    message = _one_line_error(*_status(_tiny("fig4", out), capsys))
    assert "not those of a fig4 sweep of this version (missing: commit" in message
    assert set(_files(out)) == set(before) - {"manifest.json"}


@pytest.mark.parametrize(
    "experiment, args, message",
    [
        ("fig4", ["--trials", "0"], "--trials must be at least 1"),
        ("fig4", ["--densities", "a,b"], "--densities: expected numbers"),
        ("fig4", ["--densities", "-1"], "--densities must be finite and > 0, got -1.0"),
        ("fig4", ["--densities", "0,8"], "densities must be finite and > 0, got 0.0"),
        ("fig4", ["--densities", "nan"], "densities must be finite and > 0, got nan"),
        ("fig5", ["--densities", "8,inf"], "densities must be finite and > 0, got inf"),
        ("fig4", ["--seed", "-1"], "--seed: seeds -1..-1 must lie in 0..4294967295"),
        ("fig4", ["--seed", "4294967295", "--trials", "2"], "must lie in 0..4294967295"),
        ("fig4", ["--densities", "1e308"], "--densities: density must be"),
        ("fig4", ["--trials", "100000000"], "--trials: 100000000 per point make"),
        ("fig4", ["--workers", "1000"], "--workers must be 1..256"),
        ("fig4", ["--workers", "0"], "--workers must be 1..256"),
        ("fig5", ["--listeners", "2,8"], "--listeners must be integers 3..64"),
        ("fig5", ["--listeners", "65"], "--listeners must be integers 3..64, got 65"),
        ("faults", ["--losses", "1.5"], "--losses must be in [0, 1], got 1.5"),
        ("faults", ["--losses", "nan"], "losses must be in [0, 1], got nan"),
        ("faults", ["--fails", "-0.1"], "--fails must be in [0, 1], got -0.1"),
        ("faults", ["--densities", "inf"], "densities must be finite and > 0"),
        ("faults", ["--attacks", "sinkhole,worm"], "--attacks: unknown 'worm'"),
        ("faults", ["--modes", "paper,"], "--modes: unknown '': choose from paper,hardened,secure"),
        ("fig4", ["--dask", "no address"], "--dask: expected 'local' or an address"),
        ("fig4", ["--dask", "tcp://h:8786", "--workers", "2"], "--workers: a Dask cluster"),
    ],
)
def test_bad_values_are_refused_before_anything_is_made(
    tmp_path, capsys, experiment, args, message
):
    out = tmp_path / "new" / "out"
    status, stderr = _status(
        ["sweep", experiment, "--trials", "1", "--no-progress", "--out", str(out), *args], capsys
    )
    assert message in _one_line_error(status, stderr)
    assert list(tmp_path.iterdir()) == []


def test_an_unreachable_dask_scheduler_is_a_one_line_error(tmp_path, capsys):
    dask = pytest.importorskip("dask")
    # distributed's defaults first: a key set() creates is deleted again on exit, and
    # with it everything distributed put there when the sweep imported it
    pytest.importorskip("distributed")
    out = tmp_path / "out"
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        status, stderr = _status(_tiny("fig4", out, "--dask", "tcp://127.0.0.1:1"), capsys)
    _one_line_error(status, stderr)
    assert not out.exists()


def test_keys_name_everything_that_defines_a_trial():
    """A resume skips a trial by its key: two different trials must never share one."""
    close = fig4.plan((6.0, 6.0000001), trials=1, series=("1-10",))
    assert len({trial.key for trial in close}) == 2
    # at density 12, fig5's field and start come from the sparsest density planned
    sparse, dense = (
        {t.key for t in fig5.plan(densities, trials=1) if t.density == 12.0}
        for densities in ((6.0, 12.0), (8.0, 12.0))
    )
    assert sparse.isdisjoint(dense)


def test_rows_of_a_worker_running_other_code_are_refused(tmp_path, monkeypatch):
    real = sweep.run_trial
    monkeypatch.setattr(sweep, "run_trial", lambda trial: {**real(trial), "commit": "elsewhere"})
    with pytest.raises(sweep.SweepError, match="a worker runs other code [(]elsewhere; this is"):
        sweep.run_sweep(fig4.plan((8.0,), trials=1, series=("1-10",)), tmp_path, progress=False)
    assert _rows(tmp_path / "results.csv") == []
    assert read_json(tmp_path / "manifest.json")["runs"][0]["status"].startswith("failed: ")


def test_faults_sweep_runs_at_every_density_given(tmp_path):
    trials = faults.plan((0.0,), (0.0,), ("none",), ("paper",), 1, 0, (8.0, 10.0, 8.0))
    assert [trial.density for trial in trials] == [8.0, 10.0]
    rows = sweep.run_sweep(trials, tmp_path, progress=False)
    by_density = {float(row["density"]): row for row in rows}
    assert sorted(by_density) == [8.0, 10.0]
    # two fields of one seed: another r_c, another run
    assert by_density[8.0]["frames"] != by_density[10.0]["frames"]
    summary = sweep.summarize(rows)
    assert [row["density"] for row in summary] == [8.0, 10.0]


def test_manifest_rows_and_summary_trace_the_code(tmp_path, capsys):
    out = tmp_path / "fig4"
    args = _tiny("fig4", out)
    assert main(args) == 0
    manifest = read_json(out / "manifest.json")
    assert manifest["experiment"] == "fig4" and len(manifest["runs"]) == 1
    run = manifest["runs"][0]
    assert run["status"] == "finished" and run["rows_added"] == 1 and run["rows_before"] == 0
    assert run["provenance"]["commit"] == commit() and run["started"] <= run["finished"]
    command = run["provenance"]["command"]
    assert command[:3] == ["wsan", "sweep", "fig4"] and "--densities" in command
    rows = _rows(out / "results.csv")
    assert [row["commit"] for row in rows] == [sweep.code_id()]
    summary = (out / "summary.md").read_text()
    assert sweep.code_id() in summary and " ".join(command) in summary
    # rows of other code are not mixed in silently
    rows[0]["commit"] = "0" * 40
    with (out / "results.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    more = _tiny("fig4", out, "--trials", "2")  # seeds 0 and 1
    message = _one_line_error(*_status(more, capsys))
    assert f"--out {out}: rows of other code (1 by {'0' * 40}" in message
    assert "use a fresh folder" in message and "--allow-other-code" in message
    assert main([*more, "--allow-other-code"]) == 0
    assert [row["commit"] for row in _rows(out / "results.csv")] == ["0" * 40, sweep.code_id()]
    assert len(read_json(out / "manifest.json")["runs"]) == 2
    assert f"`{'0' * 40}` (1)" in (out / "summary.md").read_text()


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda text: text + "garbage\n", "results.csv line 3: 1 values, not 18"),
        (lambda text: text + text.splitlines(True)[1], "csv line 3: the trial of line 2 again"),
        (lambda text: text.replace(",fig4,", ",fig5,"), "results.csv line 2: not a fig4 row"),
        (lambda text: "\n" + text, "results.csv: its columns are not those of a fig4 sweep"),
        (lambda text: text + "x" * 200_000 + "\n", "results.csv: not CSV (field larger than"),
    ],
)
def test_a_damaged_results_csv_is_refused_and_left_alone(tmp_path, capsys, damage, message):
    out = tmp_path / "fig4"
    assert main(_tiny("fig4", out)) == 0
    path = out / "results.csv"
    path.write_text(damage(path.read_text()))
    before = _files(out)
    assert message in _one_line_error(*_status(_tiny("fig4", out), capsys))
    assert _files(out) == before


@pytest.mark.parametrize("content", ["", "key,experi"])
def test_an_empty_or_torn_header_starts_afresh(tmp_path, content):
    (tmp_path / "results.csv").write_text(content)
    rows = sweep.run_sweep(fig4.plan((8.0,), trials=1, series=("1-10",)), tmp_path, progress=False)
    assert len(rows) == 1 and _rows(tmp_path / "results.csv") == rows


@pytest.mark.parametrize(
    "document, message",
    [("{", "not JSON"), ('{"experiment": NaN}', "not JSON"), ("[]", "not a sweep manifest")],
)
def test_a_bad_manifest_is_a_one_line_error(tmp_path, capsys, document, message):
    (tmp_path / "manifest.json").write_text(document)
    assert message in _one_line_error(*_status(_tiny("fig4", tmp_path), capsys))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["manifest.json"]


def test_out_naming_a_file_or_under_one_is_refused(tmp_path, capsys):
    mine = tmp_path / "results"
    mine.write_text("mine")
    message = _one_line_error(*_status(_tiny("fig4", mine), capsys))
    assert message == f"wsan sweep: error: --out {mine}: is a file, not a folder"
    message = _one_line_error(*_status(_tiny("fig4", mine / "fig4"), capsys))
    assert (
        message == f"wsan sweep: error: --out {mine}/fig4: cannot make the folder (Not a directory)"
    )
    assert [p.name for p in tmp_path.iterdir()] == ["results"] and mine.read_text() == "mine"


def _as_a_user() -> None:
    """Root may write anywhere: without these two capabilities, its child may not."""
    if os.geteuid() == 0:
        libc = ctypes.CDLL(None, use_errno=True)
        for capability in (1, 2):  # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH
            libc.prctl(24, capability)  # PR_CAPBSET_DROP: gone after exec


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux capabilities")
def test_a_read_only_out_is_a_one_line_error(tmp_path):
    out = tmp_path / "fig4"
    assert main(_tiny("fig4", out)) == 0
    before = _files(out)
    try:
        for path in out.iterdir():
            path.chmod(0o444)
        for folder in (tmp_path, out):
            folder.chmod(0o555)
        result = wsan(*_tiny("fig4", out, "--seed", "1"), preexec_fn=_as_a_user)
        assert result.returncode == 2 and "Traceback" not in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1, result.stderr
        assert f"--out {out}: cannot write there (Permission denied)" in result.stderr
    finally:
        for folder in (tmp_path, out):
            folder.chmod(0o755)
    after = _files(out)
    del before["sweep.lock"], after["sweep.lock"]  # (the pid of the last one to lock it)
    assert after == before


@pytest.mark.parametrize("experiment", ["fig4", "fig5", "faults"])
def test_two_runs_of_the_same_trials_give_the_same_rows(tmp_path, experiment):
    """Here serially, then in a pool's worker processes: every column but wall_s."""
    args = {
        "fig4": ["--densities", "6,12", "--trials", "2"],
        "fig5": ["--densities", "6,10", "--listeners", "4", "--trials", "1"],
        # crashes, loss and a sinkhole against the hardened protocol
        "faults": ["--losses", "0.1", "--fails", "0.05", "--attacks", "sinkhole"]
        + ["--modes", "hardened", "--trials", "1"],
    }[experiment]
    here = ["sweep", experiment, *args, "--no-progress"]
    assert main([*here, "--out", str(tmp_path / "here")]) == 0
    pool = wsan(*here, "--workers", "2", "--out", str(tmp_path / "pool"))
    assert pool.returncode == 0, pool.stderr
    here_rows, pool_rows = (_rows(tmp_path / run / "results.csv") for run in ("here", "pool"))
    assert _reproducible(here_rows) == _reproducible(pool_rows)


_RACED = ("broadcasts", "messages_per_node", "messages_per_node_all", "messages_max")


def _reproducible(rows):
    """Every column but wall_s, and, of a row that says it is not reproducible (the
    threaded runtime's: the OS schedules its threads), all but the counts the race decides;
    its levels must still match BFS."""
    kept = _but_wall(rows)
    for row in kept.values():
        if row.get("reproducible") == "False":
            assert row["levels_match_bfs"] == "True", row
            for column in _RACED:
                row.pop(column)
    return kept


def test_a_dask_executor_runs_a_sweep(tmp_path):
    distributed = pytest.importorskip("distributed")
    trials = fig4.plan((10.0,), trials=2)
    with distributed.Client(
        processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None
    ) as client:
        rows = sweep.run_sweep(trials, tmp_path, executor=client.get_executor(), progress=False)
    assert sorted(r["key"] for r in rows) == sorted(t.key for t in trials)


def test_faults_sweep_end_to_end(tmp_path, capsys):
    out = tmp_path / "faults"
    assert (
        main(
            [
                "sweep",
                "faults",
                "--losses",
                "0,0.1",
                "--fails",
                "0",
                "--attacks",
                "none,sinkhole",
                "--modes",
                "paper,secure",
                "--trials",
                "1",
                "--seed",
                "4",  # (seed 0's secure runs take twice as long)
                "--workers",
                "2",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    rows = _rows(out / "results.csv")
    assert len(rows) == 2 * 2 * 2
    secure = [r for r in rows if r["mode"] == "secure"]
    assert all(r["reached"] == "True" and r["hijacked"] == "False" for r in secure)
    assert any(
        r["hijacked"] == "True" for r in rows if r["mode"] == "paper" and r["attack"] == "sinkhole"
    )
    assert (out / "faults.png").read_bytes()[:4] == b"\x89PNG"
    assert "| mode |" in capsys.readouterr().out


TOY_EXPERIMENT = '''
"""A toy experiment: its row is the seed squared."""
from dataclasses import dataclass
from typing import ClassVar

from wsan_nav.tools.experiments.planning import seeds

HELP, DEFAULT_DENSITIES, DEFAULT_TRIALS = "toy", (1.0,), 3
FIELDS = ["key", "experiment", "seed", "square", "commit"]


@dataclass(frozen=True)
class Trial:
    experiment: ClassVar[str] = "toy"
    seed: int

    @property
    def key(self):
        return f"toy|s={self.seed}"


def add_arguments(parser):
    pass


def plan_from_args(args):
    return [Trial(s) for s in seeds(args.trials, args.seed)]


def run(trial):
    return {"key": trial.key, "experiment": "toy", "seed": trial.seed, "square": trial.seed**2}


def summarize(rows):
    return [{"trials": len(rows), "sum": sum(int(row["square"]) for row in rows)}]


def plot(summary, plt):
    figure, axes = plt.subplots()
    axes.bar([0], [summary[0]["sum"]])
    return figure
'''


def test_a_finished_sweep_rerun_on_two_workers_adds_nothing_and_succeeds(tmp_path, capsys):
    out = tmp_path / "s"
    assert _status(_tiny("fig4", out), capsys)[0] == 0
    before = _rows(out / "results.csv")
    assert _status(_tiny("fig4", out, "--workers", "2"), capsys)[0] == 0
    assert _rows(out / "results.csv") == before
    assert read_json(out / "manifest.json")["runs"][-1]["rows_added"] == 0


@pytest.mark.parametrize(
    "runs", [[1], [{}], [{"provenance": {"version": 1, "commit": None, "command": [3]}}]]
)
def test_a_manifest_with_a_garbage_run_is_refused_before_anything_runs(tmp_path, capsys, runs):
    out = tmp_path / "s"
    out.mkdir()
    (out / "manifest.json").write_text(json.dumps({"experiment": "fig4", "runs": runs}))
    error = _one_line_error(*_status(_tiny("fig4", out), capsys))
    assert "manifest.json: run 1 is not a run of a sweep" in error
    assert not (out / "results.csv").exists()


def test_a_garbage_value_in_a_row_is_refused_with_its_line_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "s"
    assert _status(_tiny("fig4", out), capsys)[0] == 0
    text = (out / "results.csv").read_text().splitlines()
    header, row = text[0].split(","), text[1].split(",")
    row[header.index("messages_per_node")] = "xyz"
    (out / "results.csv").write_text("\n".join([text[0], ",".join(row)]) + "\n")
    error = _one_line_error(*_status(_tiny("fig4", out, "--seed", "1"), capsys))
    assert "results.csv line 2: a value is not one of a fig4 row" in error
    assert len(_rows(out / "results.csv")) == 1  # nothing ran


def test_minus_zero_is_zero_one_trial_one_key():
    assert [t.key for t in faults.plan((-0.0, 0.0), (-0.0,), ("none",), ("paper",), 1)] == [
        "faults|d=10|s=0|L=8|b=triplet|loss=0|fail=0|atk=none|mode=paper"
    ]


def test_a_new_experiment_is_one_module_and_one_entry(tmp_path, monkeypatch, capsys):
    from wsan_nav.tools import experiments

    (tmp_path / "toy_experiment.py").write_text(TOY_EXPERIMENT)
    (tmp_path / "broken_experiment.py").write_text("import no_such_module_here\n")
    (tmp_path / "helpless_experiment.py").write_text(TOY_EXPERIMENT.replace("HELP, ", "_, "))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(experiments.EXPERIMENTS, "toy", experiments.Listed("toy_experiment", "t"))
    monkeypatch.setitem(
        experiments.EXPERIMENTS, "broken", experiments.Listed("broken_experiment", "b")
    )
    # another package's experiments: entry points, their help line their module's HELP
    points = [
        importlib.metadata.EntryPoint(name, module, "wsan_nav.experiments")
        for name, module in [("plugged", "toy_experiment"), ("helpless", "helpless_experiment")]
    ]
    monkeypatch.setattr(
        importlib.metadata,
        "entry_points",
        lambda group: points if group == "wsan_nav.experiments" else [],
    )
    out = tmp_path / "sweep"
    assert main(["sweep", "toy", "--trials", "4", "--seed", "2", "--out", str(out)]) == 0
    assert [int(row["square"]) for row in _rows(out / "results.csv")] == [4, 9, 16, 25]
    plugged = tmp_path / "plugged"
    assert main(["sweep", "plugged", "--trials", "2", "--out", str(plugged)]) == 0
    assert [int(row["square"]) for row in _rows(plugged / "results.csv")] == [0, 1]
    with pytest.raises(SystemExit):
        main(["sweep", "plugged", "--help"])
    assert "toy" in capsys.readouterr().out  # its HELP
    assert "| 4 | 54 |" in (out / "summary.md").read_text()
    assert (out / "toy.png").stat().st_size > 0
    capsys.readouterr()
    # a broken experiment says why, whatever follows its name, and leaves the others
    # (and the other commands) working
    assert main(["sweep", "broken", "--trials", "1"]) == 2
    assert "No module named 'no_such_module_here'" in capsys.readouterr().err
    assert main(["sweep", "helpless"]) == 2
    assert "wsan sweep helpless: error: unavailable: " in capsys.readouterr().err
    assert main(["sweep", "toy", "--trials", "4", "--seed", "2", "--out", str(out)]) == 0
    assert main(["levels", "--nodes", "20", "--area", "100x100", "--seed", "1"]) == 0
    # a folder of other columns is still named as such
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "results.csv").write_text("a,b,c\n")
    error = _one_line_error(*_status(_tiny("fig4", tmp_path / "other"), capsys))
    assert "its columns are not those of a fig4 sweep" in error
    with pytest.raises(ValueError, match="unknown experiment 'fig6': choose from fig4, fig5"):
        experiments.experiment("fig6")


def test_an_interrupt_just_after_a_row_is_written_still_counts_the_row(tmp_path, monkeypatch):
    """A signal can land after a row reached the file and before any counter counted
    it: the manifest counts the rows in the file."""
    real = csv.DictWriter.writerow

    def write_then_interrupt(self, row):
        written = real(self, row)
        if row["key"] != "key":  # (not the header)
            raise KeyboardInterrupt
        return written

    monkeypatch.setattr(csv.DictWriter, "writerow", write_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(fig4.plan((8.0,), trials=2), tmp_path, progress=False)
    run = read_json(tmp_path / "manifest.json")["runs"][-1]
    assert run["status"] == "interrupted"
    assert run["rows_added"] == len(_rows(tmp_path / "results.csv")) == 1


def test_distributed_reports_of_futures_the_sweep_cancelled_are_dropped():
    """The race a Ctrl-C on a Dask sweep can meet (seen once on CI): distributed logs
    each future it was gathering when the sweep cancelled it, with a traceback."""
    distributed = pytest.importorskip("distributed")
    import logging

    from wsan_nav.tools.cluster import _CancelledByUs

    def record(message, error=None):
        exc_info = (type(error), error, None) if error else None
        return logging.LogRecord("tornado.application", logging.ERROR, "", 0, message, (), exc_info)

    cancelled = distributed.client.FutureCancelledError("run_trial-1", reason="unknown")
    keep = _CancelledByUs().filter
    assert not keep(record("Exception in callback", cancelled))
    assert not keep(record("Couldn't gather keys: {'run_trial-1': 'forgotten'}"))
    assert keep(record("Exception in callback", RuntimeError("a worker's real error")))
    assert keep(record("a scheduler warning"))


# ---------------------------------------------------------------- Wilson intervals


def _wilson_roots(successes: int, trials: int, z: float) -> tuple[Decimal, Decimal]:
    """The Wilson interval's bounds as the roots p of (k/n - p)² = z² p (1 - p) / n,
    a quadratic solved in 40-digit decimals (not the code's closed form)."""
    with localcontext() as context:
        context.prec = 40
        k, n, z2 = Decimal(successes), Decimal(trials), Decimal(z) ** 2
        a, b, c = n + z2, -(2 * k + z2), k * k / n  # the quadratic times n
        root = (b * b - 4 * a * c).sqrt()
        return (-b - root) / (2 * a), (-b + root) / (2 * a)


def test_wilson_intervals_hold_their_proportion_at_every_count_up_to_400():
    """Each bound within 1e-12 of the quadratic's root, in [0, 1], around k/n, and exact
    at 0 of n and n of n (the closed form missed them by an ulp: 122 upper bounds under 1
    at 100 %, 20 lower bounds over 0 at 0 %, and a negative error bar in Fig. 5)."""
    z = statistics.NormalDist().inv_cdf(0.975)
    for trials in range(1, 401):
        for successes in range(trials + 1):
            rate, low, high = wilson(successes, trials)
            assert rate == successes / trials
            assert 0.0 <= low <= rate <= high <= 1.0, (successes, trials)
            exact_low, exact_high = _wilson_roots(successes, trials, z)
            assert abs(low - float(exact_low)) < 1e-12, (successes, trials)
            assert abs(high - float(exact_high)) < 1e-12, (successes, trials)
        assert wilson(0, trials)[1] == 0.0 and wilson(trials, trials)[2] == 1.0


@pytest.mark.parametrize("successes, trials", [(-1, 4), (5, 4), (0, 0)])
def test_a_wilson_interval_of_an_impossible_count_is_refused(successes, trials):
    with pytest.raises(ValueError, match="successes must be in 0..trials"):
        wilson(successes, trials)


def test_a_fig5_sweep_where_every_trial_reached_draws_its_figure(tmp_path, capsys):
    """4 of 4 reached: the reach rate's upper bound was 0.9999999999999999, and the
    sweep exited 2 at its figure ("'yerr' must not contain negative values")."""
    out = tmp_path / "fig5"
    args = ["sweep", "fig5", "--trials", "4", "--out", str(out), "--no-progress"]
    assert main([*args, *TINY["fig5"]]) == 0, capsys.readouterr().err
    (summary,) = _rows(out / "summary.csv")
    assert (summary["reached"], summary["reached_high"]) == ("1.0", "1.0")
    assert (out / "fig5.png").read_bytes()[:4] == b"\x89PNG"
