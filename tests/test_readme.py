"""Every example command in the README runs as shown and ends as the text says.

The examples are read from the README itself (indented lines that start a command), in
order, in one scratch folder, so those that use an earlier one's files (``run.log``,
``field.json``) find them. Only the commands listed in ``NOT_RUN`` are not run, each for
the reason given there; their ``wsan`` command lines are still parsed by the real parser.
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from wsan_nav.tools.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ("wsan ", "python ", "python3 ", "sudo ", "for ", "canplayer ", "candump ")

#: command prefix -> why the test does not run it
NOT_RUN = {
    "python3 -m venv": "the quick start: CI runs it on a fresh clone",
    "sudo ": "needs SocketCAN (tests/test_socketcan.py runs these in tools/vcan-vm.sh)",
    "for i in 0 1 2": "needs SocketCAN",
    "canplayer ": "needs SocketCAN and can-utils",
    "wsan master ": "needs SocketCAN vcan0-2 (tests/test_socketcan.py)",
    "wsan node ": "needs SocketCAN vcan0 (tests/test_socketcan.py)",
    "wsan plant ": "needs SocketCAN vcan0-2 (tests/test_socketcan.py)",
    "wsan ugv ": "needs SocketCAN vcan1-2 (tests/test_socketcan.py)",
    "wsan trace replay run.log --interface socketcan": "needs SocketCAN (and loops until Ctrl-C)",
    "wsan watch ": "follows a live rehearsal until it ends (tests/test_watch.py)",
    "wsan sweep faults --workers 2": "360 missions, about 17 minutes",
    "wsan sweep fig4 --workers 2": "1,000 runs, minutes",
    "wsan sweep fig5 --workers 2": "5,000 missions, about 25 minutes",
    "wsan sweep fig5 --densities 6 --trials 400": "3,200 missions, about half an hour",
}
#: command -> why it is not run (whole commands)
NOT_RUN_EXACTLY = {
    "wsan bench": "every benchmark, several minutes",
    "wsan bench --json --sizes 100,400 --repeat 1 --navigate-nodes 0": (
        "half a minute of stock virtual at 400 nodes; tests/test_bench.py runs the same "
        "benchmarks with --json and checks the report"
    ),
}
#: command -> the exit statuses the README's text gives it (else 0)
STATUS = {
    "wsan navigate --attack sinkhole@400,300": {1},  # hijacked
    "wsan navigate --attack forge-ids:350": {1},  # jammed
    "wsan trace verify hil.log --scenario hil.json": {3},  # not in full: the wall clock
}


def examples() -> list[str]:
    """The README's example commands, continuation lines joined, comments dropped."""
    commands, pending = [], ""
    for line in (ROOT / "README.md").read_text().splitlines():
        if not line.startswith("    ") or line.startswith("    |"):
            pending = ""
            continue
        text = line[4:]
        if pending:
            text = pending + " " + text.strip()
        elif not text.startswith(COMMANDS):
            continue
        if text.rstrip().endswith("\\"):
            pending = text.rstrip()[:-1].rstrip()
            continue
        pending = ""
        commands.append(_without_comment(text))
    return commands


def _without_comment(text: str) -> str:
    return re.sub(r"\s+#\s.*$", "", text).strip()


def _skip_reason(command: str) -> str | None:
    reasons = [reason for prefix, reason in NOT_RUN.items() if command.startswith(prefix)]
    return NOT_RUN_EXACTLY.get(command, reasons[0] if reasons else None)


def test_the_readme_has_examples_of_every_subcommand():
    commands = " ".join(examples())
    for name in ("levels", "navigate", "trace stats", "trace decode", "trace verify"):
        assert f"wsan {name}" in commands
    for name in ("trace replay", "hil", "node", "plant", "ugv", "bench", "sweep"):
        assert f"wsan {name}" in commands
    for name in ("trace animate", "watch", "hil --nodes 100 --seed 2 --resample --watch"):
        assert f"wsan {name}" in commands


def test_commands_not_run_still_parse():
    parser = build_parser()
    for command in examples():
        if _skip_reason(command) and command.startswith("wsan "):
            parser.parse_args(shlex.split(command)[1:])


def test_every_readme_example_runs_as_shown(tmp_path):
    (tmp_path / "dbc").symlink_to(ROOT / "dbc")  # as in a checkout
    bin_dir = Path(sys.executable).parent  # the venv's: its wsan and python
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"}
    background, ran = [], []
    try:
        for command in examples():
            if _skip_reason(command):
                continue
            if command.endswith("&"):
                background.append(_start(command[:-1], tmp_path, env))
                continue
            result = subprocess.run(
                command,
                shell=True,
                cwd=tmp_path,
                env=env,
                capture_output=True,
                text=True,
                timeout=600,
            )
            expected = STATUS.get(command, {0})
            assert result.returncode in expected, (command, result.stdout[-2000:], result.stderr)
            assert "Traceback" not in result.stderr, (command, result.stderr)
            ran.append(command)
    finally:
        for process in background:  # a server: Ctrl-C, or (a loaded machine) SIGKILL
            os.killpg(process.pid, signal.SIGINT)
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
    assert len(ran) >= 25
    # what the text promises of some of them
    assert (tmp_path / "field.json").exists() and (tmp_path / "path.png").exists()
    assert (tmp_path / "run.gif").stat().st_size > 100_000 and (tmp_path / "still.png").exists()
    heard = (tmp_path / "heard.log").read_text()
    assert heard.count("#") > 1000, "the replayed UGV frames reached the listener"
    played = (tmp_path / "played.log").read_text()  # standard tools, program to program
    assert played.count("#") > 1000, "can.player's frames reached can.logger"


def _start(command: str, cwd: Path, env: dict) -> subprocess.Popen:
    process = subprocess.Popen(
        command,
        shell=True,
        cwd=cwd,
        env=env,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    if "can_remote" in command:
        _wait_for_port(int(command.split("-p")[1].split()[0]))
    else:
        time.sleep(3.0)  # the logger connects
    return process


def _wait_for_port(port: int) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.1)
    pytest.fail(f"nothing listens on port {port}")
