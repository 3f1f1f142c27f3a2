"""``wsan hil``: a whole mission as separate programs on a shared bus.

The launcher starts the buses (python-can-remote servers on 127.0.0.1, unless given
channels), the node programs, the plant and the UGV, in that order and each once the
previous ones say they are ready; it records one merged trace from its own taps, waits
for the UGV to finish, stops the rest and merges their reports. If any program dies
early, or on Ctrl-C, it stops every program it started (they also get SIGTERM if the
launcher itself dies: Linux's parent-death signal) and raises ``HilError``.
"""

from __future__ import annotations

import contextlib
import math
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import can

from wsan_nav.bus.factory import IN_PROCESS_INTERFACES, BusConfig, resolve_bus_config
from wsan_nav.bus.timesync import TimeSlave
from wsan_nav.bus.trace import INTERNAL, NETWORK, TraceRecorder, check_trace_path
from wsan_nav.dbc import UGV_ID, UNASSIGNED_LEVEL
from wsan_nav.dbc.protocol import frequency_set
from wsan_nav.tools.faults import NodeFault
from wsan_nav.tools.files import InputError, read_json
from wsan_nav.tools.levels import bfs_levels
from wsan_nav.tools.metrics import Field, path_metrics, triplet_rows
from wsan_nav.tools.mission import Mission, check_rehearsable, load_mission
from wsan_nav.tools.processes import die_with_parent
from wsan_nav.ugv.controller.controller import PhaseRecord

CHANNELS = ("network", "radio", "ugv")
SOCKETCAN_CHANNELS = {"network": "vcan0", "radio": "vcan1", "ugv": "vcan2"}
READY_TIMEOUT_S = 120.0  # imports on a loaded 2-core machine take a while
STOP_TIMEOUT_S = 10.0
VIEWER_LINGER_S = 0.3  # the live view is stopped this long after the others


class HilError(Exception):
    """A rehearsal that could not run to its end (the message says which program)."""


@dataclass
class _Program:
    name: str
    argv: list[str]
    report: Path | None = None
    process: subprocess.Popen | None = None
    expected_exit: bool = False
    ok_statuses: tuple[int, ...] = (0,)
    lines: list[str] = field(default_factory=list)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _wait_for_port(port: int, program: _Program, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if program.process is not None and program.process.poll() is not None:
            raise HilError(f"{program.name} exited with status {program.process.returncode}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.05)
    raise HilError(f"{program.name} did not listen on port {port} within {timeout_s:.0f} s")


def node_ranges(n: int, programs: int) -> list[tuple[int, int]]:
    """``programs`` contiguous, near-equal ranges (first, last) of node ids 0..n-1."""
    if not 1 <= programs <= n:
        raise ValueError(f"--node-programs must be 1..{n}, got {programs}")
    size = math.ceil(n / programs)
    return [(lo, min(n, lo + size) - 1) for lo in range(0, n, size)]


class _Supervisor:
    """Starts programs, reads their status lines, and stops them all at the end."""

    def __init__(self, workdir: Path, log: Callable[[str], None]) -> None:
        self.workdir, self.log = workdir, log
        self.programs: list[_Program] = []
        self._events: queue.Queue[tuple[_Program, str | None]] = queue.Queue()

    def start(self, program: _Program, stdout_to_log: bool = False) -> _Program:
        self.log(f"starting {program.name}")
        out = open(self.workdir / f"{program.name.replace(' ', '-')}.log", "wb")
        program.process = subprocess.Popen(
            program.argv,
            stdin=subprocess.PIPE,
            stdout=out if stdout_to_log else subprocess.PIPE,
            stderr=out,
            preexec_fn=die_with_parent,
        )
        out.close()
        self.programs.append(program)
        if not stdout_to_log:
            threading.Thread(target=self._read, args=(program,), daemon=True).start()
        return program

    def _read(self, program: _Program) -> None:
        assert program.process is not None and program.process.stdout is not None
        for raw in program.process.stdout:
            self._events.put((program, raw.decode(errors="replace").strip()))
        self._events.put((program, None))

    def wait_for(self, programs: Sequence[_Program], word: str, timeout_s: float) -> None:
        """Until every one of ``programs`` has said ``word``; a death is an error."""
        missing = {id(p) for p in programs if word not in p.lines}
        deadline = time.monotonic() + timeout_s
        while missing:
            self.check()
            try:
                program, line = self._events.get(timeout=0.1)
            except queue.Empty:
                if time.monotonic() > deadline:
                    names = ", ".join(p.name for p in programs if id(p) in missing)
                    raise HilError(f"{names}: no '{word}' within {timeout_s:.0f} s") from None
                continue
            if line is not None:
                program.lines.append(line)
                if line == word:
                    missing.discard(id(program))

    def check(self) -> None:
        """Raise if a program ended that should still be running."""
        for program in self.programs:
            status = program.process.poll() if program.process else None
            if status is not None and not (program.expected_exit and status in program.ok_statuses):
                detail = f"; see {self.workdir}" if status != 0 else ""
                raise HilError(
                    f"{program.name} (pid {program.process.pid}) exited with status {status} "
                    f"before the mission ended{detail}"
                )

    def release(self, program: _Program) -> None:
        """Tell one program to stop (SIGTERM) and wait for its clean exit."""
        program.expected_exit = True
        assert program.process is not None
        program.process.send_signal(signal.SIGTERM)
        try:
            status = program.process.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise HilError(f"{program.name} did not stop within {STOP_TIMEOUT_S:.0f} s") from None
        if status != 0:
            raise HilError(f"{program.name} exited with status {status} when told to stop")

    def stop_all(self) -> None:
        """SIGTERM, then SIGKILL, every program still running; reap them all."""
        alive = [p.process for p in self.programs if p.process and p.process.poll() is None]
        for process in alive:
            process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 3.0
        for process in alive:
            try:
                process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


class _Tap:
    """The launcher's own listener on the network and UGV channels: the merged trace,
    written as every trace is (``TraceRecorder``: a partial file renamed into place
    with its end record by ``close()``, kept partial by ``abort()``), from a thread
    that stamps frames on arrival with the rehearsal's time (the master's SYNC/FUP). If a bus fails
    under the thread (its server died), the thread stops and ``close()`` says so."""

    def __init__(self, path: Path, network: BusConfig, internal: BusConfig) -> None:
        time_base = TimeSlave()  # stamps are the rehearsal's time, as its devices read it
        self._recorder = TraceRecorder(path, clock=time_base.seconds, observe=time_base.consume)
        self._recorder.tap(network.open(), NETWORK)
        self._recorder.tap(internal.open(), INTERNAL)
        self._failure: Exception | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def frames(self) -> int:
        """Frames recorded so far."""
        return self._recorder.frames

    def _run(self) -> None:
        try:
            while not self._stop.wait(0.001):
                self._recorder.poll()
        except Exception as error:  # any bus error ends the recording; close() reports it
            self._failure = error

    def close(self, linger_s: float = 0.3) -> Path:
        """Let the last frames arrive, then complete the trace; its path. A recording
        that stopped early is not complete: ``HilError`` names the partial file."""
        time.sleep(linger_s)
        self._halt()
        if self._failure is not None:
            partial = self._recorder.abort()
            raise HilError(
                f"the trace stopped recording ({type(self._failure).__name__}: "
                f"{self._failure}); what it recorded is in {partial}"
            )
        return self._recorder.close()

    def abort(self) -> Path:
        """Stop recording a rehearsal that did not finish; the partial file's path."""
        self._halt()
        return self._recorder.abort()

    def _halt(self) -> None:
        self._stop.set()
        self._thread.join()


def _program_argv(python: str, command: str, *args: str) -> list[str]:
    return [python, "-m", "wsan_nav.tools.cli", command, *args]


class _Rehearsal:
    """The programs of one rehearsal: how each is started, on which channels."""

    def __init__(
        self,
        supervisor: _Supervisor,
        mission_path: Path,
        interface: str,
        channels: dict[str, str],
        python: str,
    ) -> None:
        self.supervisor, self.mission_path, self.python = supervisor, mission_path, python
        self.bus_args = ["--interface", interface]
        self.channel_args = {
            "network": ["--channel", channels["network"]],
            "radio": ["--radio-channel", channels["radio"]],
            "ugv": ["--ugv-channel", channels["ugv"]],
        }

    def start(
        self, name: str, command: str, channels: Sequence[str], *extra: str, **kwargs
    ) -> _Program:
        """Start ``wsan COMMAND`` on ``channels`` with its report in the workdir."""
        report = self.supervisor.workdir / f"{name.replace(' ', '-')}.json"
        args = ["--mission", str(self.mission_path), *self.bus_args]
        for channel in channels:
            args += self.channel_args[channel]
        argv = _program_argv(self.python, command, *args, "--report", str(report), *extra)
        return self.supervisor.start(_Program(name, argv, report, **kwargs))

    def power_on(self, programs: Sequence[_Program]) -> None:
        """Every held program gets its line: the field powers on."""
        for program in programs:
            assert program.process is not None and program.process.stdin is not None
            program.process.stdin.write(b"go\n")
            program.process.stdin.flush()


def run_hil(
    mission_path: Path,
    workdir: Path,
    interface: str = "remote",
    channels: dict[str, str] | None = None,
    node_programs: int = 2,
    trace: Path | None = None,
    timeout_s: float = 600.0,
    log: Callable[[str], None] = lambda text: None,
    python: str = sys.executable,
    watch: str | None = None,
) -> dict:
    """Run the mission in ``mission_path`` as separate programs; the merged summary.

    Order: the master (the time base), then the node programs and the attackers (held
    until all are listening, then powered on together) and, with ``watch`` (HOST:PORT),
    ``wsan watch`` serving the live view there; the plant once the levels settled, and
    the UGV; when the UGV ends, the rest are told to stop, the viewer last.
    """
    mission = load_mission(mission_path)
    check_rehearsable(mission, str(mission_path))
    if trace is not None:
        check_trace_path(trace)
    if interface in IN_PROCESS_INTERFACES:
        raise ValueError(
            f"interface {interface!r} lives inside one process; use remote or socketcan"
        )
    ranges = node_ranges(mission.deployment.n, node_programs)
    workdir.mkdir(parents=True, exist_ok=True)
    supervisor, tap = _Supervisor(workdir, log), None
    try:
        channels = channels or _default_channels(supervisor, interface, python)
        configs = {name: resolve_bus_config(interface, channels[name]) for name in CHANNELS}
        if trace is not None:
            tap = _Tap(trace, configs["network"], configs["ugv"])
        rehearsal = _Rehearsal(supervisor, mission_path, interface, channels, python)
        master = rehearsal.start("master", "master", CHANNELS, "--hold")
        supervisor.wait_for([master], "ready", READY_TIMEOUT_S)
        field = [
            rehearsal.start(
                f"nodes {lo}-{hi}", "node", ["network"], "--nodes", f"{lo}-{hi}", "--hold"
            )
            for lo, hi in ranges
        ]
        nodes = list(field)
        if mission.attacks:
            field.append(rehearsal.start("attackers", "attack", ["network"], "--hold"))
        viewer = None
        if watch is not None:
            viewer = rehearsal.start("watch", "watch", ["network", "ugv"], "--listen", watch)
        supervisor.wait_for(field + ([viewer] if viewer else []), "ready", READY_TIMEOUT_S)
        if viewer is not None:
            log(f"watch at http://{watch}/")
        rehearsal.power_on([master, *field])
        supervisor.wait_for(nodes, "settled", timeout_s)
        log("levels settled")
        plant = rehearsal.start("plant", "plant", CHANNELS)
        supervisor.wait_for([plant], "ready", READY_TIMEOUT_S)
        # status 1: the mission ended without reaching a target
        ugv = rehearsal.start("ugv", "ugv", ["radio", "ugv"], ok_statuses=(0, 1))
        _wait_for_end(supervisor, ugv, timeout_s)
        log(f"ugv finished; stopping the plant and {len(field)} field program(s)")
        for program in [plant, *field, master]:
            supervisor.release(program)
        if tap is not None:
            tap.close()
            tap = None
        if viewer is not None:
            time.sleep(VIEWER_LINGER_S)  # the last frames reach it too
            supervisor.release(viewer)
        summary = _merge(mission, ugv, plant, nodes, [master, *field[len(nodes) :]])
        if viewer is not None:
            summary["watch"] = _viewer_summary(_report(viewer))
        summary["exit_statuses"] = {
            p.name: p.process.returncode for p in supervisor.programs if p.process and p.report
        }
        return summary
    finally:
        if tap is not None:  # a failed run: the trace stays partial, and the error to
            with contextlib.suppress(OSError, can.CanError):  # report is what failed first
                tap.abort()
        supervisor.stop_all()


def _default_channels(supervisor: _Supervisor, interface: str, python: str) -> dict[str, str]:
    if interface == "remote":
        return _start_servers(supervisor, python)
    if interface == "socketcan":
        return dict(SOCKETCAN_CHANNELS)
    raise ValueError(f"give the channels of interface {interface!r}")


def _wait_for_end(supervisor: _Supervisor, ugv: _Program, timeout_s: float) -> None:
    """Until the UGV's program exits; any other program's death is an error."""
    ugv.expected_exit = True
    assert ugv.process is not None
    deadline = time.monotonic() + timeout_s
    while ugv.process.poll() is None:
        supervisor.check()
        if time.monotonic() > deadline:
            raise HilError(f"the mission did not end within {timeout_s:.0f} s")
        time.sleep(0.05)
    supervisor.check()


def _start_servers(supervisor: _Supervisor, python: str) -> dict[str, str]:
    """One python-can-remote server per channel on 127.0.0.1; their addresses."""
    channels = {}
    for name in CHANNELS:
        port = _free_port()
        server = supervisor.start(
            _Program(
                f"{name} bus server",
                [python, "-m", "can_remote", "-i", "virtual", "-c", f"wsan-{name}"]
                + ["-H", "127.0.0.1", "-p", str(port)],
            ),
            stdout_to_log=True,
        )
        _wait_for_port(port, server, READY_TIMEOUT_S)
        channels[name] = f"127.0.0.1:{port}"
        supervisor.log(f"{name} channel: -i remote -c {channels[name]}")
    return channels


def _viewer_summary(report: dict) -> dict:
    """What the live view saw, in a few numbers (its report, in the workdir, has all)."""
    levels = report["levels"]
    return {
        "url": report["url"],
        "frames": report["frames"],
        "pictures": report["pictures"],
        "nodes_with_a_level": sum(level is not None for level in levels),
        "phases": report["phases"],
        "steps": max(0, len(report["path"]) - 1),
    }


def _report(program: _Program) -> dict:
    assert program.report is not None
    try:
        return read_json(program.report, f"the report of {program.name}")
    except InputError as error:
        raise HilError(str(error)) from None


def _merge(
    mission: Mission,
    ugv: _Program,
    plant: _Program,
    nodes: list[_Program],
    others: list[_Program],
) -> dict:
    reports = {p.name: _report(p) for p in [ugv, plant, *nodes, *others] if p.report}
    rows: dict[int, dict] = {}
    for program in nodes:
        for node, entry in reports[program.name]["nodes"].items():
            rows[int(node)] = entry
    deployment = mission.deployment

    def level_list(key: str) -> list[int | None]:
        return [
            None if rows[n][key] in (None, UNASSIGNED_LEVEL) else rows[n][key]
            for n in range(deployment.n)
        ]

    reference = bfs_levels(deployment)
    levels = level_list("level")
    phases = [PhaseRecord(**entry) for entry in reports["ugv"]["phases"]]
    path = [tuple(point) for point in reports["plant"]["path"]]
    log = [tuple(entry) for entry in reports["plant"].get("actuator_log", [])]
    params = mission.params
    field = Field(log, frequency_set(UGV_ID), params.m, params.beacon)
    metrics = path_metrics(mission.start, path, phases, deployment, field)
    master, plant_faults = reports["master"], reports["plant"]
    return {
        "outcome": reports["ugv"]["outcome"],
        "reached": reports["ugv"]["outcome"] == "reached",
        "phases": len(phases),
        "steps": reports["ugv"]["steps"],
        "distance": metrics.distance,
        "shortest": metrics.shortest,
        "R": metrics.R,
        "target": reports["ugv"]["final_b"],
        "lemma1_checked": len(metrics.minima),
        "lemma1_violations": metrics.lemma1_violations,
        "lemma1_field_violations": metrics.field_violations,
        "lemma1_field_checked": metrics.field_checked,
        "phases_not_fully_on": metrics.not_fully_on,
        "levels_match_bfs": all(levels[n] == reference.get(n) for n in range(deployment.n)),
        "node_programs": len(nodes),
        "faults_applied": sorted(
            master["applied"] + plant_faults["applied"], key=lambda f: f["at_ms"]
        ),
        "faults_pending": master["pending"] + plant_faults["pending"],
        "faults_refused": master["refused"] + plant_faults["refused"],
        "never_applied": [
            str(NodeFault(**entry)) for entry in master["pending"] + plant_faults["pending"]
        ],
        **_tx_counters(reports),
        "levels": levels,
        "final_levels": level_list("final_level"),
        "triplets": triplet_rows(phases),
        "path": [list(point) for point in path],
        "minima": metrics.minima,
        "reports": reports,
    }


def _tx_counters(reports: dict[str, dict]) -> dict:
    """What full transmit queues did, over every program (``bus/txretry.py``): the
    retries, the frames given up (lost: the rehearsal is not the mission it was asked
    to run) and which programs gave them up."""
    dropped = {name: report.get("tx_dropped", 0) for name, report in reports.items()}
    return {
        "tx_full_retries": sum(report.get("tx_full_retries", 0) for report in reports.values()),
        "tx_dropped": sum(dropped.values()),
        "tx_dropped_by_program": {name: count for name, count in dropped.items() if count},
    }
