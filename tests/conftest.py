"""Shared helpers: independent references computed from geometry, not from project code."""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from wsan_nav.bus.factory import BusConfig, resolve_bus_config

WITHOUT_ASAMMDF = Path(__file__).with_name("without_asammdf")


def _python_path(*folders) -> str:
    return os.pathsep.join([*map(str, folders), *filter(None, [os.environ.get("PYTHONPATH")])])


@pytest.fixture(autouse=True, scope="session")
def children_without_asammdf():
    """Child processes (``wsan`` commands, rehearsal programs) run without asammdf, as a
    plain install does: python-can imports it on ``import can``, 0.6 s per child. Set
    here, in the process that runs the tests (an xdist worker has asammdf itself)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("PYTHONPATH", _python_path(WITHOUT_ASAMMDF))
        yield


@pytest.fixture
def children_with_asammdf(monkeypatch):
    """For a test whose child process reads or writes MF4."""
    paths = os.environ["PYTHONPATH"].split(os.pathsep)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in paths if p != str(WITHOUT_ASAMMDF)))


def _rehearsal_lock(tmp_path_factory, mode: int):
    root = tmp_path_factory.getbasetemp().parent  # the same for every xdist worker
    with (root / "rehearsal.lock").open("w") as lock:
        fcntl.flock(lock, mode)
        yield
        fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.fixture
def one_rehearsal_at_a_time(tmp_path_factory):
    """Run an authenticated multi-program rehearsal alone: no other rehearsal beside it.

    A rehearsal is some six processes on the wall clock; two at once on CI's two
    cores starve each other until frames wait past SecOC's freshness window (measured:
    a tenth of them dropped as stale), and the rehearsal no longer equals the
    in-process run. One rehearsal beside an in-process test keeps up (measured: no
    stale frame with a core kept busy)."""
    yield from _rehearsal_lock(tmp_path_factory, fcntl.LOCK_EX)


@pytest.fixture
def rehearsal_beside_others(tmp_path_factory):
    """A rehearsal without freshness (the paper's mode) may run beside another such
    one, never beside an authenticated one (``one_rehearsal_at_a_time``)."""
    yield from _rehearsal_lock(tmp_path_factory, fcntl.LOCK_SH)


#: SocketCAN's vcan0-vcan2 (inside ``tools/vcan-vm.sh``); CI's VM run sets
#: WSAN_REQUIRE_VCAN=1 so that a missing interface fails instead of skipping
HAVE_VCAN = all(Path(f"/sys/class/net/vcan{i}").exists() for i in range(3))
needs_vcan = pytest.mark.skipif(
    not HAVE_VCAN, reason="needs SocketCAN vcan0-vcan2 (run inside tools/vcan-vm.sh)"
)


def require_vcan() -> None:
    """Fail a SocketCAN test module at import where CI promised vcan and there is none."""
    if os.environ.get("WSAN_REQUIRE_VCAN") and not HAVE_VCAN:
        raise RuntimeError("WSAN_REQUIRE_VCAN is set but vcan0-vcan2 do not exist")


def mission_file_refusal(mission, path: Path, key: str, value) -> str:
    """Write ``mission`` to ``path`` with its ``mission.<key>`` set to ``value``; loading
    it must be refused in one line naming the file. Returns the message."""
    from wsan_nav.tools.mission import load_mission, write_mission
    from wsan_nav.ugv.plant.deployment import DeploymentError

    write_mission(mission, path)
    document = json.loads(path.read_text())
    document["mission"][key] = value
    path.write_text(json.dumps(document))
    with pytest.raises(DeploymentError) as error:
        load_mission(path)
    message = str(error.value)
    assert str(path) in message and "\n" not in message, message
    return message


def rehearsal_programs_refuse(path: Path, capsys, why: str) -> None:
    """Each rehearsal program (node, plant, UGV) refuses the mission file ``path``,
    exit 2, naming it and ``why``."""
    every = ("channel", "radio-channel", "ugv-channel")
    programs = {
        "node": ("--nodes", "0-99", "--channel=net"),
        "plant": tuple(f"--{name}={name}" for name in every),
        "ugv": tuple(f"--{name}={name}" for name in every[1:]),
    }
    for program, options in programs.items():
        argv = [program, *options, "--mission", path, "--interface", "virtual"]
        status, _, err = run_main(argv, capsys)
        assert status == 2 and why in err and str(path) in err, err


def geometric_graph(positions: np.ndarray, rc: float) -> nx.Graph:
    """Brute-force unit-disk graph: every pair compared (no grid, no project code)."""
    positions = np.asarray(positions, dtype=float)
    diff = positions[:, None, :] - positions[None, :, :]
    close = np.sqrt((diff**2).sum(axis=2)) <= rc * (1 + 1e-9)
    graph = nx.Graph()
    graph.add_nodes_from(range(len(positions)))
    rows, cols = np.nonzero(np.triu(close, k=1))
    graph.add_edges_from(zip(rows.tolist(), cols.tolist(), strict=True))
    return graph


def reference_levels(positions: np.ndarray, rc: float, targets) -> dict[int, int]:
    """Hop distance to the nearest target, by networkx shortest paths on the brute-force graph."""
    graph = geometric_graph(positions, rc)
    graph.add_edges_from(("super", t) for t in targets)
    lengths = nx.single_source_shortest_path_length(graph, "super")
    return {node: length - 1 for node, length in lengths.items() if node != "super"}


@pytest.fixture
def bus_config() -> BusConfig:
    """A private virtual channel for one test."""
    return resolve_bus_config("virtual")


def run_main(argv: list[str], capsys) -> tuple[int, str, str]:
    """``wsan`` in this process (``main(argv)``): exit status, stdout, stderr. Much
    quicker than a child process where only the command line's handling is tested."""
    from wsan_nav.tools.cli import main

    try:
        status = main([str(arg) for arg in argv])
    except SystemExit as stop:  # argparse
        status = stop.code
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def wsan(*args: str, **options) -> subprocess.CompletedProcess:
    """Run the ``wsan`` command line in a child process (text output captured)."""
    options.setdefault("timeout", 300)
    return subprocess.run(
        [sys.executable, "-m", "wsan_nav.tools.cli", *args],
        capture_output=True,
        text=True,
        **options,
    )


class ListHal:
    """A firmware HAL over Python lists: ``inbox`` to receive, ``sent`` of what was sent.

    The clock is ``now``, set by the test; with ``tick_ms`` every ``recv`` moves it on.
    """

    def __init__(self, frames=(), tick_ms: int = 0) -> None:
        self.inbox, self.sent, self.now, self.tick_ms = list(frames), [], 0, tick_ms

    def recv(self):
        self.now += self.tick_ms
        return self.inbox.pop(0) if self.inbox else None

    def send(self, frame):
        self.sent.append(frame)

    def millis(self):
        return self.now

    def actuator_on(self, frequency):
        pass

    def actuator_off(self):
        pass


def children(pid: int) -> set[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    found = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.add(int(entry.name))
    return found


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"
