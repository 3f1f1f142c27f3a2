"""Progress on stderr (``tools/progress.py``): drawn when stderr is a terminal (here a
pseudo-terminal of the test's), off with ``--quiet`` or when stderr is not one, and a
run with it is the run without it: the same trace, byte for byte, and the same
``--json`` but for the wall-clock times."""

from __future__ import annotations

import fcntl
import io
import json
import os
import pty
import signal
import struct
import subprocess
import sys
import termios
import threading

import pytest

from wsan_nav.tools.progress import Progress

FIELD = ["--nodes", "80", "--area", "300x220", "--seed", "3"]
#: what --json says of the machine and the command line (--quiet or not), not the run
WALL_CLOCK = {"wall_s", "levels_wall_s", "provenance"}


class Terminal:
    """``wsan`` in a child whose stderr is a pseudo-terminal of 24x120 (stdout a pipe):
    what it drew there, read as it comes."""

    def __init__(self, *args: str) -> None:
        master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
        self.process = subprocess.Popen(
            [sys.executable, "-m", "wsan_nav.tools.cli", *args],
            stdout=subprocess.PIPE,
            stderr=slave,
        )
        os.close(slave)
        self.master, self.drawn = master, b""

    def read_until(self, text: bytes) -> bool:
        """Read what it draws until ``text`` shows (True) or it closes stderr (False)."""
        while text not in self.drawn:
            try:
                chunk = os.read(self.master, 65536)
            except OSError:  # EIO: the child is gone
                return False
            if not chunk:
                return False
            self.drawn += chunk
        return True

    def finish(self) -> tuple[int, bytes, str]:
        """Exit status, stdout, and everything drawn on stderr."""
        self.read_until(b"\0never")
        out = self.process.stdout.read()
        status = self.process.wait(timeout=300)
        os.close(self.master)
        return status, out, self.drawn.decode(errors="replace")


def _run(tmp_path, name: str, command: list[str], terminal: bool, *extra: str):
    trace = tmp_path / f"{name}.log"
    argv = [*command, *FIELD, "--trace", str(trace), "--json", *extra]
    if terminal:
        status, out, drawn = Terminal(*argv).finish()
    else:
        done = subprocess.run(
            [sys.executable, "-m", "wsan_nav.tools.cli", *argv], capture_output=True, timeout=300
        )
        status, out, drawn = done.returncode, done.stdout, done.stderr.decode()
    summary = {k: v for k, v in json.loads(out).items() if k not in WALL_CLOCK}
    return status, trace.read_bytes(), summary, drawn


@pytest.mark.parametrize(
    "command, stages",
    [
        (["navigate"], ["Algorithm 1: nodes with a level", "Algorithm 2: steps"]),
        (["levels", "--hardened"], ["Algorithm 1: nodes with a level", "checking the levels"]),
        (["navigate", "--auth", "--loss", "0.05"], ["Algorithm 2: steps"]),
        (["navigate", "--bitrate", "125k", "--fail", "crash:B@step5"], ["Algorithm 2: steps"]),
        (["navigate", "--attack", "sinkhole@150,110", "--hardened"], ["Algorithm 1"]),
    ],
)
def test_progress_is_drawn_on_a_terminal_and_changes_nothing(tmp_path, command, stages):
    """Drawn on the terminal; not with --quiet, nor on a pipe; the trace and the
    summary are the same in all three."""
    shown = _run(tmp_path, "shown", command, True)
    quiet = _run(tmp_path, "quiet", command, True, "--quiet")
    piped = _run(tmp_path, "piped", command, False)
    assert all(stage in shown[3] for stage in stages), shown[3][-500:]
    assert quiet[3] == "" and piped[3] == ""
    assert shown[:3] == quiet[:3] == piped[:3]
    assert len(shown[1]) > 10_000  # a trace of the whole run, not of nothing


def test_the_export_draws_its_stages_and_writes_the_same_file(tmp_path):
    from wsan_nav.ugv.plant.deployment import random_deployment

    scenario = tmp_path / "field.json"
    scenario.write_text(json.dumps(random_deployment(nodes=30, seed=1).to_json()))
    from wsan_nav.dbc.concrete import concrete_database

    writing = f"writing {len(concrete_database(range(30)).messages)} messages as arxml"
    written = {}
    for name, extra in (("shown", []), ("quiet", ["--quiet"])):
        out = tmp_path / f"{name}.arxml"
        status, _, drawn = Terminal(
            "dbc", "export", "--scenario", str(scenario), "-o", str(out), *extra
        ).finish()
        assert status == 0
        written[name] = out.read_bytes(), (writing in drawn)
    assert written["shown"][0] == written["quiet"][0]
    assert written["shown"][1] and not written["quiet"][1]


@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("stage", [b"building the field", b"Algorithm 1: nodes with a level"])
def test_an_interrupt_ends_the_run_and_its_bar(number, stage):
    """A signal while a bar is drawn (the moment it shows: where a Ctrl-C in tqdm's
    drawing would leave it on screen, or its lock held): the run stops as it would
    without it (128 + the signal), the bar's thread with it, and the last line on the
    terminal is the interrupt's."""
    terminal = Terminal("levels", "--nodes", "3000", "--hardened")
    assert terminal.read_until(stage)
    terminal.process.send_signal(number)
    status, out, drawn = terminal.finish()
    assert status == 128 + number and out == b""
    last = [line for line in drawn.replace("\r", "\n").splitlines() if line.strip()][-1]
    assert "Algorithm" not in last and "interrupt" in last.lower(), drawn[-300:]


def test_a_probe_caught_mid_change_is_asked_again(monkeypatch):
    """A probe that fails (state read while the run changes it) costs that one look:
    the bar goes on with the next; at the end it is erased."""
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    asked, answered = [], threading.Event()

    def probe():
        asked.append(1)
        if len(asked) == 1:
            raise RuntimeError("dictionary changed size during iteration")
        answered.set()
        return 7, "ms"

    with Progress(enabled=True) as progress:
        progress.stage("counting", probe, total=10)
        assert answered.wait(timeout=60)
    assert "7/10, ms" in err.getvalue() and err.getvalue().endswith("\r")


def test_no_bar_when_off(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    with Progress(enabled=False) as progress:
        progress.stage("counting", lambda: (1, ""), total=2)
    assert err.getvalue() == "" and progress._thread is None
