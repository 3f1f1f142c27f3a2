"""The live view: ``wsan watch`` on a rehearsal's buses, ``wsan hil --watch``, and
``wsan navigate --watch``. A viewer must see every frame, must not change the run it
watches, and must skip pictures rather than queue frames."""

from __future__ import annotations

import io
import json
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import can
import numpy as np
import pytest
from PIL import Image

from tests.conftest import run_main
from wsan_nav.bus.channels import NETWORK
from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.trace import TRACE_EPOCH_S
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.view.live import LiveView, serve
from wsan_nav.tools.view.state import Field

CODEC = Codec()
WSAN = [sys.executable, "-m", "wsan_nav.tools.cli"]


def _get(url: str, timeout: float = 5.0) -> bytes:
    with urllib.request.urlopen(url, timeout=timeout) as reply:
        return reply.read()


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _level_frame(node: int, level: int) -> can.Message:
    frame = CODEC.encode("LEVEL", node, Level=level)
    return can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=True)


def _line_field(n: int) -> Field:
    positions = np.column_stack([np.arange(n) * 10.0, np.zeros(n)])
    return Field(
        positions=positions, field_nodes=n, rc=15.0, width=10.0 * n, height=10.0,
        targets=frozenset({0}), attackers={}, start=None, step=1.0, listeners=8, bitrates={},
        max_level=n,
    )  # fmt: skip


class _Poller:
    """Asks a view's page for pictures as a browser would, while a run goes on."""

    def __init__(self, url: str) -> None:
        self.url, self.pictures, self.states = url, [], []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            try:
                self.pictures.append(_get(self.url + "frame.png"))
                self.states.append(json.loads(_get(self.url + "state.json")))
            except OSError:
                continue  # not up yet, or gone

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def test_the_view_takes_every_frame_and_draws_only_the_newest_state():
    """20,000 frames sent while pictures are asked for as fast as possible: every frame
    is in the state (levels as sent), and pictures are far fewer than frames."""
    config = resolve_bus_config("virtual")
    n = 200
    view = LiveView(_line_field(n), fps=20.0)
    view.tap(config.open(), NETWORK)
    sender = config.open()
    sent = {}
    drawing = threading.Event()

    def draw() -> None:
        while not drawing.is_set():
            view.png()

    painter = threading.Thread(target=draw)
    painter.start()
    try:
        for k in range(20_000):
            node, level = k % n, (k * 7) % 50
            sender.send(_level_frame(node, level))
            sent[node] = level
            if k % 500 == 0:
                view.poll()
        view.poll()
    finally:
        drawing.set()
        painter.join()
        sender.shutdown()
        view.close()
    assert view.state.frames == 20_000
    assert [int(level) for level in view.state.levels] == [sent[node] for node in range(n)]
    assert 1 <= view.pictures < 20_000 / 10


def test_a_page_serves_the_newest_picture_and_its_numbers():
    view = LiveView(_line_field(5), fps=30.0)
    config = resolve_bus_config("virtual")
    view.tap(config.open(), NETWORK)
    sender = config.open()
    server = serve(view, "127.0.0.1", 0)
    url = f"http://127.0.0.1:{server.server_address[1]}/"
    try:
        assert b"frame.png" in _get(url)
        sender.send(_level_frame(3, 2))
        time.sleep(0.05)
        view.poll()
        state = json.loads(_get(url + "state.json"))
        assert state["levels"] == [None, None, None, 2, None] and state["frames"] == 1
        picture = Image.open(io.BytesIO(_get(url + "frame.png")))
        assert picture.size == view._figure.canvas.get_width_height()
        with pytest.raises(urllib.error.HTTPError):
            _get(url + "nothing")
    finally:
        server.shutdown()
        sender.shutdown()
        view.close()


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--listen", "host:port", "--listen"),
        ("--fps", "0", "--fps"),
        ("--fps", "100", "--fps"),
        ("--idle", "-1", "--idle"),
        ("--save", "picture.jpg", "--save"),
    ],
)
def test_bad_watch_options_are_one_line_errors(tmp_path, capsys, option, value, message):
    mission = tmp_path / "m.json"
    assert (
        run_main(
            ["hil", "--nodes", "30", "--seed", "2", "--resample", "--mission-out", mission], capsys
        )[0]
        == 0
    )
    argv = [
        "watch",
        "--mission",
        mission,
        "--channel",
        "x",
        option,
        tmp_path / value if option == "--save" else value,
    ]
    status, out, err = run_main(argv, capsys)
    assert status == 2
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_watch_refuses_a_missing_mission_and_a_busy_port(tmp_path, capsys):
    status, _, err = run_main(
        ["watch", "--mission", tmp_path / "none.json", "--channel", "x"], capsys
    )
    assert status == 2 and "none.json" in err and len(err.strip().splitlines()) == 1
    mission = tmp_path / "m.json"
    run_main(
        ["hil", "--nodes", "30", "--seed", "2", "--resample", "--mission-out", mission], capsys
    )
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        argv = ["watch", "--mission", mission, "--interface", "virtual", "--channel", "w"]
        status, _, err = run_main([*argv, "--listen", f"127.0.0.1:{port}"], capsys)
    assert status == 2 and "Address already in use" in err and "Traceback" not in err


def _watched_navigation(
    tmp_path: Path, name: str, *extra: str
) -> tuple[subprocess.CompletedProcess, list, float]:
    argv = [*WSAN, "navigate", "--nodes", "150", "--seed", "4", "--resample"]
    argv += ["--trace", str(tmp_path / f"{name}.log"), *extra]
    began = time.monotonic()
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    poller = None
    if "--watch" in extra:
        line = process.stderr.readline()
        url = re.search(r"http://\S+/", line).group(0)
        poller = _Poller(url)
    out, err = process.communicate(timeout=300)
    wall = time.monotonic() - began
    if poller is not None:
        poller.stop()
    return subprocess.CompletedProcess(argv, process.returncode, out, err), poller, wall


def test_navigate_watch_serves_the_run_paced_and_leaves_it_byte_for_byte_the_same(tmp_path):
    plain, _, _ = _watched_navigation(tmp_path, "plain")
    speed = 2.0
    watched, poller, wall = _watched_navigation(
        tmp_path, "watched", "--watch", "127.0.0.1:0", "--watch-speed", str(speed)
    )
    assert plain.returncode == watched.returncode == 0, watched.stderr
    assert (tmp_path / "plain.log").read_bytes() == (tmp_path / "watched.log").read_bytes()
    last = float((tmp_path / "plain.log").read_text().splitlines()[-1].split(")")[0][1:])
    last -= TRACE_EPOCH_S  # the emulated time (the file stamps from TRACE_EPOCH_S)
    assert wall >= last / speed  # held back to the wall clock, at the speed asked
    frames = [state["frames"] for state in poller.states]
    assert len(frames) >= 3 and frames == sorted(frames) and frames[-1] > frames[0]
    assert all(Image.open(io.BytesIO(picture)).size[0] > 100 for picture in poller.pictures)


def _servers(count: int = 3) -> tuple[list[subprocess.Popen], list[str]]:
    ports = [_free_port() for _ in range(count)]
    servers = [
        subprocess.Popen(
            [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", f"watch-{port}"]
            + ["-H", "127.0.0.1", "-p", str(port)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for port in ports
    ]
    for port in ports:
        deadline = time.monotonic() + 60
        while True:
            with socket.socket() as probe:
                if probe.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert time.monotonic() < deadline, "the python-can-remote server did not start"
            time.sleep(0.1)
    return servers, [f"127.0.0.1:{port}" for port in ports]


def _rehearse(mission: Path, channels: list[str], trace: Path, *extra: str) -> tuple[dict, float]:
    network, radio, ugv = channels
    argv = [*WSAN, "hil", "--mission", str(mission), "--channel", network]
    argv += ["--radio-channel", radio, "--ugv-channel", ugv, "--trace", str(trace), "--json"]
    began = time.monotonic()
    done = subprocess.run([*argv, *extra], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout), time.monotonic() - began


def test_watch_follows_a_100_node_rehearsal_which_is_the_same_with_and_without_it(
    tmp_path, rehearsal_beside_others, capsys
):
    """One rehearsal alone, then the same mission with two viewers: ``wsan watch``
    attached from outside (its page polled throughout) and ``wsan hil --watch``. The
    rehearsal's levels, triplets, path and outcome are the same; each viewer saw the
    levels, phases and path the rehearsal reports."""
    mission = tmp_path / "m.json"
    argv = ["hil", "--nodes", "100", "--seed", "2", "--resample", "--mission-out", mission]
    assert run_main(argv, capsys)[0] == 0
    servers, channels = _servers()
    try:
        alone, alone_s = _rehearse(mission, channels, tmp_path / "alone.log")
        port = _free_port()
        report = tmp_path / "watch.json"
        viewer = subprocess.Popen(
            [*WSAN, "watch", "--mission", str(mission), "--channel", channels[0]]
            + ["--ugv-channel", channels[2], "--listen", f"127.0.0.1:{port}"]
            + ["--report", str(report), "--save", str(tmp_path / "last.png")],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert viewer.stdout.readline().startswith("wsan watch: http://")
        assert viewer.stdout.readline().strip() == "ready"
        poller = _Poller(f"http://127.0.0.1:{port}/")
        watched, watched_s = _rehearse(
            mission, channels, tmp_path / "watched.log", "--watch", "127.0.0.1:0"
        )
        poller.stop()
        viewer.send_signal(signal.SIGTERM)  # how a viewer is ended: it reports, exit 0
        assert viewer.wait(60) == 0, viewer.stderr.read()
    finally:
        for server in servers:
            server.terminate()
            server.wait(30)
    print(f"rehearsal alone {alone_s:.1f} s, watched {watched_s:.1f} s")
    for key in ("outcome", "phases", "steps", "final_levels", "triplets", "levels_match_bfs"):
        assert watched[key] == alone[key], key
    path = json.loads((tmp_path / "watched.json").read_text())["navigation"]["path"]
    assert path == json.loads((tmp_path / "alone.json").read_text())["navigation"]["path"]
    seen = json.loads(report.read_text())
    assert seen["ended"] == "stopped" and seen["problems"] == 0
    assert seen["levels"] == watched["final_levels"]
    assert seen["phases"] == watched["phases"]
    assert np.allclose(seen["path"], path)
    assert len(poller.pictures) >= 5 and seen["pictures"] >= 5
    assert watched["watch"]["nodes_with_a_level"] == 100
    assert watched["watch"]["phases"] == watched["phases"]
    assert watched["watch"]["steps"] == watched["steps"]
    Image.open(tmp_path / "last.png").verify()
