"""Outputs never lose data: every kind of path an output option can name (issue 29).

A link's target is replaced atomically and the link stays a link; a FIFO, a character
device and ``-`` are written through and never replaced by a file; a link loop, a
folder, a missing folder are refused in one line; no output of any subcommand may name
one of its inputs (the same path, a symbolic link or a hard link to it). Devices are
made in the test's own folder (``os.mknod``, as root), never the machine's.
"""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import run_main, wsan
from wsan_nav.bus.outputs import OutputError
from wsan_nav.bus.trace import INCOMPLETE, TraceProblem, TraceRecorder, read_trace
from wsan_nav.tools.files import atomic_output, check_outputs, write_json
from wsan_nav.tools.mission import make_mission, write_mission
from wsan_nav.tools.navigate import NavigationParams
from wsan_nav.ugv.plant.deployment import random_deployment

OLD = "old\n"
AS_ROOT = pytest.mark.skipif(os.geteuid() != 0, reason="os.mknod of a device needs root")


def _null_device(path: Path) -> Path:
    """A character device like /dev/null (major 1, minor 3), in the test's folder."""
    os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    return path


def _is_char_device(path: Path) -> bool:
    return stat.S_ISCHR(os.lstat(path).st_mode)


class FifoReader:
    """A FIFO in the test's folder and a thread reading it to its end (what a program
    at the other end would do): ``received()`` once the writer closed it."""

    def __init__(self, path: Path) -> None:
        os.mkfifo(path)
        self.path, self.data = path, b""
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        with open(self.path, "rb") as fifo:
            self.data = fifo.read()

    def received(self) -> bytes:
        self._thread.join()  # the writer closed its end: the reader saw the end of file
        return self.data


def _linked(tmp_path: Path, name: str, content: str | None = OLD) -> tuple[Path, Path]:
    """A link in ``tmp_path`` to a file (``content``; None: none yet) in another folder."""
    other = tmp_path / "elsewhere"
    other.mkdir(exist_ok=True)
    target = other / f"target-{name}"
    if content is not None:
        target.write_text(content)
    link = tmp_path / name
    link.symlink_to(target)
    return link, target


def _leftovers(tmp_path: Path) -> list[str]:
    return sorted(p.name for p in tmp_path.rglob("*") if ".partial" in p.name or ".probe" in p.name)


# ---------------------------------------------------------------- the rule, in this process


def test_a_link_s_target_is_replaced_and_the_link_stays(tmp_path):
    link, target = _linked(tmp_path, "out.json")
    with pytest.raises(KeyboardInterrupt), atomic_output(link) as handle:
        handle.write("half")
        raise KeyboardInterrupt  # interrupted: the target as it was
    assert target.read_text() == OLD and link.is_symlink()
    write_json(link, {"a": 1})
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert json.loads(target.read_text()) == {"a": 1}
    assert _leftovers(tmp_path) == []


def test_a_dangling_link_gets_its_target_made(tmp_path):
    link, target = _linked(tmp_path, "out.json", content=None)
    write_json(link, [1, 2])
    assert link.is_symlink() and json.loads(target.read_text()) == [1, 2]


def test_a_link_whose_target_folder_is_missing_is_refused(tmp_path):
    link = tmp_path / "out.json"
    link.symlink_to(tmp_path / "nowhere" / "t.json")
    with pytest.raises(OutputError, match="nowhere.*link's target.*does not exist"):
        check_outputs({"--report": link})


def test_a_link_loop_is_refused_in_words(tmp_path):
    (tmp_path / "a.json").symlink_to(tmp_path / "b.json")
    (tmp_path / "b.json").symlink_to(tmp_path / "a.json")
    with pytest.raises(OutputError, match="--report.*symbolic link loop"):
        check_outputs({"--report": tmp_path / "a.json"})


def test_a_fifo_is_written_through_to_its_reader_and_stays_a_fifo(tmp_path):
    reader = FifoReader(tmp_path / "out.json")
    assert check_outputs({"--report": reader.path})["--report"].stream  # no open: no wait
    write_json(reader.path, {"through": True})
    assert stat.S_ISFIFO(os.lstat(reader.path).st_mode)
    assert json.loads(reader.received()) == {"through": True}


@AS_ROOT
def test_a_character_device_is_written_through_and_stays_one(tmp_path):
    null = _null_device(tmp_path / "null.json")
    assert check_outputs({"--scenario-out": null})["--scenario-out"].stream
    write_json(null, {"x": 1})
    assert _is_char_device(null) and _leftovers(tmp_path) == []


def test_a_folder_is_refused_as_an_output(tmp_path):
    with pytest.raises(OutputError, match="--report.*a folder"):
        check_outputs({"--report": tmp_path})


def test_an_output_on_an_input_is_refused_by_path_link_and_hard_link(tmp_path):
    data = tmp_path / "in.json"
    data.write_text(OLD)
    (tmp_path / "soft.json").symlink_to(data)
    os.link(data, tmp_path / "hard.json")
    for name in ("in.json", "soft.json", "hard.json", "sub/../in.json"):
        (tmp_path / "sub").mkdir(exist_ok=True)
        with pytest.raises(OutputError, match="would overwrite the --mission file"):
            check_outputs({"--report": tmp_path / name}, {"--mission": data})
    assert data.read_text() == OLD


def test_two_outputs_on_one_file_through_a_hard_link_are_refused(tmp_path):
    (tmp_path / "a.json").write_text(OLD)
    os.link(tmp_path / "a.json", tmp_path / "b.log")
    with pytest.raises(OutputError, match="same file"):
        check_outputs({"--trace": tmp_path / "b.log", "--report": tmp_path / "a.json"})


# ---------------------------------------------------------------- traces


def _complete(path: Path) -> int:
    """The frames of a complete trace (fails on a problem: an incomplete one)."""
    items = list(read_trace(path))
    problems = [item for item in items if isinstance(item, TraceProblem)]
    assert not problems, problems
    return len(items)


def test_a_trace_at_a_link_is_its_target_s_and_a_partial_one_stays_recognisable(tmp_path, capsys):
    link, target = _linked(tmp_path, "run.log")
    aborted = TraceRecorder(link)
    assert aborted.partial.parent == target.parent and ".partial" in aborted.partial.name
    partial = aborted.abort()
    assert partial.exists() and target.read_text() == OLD and link.is_symlink()
    assert any(INCOMPLETE in str(p) for p in read_trace(partial) if isinstance(p, TraceProblem))
    partial.unlink()
    status, _, err = run_main(["levels", "--nodes", "10", "--trace", link], capsys)
    assert status == 0, err
    assert link.is_symlink() and _complete(target) > 10 and _leftovers(tmp_path) == []


@pytest.mark.parametrize("suffix", [".log", ".log.gz", ".asc", ".csv", ".trc"])
def test_a_trace_into_a_fifo_reaches_its_reader_complete(tmp_path, suffix, capsys):
    reader = FifoReader(tmp_path / f"live{suffix}")
    status, _, err = run_main(["levels", "--nodes", "10", "--trace", reader.path], capsys)
    assert status == 0, err
    copy = tmp_path / f"copy{suffix}"
    copy.write_bytes(reader.received())
    assert stat.S_ISFIFO(os.lstat(reader.path).st_mode) and _complete(copy) > 10


def test_a_fifo_whose_reader_goes_away_is_one_line_naming_the_trace(tmp_path, capsys):
    fifo = tmp_path / "live.log"
    os.mkfifo(fifo)
    closer = threading.Thread(target=lambda: open(fifo, "rb").close(), daemon=True)
    closer.start()  # opens, then closes at once: the trace (past a pipe's 64 KiB) breaks
    status, _, err = run_main(["navigate", "--nodes", "30", "--trace", fifo], capsys)
    assert status == 2 and "went away" in err and str(fifo) in err, err
    closer.join()
    assert len(err.strip().splitlines()) == 1 and stat.S_ISFIFO(os.lstat(fifo).st_mode)


def _waiting_for_a_reader(child: subprocess.Popen) -> bool:
    """Wait until ``child`` waits in the kernel for a FIFO's other end (True), or ends."""
    wchan = Path(f"/proc/{child.pid}/wchan")
    while child.poll() is None:
        if wchan.read_text() == "wait_for_partner":
            return True
        time.sleep(0.01)  # polls the kernel's word for the child's state; no guessed time
    return False


@pytest.mark.skipif(not Path("/proc/self/wchan").exists(), reason="needs Linux's /proc")
def test_a_trace_into_a_fifo_without_reader_waits_for_one_and_stops_on_ctrl_c(tmp_path):
    """Checked without opening it (the check does not wait); the trace's open waits for
    a reader, as a FIFO's writer does, and Ctrl-C ends the wait: exit 130, FIFO kept."""
    fifo = tmp_path / "nobody.log"
    os.mkfifo(fifo)
    argv = [sys.executable, "-m", "wsan_nav.tools.cli", "levels", "--nodes", "10"]
    child = subprocess.Popen([*argv, "--trace", fifo], stderr=subprocess.PIPE, text=True)
    try:
        assert _waiting_for_a_reader(child), child.communicate()
        child.send_signal(signal.SIGINT)
        assert child.wait(timeout=300) == 130
    finally:
        child.kill()
        child.wait()
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and _leftovers(tmp_path) == []


@pytest.mark.parametrize("suffix", [".blf", ".mf4"])
def test_a_trace_that_seeks_is_refused_into_a_fifo(tmp_path, suffix, capsys):
    fifo = tmp_path / f"live{suffix}"
    os.mkfifo(fifo)
    status, out, err = run_main(["levels", "--nodes", "10", "--trace", fifo], capsys)
    if suffix == ".mf4" and "asammdf" in err:
        pytest.skip("no asammdf here")
    assert status == 2 and "not a regular file" in err and len(err.strip().splitlines()) == 1


@AS_ROOT
def test_a_trace_into_a_character_device_leaves_it_one(tmp_path, capsys):
    null = _null_device(tmp_path / "null.log")
    status, _, err = run_main(["levels", "--nodes", "10", "--trace", null], capsys)
    assert status == 0, err
    assert _is_char_device(null) and _leftovers(tmp_path) == []


# ---------------------------------------------------------------- standard output (child processes)


def test_dash_is_standard_output_alone_and_the_report_goes_to_stderr(tmp_path):
    done = wsan("levels", "--nodes", "10", "--scenario-out", "-", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["format"]["name"] == "wsan-nav scenario"
    assert "levels_match_bfs  true" in done.stderr
    assert list(tmp_path.iterdir()) == [], "a file named - was made"


def test_a_trace_on_standard_output_is_candump_lines_complete(tmp_path):
    done = wsan("levels", "--nodes", "10", "--trace", "-", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    copy = tmp_path / "copy.log"
    copy.write_text(done.stdout)
    assert _complete(copy) > 10 and "levels_match_bfs" in done.stderr


def test_standard_output_closed_early_is_one_line(tmp_path, capsys):
    """``wsan dbc export -o - | head -c 10``: the database (250 kB, past a pipe's 64
    KiB) cannot all be written; the command says so in one line, exit 2."""
    scenario = tmp_path / "s.json"
    assert run_main(["navigate", "--nodes", "30", "--scenario-out", scenario], capsys)[0] == 0
    child = subprocess.Popen(
        [sys.executable, "-m", "wsan_nav.tools.cli", "dbc", "export", "--scenario",
         str(scenario), "-o", "-", "--format", "dbc"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path,
    )  # fmt: skip
    assert child.stdout.read(10) == b'VERSION "w'
    child.stdout.close()  # as head does
    err = child.stderr.read().decode()
    assert child.wait() == 2 and err.strip() == (
        "wsan dbc: error: standard output: its reader went away (a broken pipe)"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]


def test_the_file_standard_output_is_keeps_its_inode(tmp_path, capsys):
    """``-o /proc/self/fd/1`` (what /dev/stdout is) with stdout a file: written through
    into the very file the shell opened, not replaced by a new one."""
    scenario = tmp_path / "s.json"
    assert run_main(["levels", "--nodes", "10", "--scenario-out", scenario], capsys)[0] == 0
    out = tmp_path / "out.dbc"
    with out.open("w") as stdout:
        before = os.fstat(stdout.fileno()).st_ino
        done = subprocess.run(
            [sys.executable, "-m", "wsan_nav.tools.cli", "dbc", "export", "--scenario",
             str(scenario), "-o", "/proc/self/fd/1", "--format", "dbc"],
            stdout=stdout, stderr=subprocess.PIPE, text=True, timeout=300,
        )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert out.stat().st_ino == before and out.read_text().startswith("VERSION")
    assert "messages" in done.stderr  # the summary: not in the database


# ---------------------------------------------------------------- every subcommand


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("inputs")
    deployment = random_deployment(20, 200, 150, density=10, seed=3, resample=True)
    mission = write_mission(make_mission(deployment, 3, NavigationParams()), folder / "m.json")
    field = folder / "field.json"
    field.write_text(json.dumps({"rc": 15, "nodes": [
        {"id": i, "x": 10.0 * i, "y": 5.0, "target": i == 0} for i in range(3)
    ]}))  # fmt: skip
    trace = folder / "run.log"
    trace.write_text(OLD)  # refused before it is read
    return {"mission": mission, "deployment": field, "trace": trace}


BUSES = "--interface remote --channel a --radio-channel b --ugv-channel c"
WATCH = "watch --mission {mission} --interface virtual --channel w --duration 0.1 --listen 0"
ANIMATE = "trace animate {trace} --scenario {mission} -o {out}"
#: every output option: its command line ({out}: the output), the input it may not
#: replace, and the suffix the option takes
EVERY_OUTPUT = {
    "levels --scenario-out": (
        "levels --deployment {deployment} --scenario-out {out}",
        "deployment",
        ".json",
    ),
    "levels --trace": ("levels --deployment {deployment} --trace {out}", "deployment", ".log"),
    "navigate --scenario-out": (
        "navigate --deployment {deployment} --scenario-out {out}",
        "deployment",
        ".json",
    ),
    "navigate --plot": ("navigate --deployment {deployment} --plot {out}", "deployment", ".png"),
    "navigate --trace": ("navigate --deployment {deployment} --trace {out}", "deployment", ".log"),
    "hil --mission-out": ("hil --mission {mission} --mission-out {out}", "mission", ".json"),
    "hil --mission-out, deployment": (
        "hil --deployment {deployment} --mission-out {out}",
        "deployment",
        ".json",
    ),
    "hil --trace": ("hil --mission {mission} --trace {out}", "mission", ".log"),
    "master --report": (
        f"master --mission {{mission}} {BUSES} --report {{out}}",
        "mission",
        ".json",
    ),
    "node --report": (
        "node --mission {mission} --nodes 0-3 --interface remote --channel a --report {out}",
        "mission",
        ".json",
    ),
    "attack --report": (
        "attack --mission {mission} --interface remote --channel a --report {out}",
        "mission",
        ".json",
    ),
    "plant --report": (f"plant --mission {{mission}} {BUSES} --report {{out}}", "mission", ".json"),
    "ugv --report": (
        "ugv --mission {mission} --interface remote --radio-channel b --ugv-channel c "
        "--report {out}",
        "mission",
        ".json",
    ),
    "dbc export -o": ("dbc export --scenario {mission} -o {out}", "mission", ".dbc"),
    "watch --report": (f"{WATCH} --report {{out}}", "mission", ".json"),
    "watch --save": (f"{WATCH} --save {{out}}", "mission", ".png"),
    "trace animate -o": (ANIMATE, "trace", ".png"),
    "trace animate -o, scenario": (ANIMATE, "mission", ".gif"),
}
#: subcommands with no output file to check: they print (bench writes in its own temporary folder)
NO_OUTPUT = ("trace decode", "trace stats", "trace verify", "trace replay", "bench")


@pytest.mark.parametrize("how", ["same path", "symbolic link", "hard link"])
@pytest.mark.parametrize("name", EVERY_OUTPUT)
def test_no_subcommand_writes_over_one_of_its_inputs(name, how, inputs, tmp_path, capsys):
    line, which, suffix = EVERY_OUTPUT[name]
    source = inputs[which]
    if how == "same path":
        if source.suffix != suffix:
            pytest.skip(f"{name} takes only {suffix} files: its input cannot be named so")
        out = source
    else:
        out = tmp_path / f"out{suffix}"
        out.symlink_to(source) if how == "symbolic link" else os.link(source, out)
    before = source.read_bytes()
    values = {key: str(path) for key, path in inputs.items()}
    status, stdout, err = run_main(line.format(out=out, **values).split(), capsys)
    assert status == 2 and "would overwrite" in err, err
    assert len(err.strip().splitlines()) == 1 and stdout == ""
    assert source.read_bytes() == before


# ---------------------------------------------------------------- sweep --out, fcntl


def test_sweep_refuses_an_out_folder_whose_parent_is_missing(tmp_path, capsys):
    out = tmp_path / "typo" / "fig4"
    status, stdout, err = run_main(
        ["sweep", "fig4", "--densities", "6", "--trials", "1", "--out", out, "--no-progress"],
        capsys,
    )
    assert status == 2 and "--out" in err and "does not exist" in err, err
    assert not (tmp_path / "typo").exists()


WITHOUT_FCNTL = "import sys; sys.modules['fcntl'] = None; from wsan_nav.tools.cli import main; "


@pytest.mark.parametrize("line", ["levels --nodes 30", "navigate --help"])
def test_commands_run_where_fcntl_is_missing(line, tmp_path):
    done = subprocess.run(
        [sys.executable, "-c", WITHOUT_FCNTL + f"sys.exit(main({line.split()!r}))"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "levels_match_bfs  true" in done.stdout or "usage" in done.stdout
