"""Sweeps end to end: CSV, summary, PNG; resume; executors; the baseline."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest

import wsan_nav.tools.sweep as sweep
from wsan_nav.tools.cli import main


def _rows(path):
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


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
    assert main(args) == 0
    rows = _rows(out / "results.csv")
    expected = 4 if experiment == "fig4" else 2 * 2 * 2 + 2 * 2  # + single-beacon baseline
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


def test_resume_skips_finished_trials(tmp_path, monkeypatch):
    trials = sweep.plan("fig4", (8.0, 10.0), trials=2)
    sweep.run_sweep(trials, tmp_path, progress=False)
    path = tmp_path / "results.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:20])  # an interrupted last write
    ran = []
    real = sweep.run_trial
    monkeypatch.setattr(sweep, "run_trial", lambda trial: ran.append(trial.key) or real(trial))
    rows = sweep.run_sweep(trials, tmp_path, progress=False)
    assert ran == [trials[-1].key]
    assert sorted(r["key"] for r in rows) == sorted(t.key for t in trials)
    ran.clear()
    sweep.run_sweep(trials, tmp_path, progress=False)
    assert ran == []


def test_trials_are_reproducible_from_their_seed():
    trial = sweep.plan("fig5", (6.0,), trials=1, listeners=(8,), baseline=False)[0]
    first, again = sweep.run_trial(trial), sweep.run_trial(trial)
    first.pop("wall_s"), again.pop("wall_s")
    assert first == again


def test_a_dask_executor_runs_a_sweep(tmp_path):
    distributed = pytest.importorskip("distributed")
    trials = sweep.plan("fig4", (10.0,), trials=2)
    with distributed.Client(
        processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None
    ) as client:
        rows = sweep.run_sweep(trials, tmp_path, executor=client.get_executor(), progress=False)
    assert sorted(r["key"] for r in rows) == sorted(t.key for t in trials)


@pytest.mark.parametrize(
    "args",
    [
        ["--trials", "0"],
        ["--densities", "a,b"],
        ["--workers", "0"],
        ["--densities", "-1"],
        ["--dask", "tcp://127.0.0.1:1", "--trials", "1", "--densities", "5"],
    ],
)
def test_bad_sweep_input(tmp_path, args):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "wsan_nav.tools.cli",
            "sweep",
            "fig4",
            "--no-progress",
            "--out",
            str(tmp_path),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr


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
