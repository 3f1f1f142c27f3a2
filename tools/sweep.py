"""Sweeps: an experiment's trials (``tools/experiments``), reproducible and resumable.

Every trial is defined by its parameters and seed, so a sweep is reproducible, runs
on any ``concurrent.futures`` executor (processes here, or a Dask cluster through
``distributed.Client.get_executor()``), and resumes: finished trials are read back
from the results CSV and skipped. What a trial is, runs and sums up to is the
experiment's module; this one owns the folder.

A sweep's folder holds ``results.csv`` (one row per trial, appended as each ends, with
the commit of the code that made it), ``manifest.json`` (the experiment and every run
of the command: provenance, start, end, how it ended, rows added), ``sweep.lock``
(held while a sweep writes there) and the summaries. A folder that cannot take the
rows, because another sweep is writing there or it holds another experiment, other
columns, a garbage row or rows of other code, is refused before anything is written,
never mixed.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import signal
import sys
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from datetime import datetime, timezone
from pathlib import Path

from tqdm import tqdm

from wsan_nav.tools.experiments import experiment as experiment_module
from wsan_nav.tools.experiments import names
from wsan_nav.tools.experiments.planning import listed
from wsan_nav.tools.files import (
    InputError,
    OutputError,
    atomic_output,
    holding,
    read_json,
    write_json,
    write_text,
)
from wsan_nav.tools.processes import die_with_parent
from wsan_nav.tools.provenance import commit, provenance, version

MAX_WORKERS = 256  # worker processes a sweep starts at most
RESULTS, MANIFEST, LOCK = "results.csv", "manifest.json", "sweep.lock"


class SweepError(ValueError):
    """A sweep folder that cannot take a sweep's rows (the message names the folder)."""


def check_workers(workers: int, name: str = "workers") -> None:
    """ValueError unless ``workers`` is a worker count a sweep may start."""
    if not 1 <= workers <= MAX_WORKERS:
        raise ValueError(f"{name} must be 1..{MAX_WORKERS}, got {workers}")


def code_id() -> str:
    """The code a row comes from: the git commit ("+dirty" with uncommitted changes),
    or the version when the code does not run from a checkout."""
    return commit() or f"version {version()}"


def run_trial(trial) -> dict:
    """Run one trial of any experiment (in whatever process the executor chose) and
    return its CSV row, with the commit of the code that ran it."""
    return {**experiment_module(trial.experiment).run(trial), "commit": code_id()}


def fields(experiment: str) -> list[str]:
    """The columns of ``experiment``'s results."""
    return experiment_module(experiment).FIELDS


def _fields_or_none(experiment: str) -> list[str] | None:
    """The columns of an experiment that may be broken (another distribution's)."""
    try:
        return fields(experiment)
    except Exception:  # a broken plugin must not hide the folder's own problem
        return None


def read_results(path: Path, experiment: str) -> list[dict]:
    """The finished rows of a results CSV ([] if there is none); a last line torn by an
    interruption is not one. SweepError for the columns of another sweep or a row that
    is not one of ``experiment``'s (garbage, or a trial twice)."""
    return _parse_results(path, experiment)[0]


def _parse_results(path: Path, experiment: str) -> tuple[list[dict], int]:
    """The rows, and the size of the file up to its last complete line."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return [], 0
    complete = data.rfind(b"\n") + 1
    try:
        text = data[:complete].decode("utf-8")
    except UnicodeDecodeError:
        raise SweepError(f"{path}: not a results CSV (not UTF-8 text)") from None
    try:
        return _rows(csv.reader(io.StringIO(text, newline="")), path, experiment), complete
    except csv.Error as error:
        raise SweepError(f"{path}: not CSV ({error})") from None


def _rows(reader, path: Path, experiment: str) -> list[dict]:
    columns = fields(experiment)
    header = next(reader, None)
    if header is not None and header != columns:
        raise SweepError(f"{path}: {_columns_differ(header, experiment)}; use a fresh folder")
    rows, lines = [], {}
    for values in reader:
        reason = _garbage(values, columns, experiment, lines)
        if reason:
            raise SweepError(
                f"{path} line {reader.line_num}: {reason}; remove the line or use a fresh folder"
            )
        row = dict(zip(columns, values, strict=True))
        if not _summarizes(experiment, row):
            raise SweepError(
                f"{path} line {reader.line_num}: a value is not one of a {experiment} row; "
                "remove the line or use a fresh folder"
            )
        lines[row["key"]] = reader.line_num
        rows.append(row)
    return rows


def _summarizes(experiment: str, row: dict) -> bool:
    """The row's values are ones the experiment's summary can read (checked before a
    sweep starts, not after hours of trials)."""
    try:
        experiment_module(experiment).summarize([row])
    except (ValueError, TypeError, KeyError, ArithmeticError):
        return False
    return True


def _columns_differ(header: list[str], experiment: str) -> str:
    others = [name for name in names() if _fields_or_none(name) == header]
    if others:
        return f"holds a {others[0]} sweep, not {experiment}"
    missing = [name for name in fields(experiment) if name not in header]
    extra = [name for name in header if name not in fields(experiment)]
    return (
        f"its columns are not those of a {experiment} sweep of this version "
        f"(missing: {listed(missing)}; unknown: {listed(extra)})"
    )


def _garbage(values: list[str], columns: list[str], experiment: str, lines: dict) -> str:
    """Why a CSV record is not a row of the sweep ("" if it is one)."""
    if len(values) != len(columns):
        return f"{len(values)} values, not {len(columns)}"
    key, kind = values[0], values[1]
    if kind != experiment or not key.startswith(f"{experiment}|"):
        return f"not a {experiment} row"
    if key in lines:
        return f"the trial of line {lines[key]} again"
    return ""


def check_folder(out_dir: Path, experiment: str, allow_other_code: bool = False) -> list[dict]:
    """The finished rows in a sweep folder ([] for a new one), if it can take more of
    ``experiment``'s rows from this code; reads only, so a refused sweep writes nothing.

    Refused (SweepError): a file, another experiment, other columns, a garbage row, and
    rows of another commit unless ``allow_other_code`` (each row keeps its commit).
    """
    if not out_dir.exists():
        return []
    if not out_dir.is_dir():
        raise SweepError(f"{out_dir}: is a file, not a folder")
    manifest = _read_manifest(out_dir)
    if manifest is None and not (out_dir / RESULTS).exists():
        others = sorted(path.name for path in out_dir.iterdir() if path.name != LOCK)
        if others:
            raise SweepError(
                f"{out_dir}: holds other files ({listed(others[:3])}), not a sweep: "
                "give an empty or a new folder"
            )
    if manifest is not None and manifest["experiment"] != experiment:
        raise SweepError(f"{out_dir}: holds a {manifest['experiment']} sweep, not {experiment}")
    rows = read_results(out_dir / RESULTS, experiment)
    code = code_id()
    other = Counter(row["commit"] for row in rows if row["commit"] != code)
    if other and not allow_other_code:
        made_by = ", ".join(f"{count} by {name or 'unknown code'}" for name, count in other.items())
        raise SweepError(
            f"{out_dir}: rows of other code ({made_by}; this is {code}): use a fresh folder "
            "to rerun them all, or allow other code (--allow-other-code) to add this code's rows"
        )
    return rows


def _read_manifest(out_dir: Path) -> dict | None:
    path = out_dir / MANIFEST
    if not path.exists():
        return None
    try:
        manifest = read_json(path, "manifest")
    except InputError as error:
        raise SweepError(str(error)) from None
    if not (
        isinstance(manifest, dict)
        and isinstance(manifest.get("experiment"), str)
        and manifest["experiment"] in names()
        and isinstance(manifest.get("runs"), list)
    ):
        raise SweepError(f"{path}: not a sweep manifest (experiment and runs)")
    for number, run in enumerate(manifest["runs"], 1):
        if not _is_run(run):
            raise SweepError(f"{path}: run {number} is not a run of a sweep")
    return manifest


_RUN_KEYS = {"provenance", "started", "finished", "status", "rows_added"}
_PROVENANCE_KEYS = {"version", "commit", "command"}


def _is_run(run: object) -> bool:
    """An entry of the manifest's runs, as ``_start_run`` writes it."""
    return (
        isinstance(run, dict)
        and _RUN_KEYS <= set(run)
        and isinstance(run["provenance"], dict)
        and _PROVENANCE_KEYS <= set(run["provenance"])
        and isinstance(run["provenance"]["command"], list)
        and all(isinstance(word, str) for word in run["provenance"]["command"])
    )


def run_sweep(
    trials: list,
    out_dir: Path,
    workers: int = 1,
    executor: Executor | None = None,
    progress: bool = True,
    command: list[str] | None = None,
    allow_other_code: bool = False,
) -> list[dict]:
    """Run the trials not yet in ``out_dir/results.csv``, appending each row as it ends,
    and return the rows of ``trials``.

    The folder is locked for the whole run (a second sweep there is refused: SweepError)
    and checked by ``check_folder`` before anything is written. ``manifest.json`` records
    the run: provenance (``command``, default ``sys.argv``), start, end and how it ended,
    rows added. On any exception, KeyboardInterrupt included, the pool's workers are
    stopped at once (their running trials are lost; a resume reruns them) and every row
    already written stays whole.
    """
    experiment = _experiment_of(trials)
    check_workers(workers)
    check_folder(out_dir, experiment, allow_other_code)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise SweepError(f"{out_dir}: cannot make the folder ({error.strerror})") from None
    path = out_dir / RESULTS
    with _locked(out_dir):
        finished = check_folder(out_dir, experiment, allow_other_code)  # as it is now, locked
        manifest = _start_run(out_dir, experiment, command, len(trials), len(finished))
        _repair(path, experiment)
        done = {row["key"] for row in finished}
        todo = [trial for trial in trials if trial.key not in done]
        try:
            with (
                tqdm(
                    total=len(trials),
                    initial=len(trials) - len(todo),
                    disable=not progress,
                    file=sys.stderr,
                    desc=experiment,
                    unit="trial",
                ) as bar,
                path.open("a", newline="") as handle,
                _finished_rows(todo, workers, executor) as rows,
            ):
                writer = csv.DictWriter(handle, fields(experiment))
                for row in rows:
                    _check_code(row, out_dir, allow_other_code)
                    writer.writerow(row)
                    handle.flush()
                    bar.update()
        except BaseException as error:
            # the rows added are counted in the file, now closed: a signal can land
            # after a row is written and before any counter could count it
            added = len(read_results(path, experiment)) - len(finished)
            interrupted = isinstance(error, KeyboardInterrupt)
            _end_run(out_dir, manifest, "interrupted" if interrupted else f"failed: {error}", added)
            raise
        _end_run(out_dir, manifest, "finished", len(read_results(path, experiment)) - len(finished))
    keys = {trial.key for trial in trials}
    return [row for row in read_results(path, experiment) if row["key"] in keys]


def _experiment_of(trials: list) -> str:
    experiments = {trial.experiment for trial in trials}
    if len(experiments) != 1 or not experiments <= set(names()):
        raise ValueError(f"a sweep runs trials of one experiment, got {listed(experiments)}")
    return experiments.pop()


@contextlib.contextmanager
def _locked(out_dir: Path) -> Iterator[None]:
    """Hold the folder's lock file (with this pid in it) for the whole run: a second
    sweep into the same folder is refused instead of adding the same trials again.
    The lock goes with the process, however it ends."""
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(holding(out_dir, LOCK, "sweep"))
        except OutputError as error:  # busy, or not writable
            raise SweepError(str(error)) from None
        yield


def _repair(path: Path, experiment: str) -> None:
    """Cut a last line torn by an interruption; start a new file with the header."""
    size = _parse_results(path, experiment)[1]
    if path.exists() and path.stat().st_size != size:
        os.truncate(path, size)
    if size == 0:
        with path.open("w", newline="") as handle:
            csv.DictWriter(handle, fields(experiment)).writeheader()


def _start_run(
    out_dir: Path, experiment: str, command: list[str] | None, planned: int, rows: int
) -> dict:
    manifest = _read_manifest(out_dir) or {"experiment": experiment, "runs": []}
    manifest["runs"].append(
        {
            "provenance": provenance(command),
            "started": _now(),
            "finished": None,  # stays None if the process is killed
            "status": "started",
            "trials_planned": planned,
            "rows_before": rows,
            "rows_added": None,
        }
    )
    try:  # the first write: a folder that cannot take it is left as it was
        write_json(out_dir / MANIFEST, manifest)
    except OSError as error:
        raise SweepError(f"{out_dir}: cannot write there ({error.strerror})") from None
    return manifest


def _end_run(out_dir: Path, manifest: dict, status: str, added: int) -> None:
    manifest["runs"][-1].update(finished=_now(), status=status, rows_added=added)
    write_json(out_dir / MANIFEST, manifest)


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _check_code(row: dict, out_dir: Path, allow_other_code: bool) -> None:
    """A worker elsewhere (a Dask cluster) may run other code than this process."""
    if row["commit"] != code_id() and not allow_other_code:
        raise SweepError(
            f"{out_dir}: a worker runs other code ({row['commit']}; this is {code_id()}): "
            "update the workers, or allow other code (--allow-other-code)"
        )


@contextlib.contextmanager
def _finished_rows(todo: list, workers: int, executor: Executor | None) -> Iterator[Iterator[dict]]:
    """The rows of ``todo`` as they finish: here, on ``executor``, or on a process pool
    of ``workers`` that this function owns, stops and never leaves behind."""
    if not todo or (executor is None and workers == 1):
        yield map(run_trial, todo)
        return
    pool = executor or ProcessPoolExecutor(  # no more workers than trials
        min(workers, len(todo)), initializer=_start_worker, initargs=(os.getpid(),)
    )
    futures = []
    try:
        for trial in todo:
            futures.append(pool.submit(run_trial, trial))
        yield (future.result() for future in as_completed(futures))
    except BaseException:
        for future in futures:
            future.cancel()
        if executor is None:
            _stop_workers(pool)
        raise
    if executor is None:
        pool.shutdown()


def _start_worker(parent: int) -> None:
    """A pool worker dies with its parent, even a SIGKILLed one (Linux's parent-death
    signal), and leaves Ctrl-C to it: the parent stops the pool and says so in one line."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the handler the parent may have set
    die_with_parent()
    if os.getppid() != parent:  # the parent died before we asked to follow it
        os._exit(1)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Stop a pool's workers now: ``shutdown`` would wait for their running trials
    (up to a minute each)."""
    workers = list((pool._processes or {}).values())  # no public way before Python 3.14
    pool.shutdown(wait=False, cancel_futures=True)
    for worker in workers:
        worker.terminate()
    for worker in workers:
        worker.join()


def summarize(rows: list[dict]) -> list[dict]:
    """The experiment's summary of its rows."""
    return experiment_module(rows[0]["experiment"]).summarize(rows) if rows else []


def write_outputs(
    summary: list[dict], out_dir: Path, experiment: str, elapsed_s: float, rows: list[dict]
) -> None:
    """summary.csv, summary.md (with where its rows came from) and the PNG that mirrors
    the paper's figure, each written atomically."""
    if not summary:
        return
    columns = list(summary[0])
    with atomic_output(out_dir / "summary.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, columns)
        writer.writeheader()
        writer.writerows(summary)
    lines = [
        f"# {experiment}: {len(summary)} groups ({elapsed_s:.0f} s this run)",
        "",
        *_provenance_lines(out_dir, rows),
        "",
        "| " + " | ".join(columns) + " |",
        "|" + "---|" * len(columns),
    ]
    for row in summary:
        lines.append("| " + " | ".join(_cell(row[c]) for c in columns) + " |")
    write_text(out_dir / "summary.md", "\n".join(lines) + "\n")
    _plot(summary, out_dir, experiment)


def _provenance_lines(out_dir: Path, rows: list[dict]) -> list[str]:
    """The code of the rows, and every run of the command (from the manifest)."""
    commits = Counter(row["commit"] for row in rows)
    made_by = ", ".join(f"`{name or 'unknown'}` ({count})" for name, count in commits.items())
    lines = [f"{len(rows)} rows, made by code {made_by}. Runs ({MANIFEST}):", ""]
    for run in (_read_manifest(out_dir) or {"runs": []})["runs"]:
        origin = run["provenance"]
        lines.append(
            f"- {run['started']} to {run['finished'] or '?'}, {run['status']}, "
            f"{run['rows_added'] if run['rows_added'] is not None else '?'} rows added by "
            f"wsan-nav {origin['version']} at `{origin['commit'] or 'unknown'}`: "
            f"`{' '.join(origin['command'])}`"
        )
    return lines


def _cell(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "-" if value is None else str(value)


def _plot(summary: list[dict], out_dir: Path, experiment: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure = experiment_module(experiment).plot(summary, plt)
    figure.tight_layout()
    with atomic_output(out_dir / f"{experiment}.png", "wb") as handle:
        figure.savefig(handle, format="png")
    plt.close(figure)
