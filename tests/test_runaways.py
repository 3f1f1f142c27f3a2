"""Runaways: a run the system will not give threads, a viewer's client that hangs up
early, an animation too long to hold in memory or to stop. Each must end in one line (or
none), with nothing left behind and nothing else said."""

from __future__ import annotations

import io
import json
import socket
import struct
import subprocess
import sys
import textwrap
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageSequence

from tests.conftest import run_main
from tests.test_watch import _line_field
from wsan_nav.tools.view.animate import WRITERS
from wsan_nav.tools.view.live import LiveView, serve

# ``wsan`` in a child process whose ``threading.Thread.start`` refuses, as the system
# does past its limit (``ulimit -u``, ``ulimit -v``), every thread after the first LIMIT
_REFUSING = textwrap.dedent(
    """
    import sys, threading
    from wsan_nav.tools.cli import main

    limit, started, start = int(sys.argv[1]), [], threading.Thread.start

    def refusing(thread):
        if len(started) >= limit:
            raise RuntimeError("can't start new thread")
        started.append(thread.name)
        start(thread)

    threading.Thread.start = refusing
    status = main(sys.argv[2:])
    alive = [t.name for t in threading.enumerate() if t.name.startswith("device-")]
    print("threads left running:", alive, file=sys.stderr)
    sys.exit(status)
    """
)


def _refused_run(tmp_path: Path, limit: int, *argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", _REFUSING, str(limit), *argv],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )


# 1. the threaded runtime, refused threads


@pytest.mark.parametrize("limit", [0, 12, 31], ids=["first", "in-the-flood", "the-ugvs"])
def test_threads_the_system_refuses_end_the_run_in_one_line_every_bus_closed(limit, tmp_path):
    # 30 nodes: threads 0-29 flood (Algorithm 1's run), 30-32 the UGV's (the next run)
    argv = ["navigate", "--runtime", "threads", "--nodes", "30", "--trace", "t.log"]
    done = _refused_run(tmp_path, limit, *argv, "--scenario-out", "s.json")
    *said, left = done.stderr.strip().splitlines()
    assert done.returncode == 2 and done.stdout == "", done.stderr
    assert left == "threads left running: []"  # every device thread started was joined
    # one line (no traceback, no "RadioBus was not properly shut down": every bus closed)
    [line] = said
    assert line.startswith("wsan navigate: error: --runtime threads: ") and (
        f"device thread {limit + 1} of " in line and "can't start new thread" in line
    ), line
    # the trace stays partial (no end record, never renamed into place); no scenario
    [partial] = [p.name for p in tmp_path.iterdir()]
    assert partial.startswith("t.") and partial.endswith(".partial.log"), partial


def test_levels_with_threads_refused_says_so_in_one_line(tmp_path):
    done = _refused_run(tmp_path, 5, "levels", "--runtime", "threads", "--nodes", "30")
    *said, left = done.stderr.strip().splitlines()
    assert done.returncode == 2 and left == "threads left running: []", done.stderr
    [line] = said
    assert "--runtime threads" in line and "device thread 6 of 30" in line, line


def test_a_watched_run_refused_its_servers_thread_says_so_in_one_line(tmp_path):
    argv = ["navigate", "--runtime", "threads", "--nodes", "30", "--watch", "127.0.0.1:0"]
    done = _refused_run(tmp_path, 0, *argv)
    *said, left = done.stderr.strip().splitlines()
    assert done.returncode == 2 and left == "threads left running: []", done.stderr
    assert said == [
        "wsan navigate: error: --watch: the system would not start the view's server "
        "(can't start new thread)"
    ]


def test_a_watched_run_refused_a_device_thread_closes_its_view_too(tmp_path):
    argv = ["navigate", "--runtime", "threads", "--nodes", "30", "--watch", "127.0.0.1:0"]
    done = _refused_run(tmp_path, 4, *argv)  # the view's server, then 3 device threads
    *said, left = done.stderr.strip().splitlines()
    assert done.returncode == 2 and left == "threads left running: []", done.stderr
    [watching, line] = said
    assert watching.startswith("wsan navigate: watch at http://127.0.0.1:"), watching
    assert "--runtime threads" in line and "device thread 4 of " in line, line


# ``wsan`` in a child process whose node firmware runs out of memory at its LIMIT-th loop
_OUT_OF_MEMORY = textwrap.dedent(
    """
    import sys, threading
    from wsan_nav.firmware.node import NodeFirmware
    from wsan_nav.tools.cli import main

    limit, loops, loop = int(sys.argv[1]), [], NodeFirmware.loop

    def starved(firmware):
        loops.append(None)
        if len(loops) >= limit:
            raise MemoryError
        loop(firmware)

    NodeFirmware.loop = starved
    status = main(sys.argv[2:])
    alive = [t.name for t in threading.enumerate() if t.name.startswith("device-")]
    print("threads left running:", alive, file=sys.stderr)
    sys.exit(status)
    """
)


def test_a_device_thread_out_of_memory_ends_the_run_in_one_line(tmp_path):
    argv = ["navigate", "--runtime", "threads", "--nodes", "30", "--trace", "t.log"]
    done = subprocess.run(
        [sys.executable, "-c", _OUT_OF_MEMORY, "50", *argv],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert done.returncode == 2 and done.stdout == "", done.stderr
    assert done.stderr.splitlines() == [
        "wsan navigate: error: out of memory",
        "threads left running: []",
    ]
    [partial] = [p.name for p in tmp_path.iterdir()]
    assert partial.endswith(".partial.log"), partial


# 2. the live view, clients that hang up


def _hang_up(port: int, path: str, reset: bool) -> None:
    """Ask for ``path`` and close before reading the answer: a plain close (the
    server's writes then break its pipe) or, ``reset``, an RST (its reads and writes
    then find the connection reset)."""
    with socket.create_connection(("127.0.0.1", port)) as client:
        if reset:
            client.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        client.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode())


def _requests_in_progress() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if "process_request_thread" in t.name]


@pytest.mark.parametrize("reset", [False, True], ids=["closed", "reset"])
def test_clients_that_hang_up_early_are_no_error_and_the_next_is_served(reset, capfd):
    view = LiveView(_line_field(5), fps=1000.0)  # a picture drawn afresh for each request
    server = serve(view, "127.0.0.1", 0)
    port = server.server_address[1]
    url = f"http://127.0.0.1:{port}/"
    try:
        for index in range(30):
            _hang_up(port, ["/frame.png", "/state.json", "/"][index % 3], reset)
        deadline = time.monotonic() + 120  # only a hang takes that long
        while _requests_in_progress() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _requests_in_progress() == []
        with urllib.request.urlopen(url + "frame.png", timeout=60) as reply:
            assert Image.open(io.BytesIO(reply.read())).size == view._figure.image().shape[1::-1]
        with urllib.request.urlopen(url + "state.json", timeout=60) as reply:
            assert json.loads(reply.read())["levels"] == [None] * 5
    finally:
        server.shutdown()
        server.server_close()
        view.close()
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_a_watched_run_serves_on_after_clients_hang_up_and_says_nothing_of_them(tmp_path):
    argv = ["navigate", "--nodes", "30", "--watch", "127.0.0.1:0", "--watch-speed", "0.001"]
    child = subprocess.Popen(  # paced to a crawl: it runs until stopped
        [sys.executable, "-m", "wsan_nav.tools.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    try:
        watching = child.stderr.readline()
        url = watching.strip().rsplit(" ", 1)[-1]
        assert url.startswith("http://127.0.0.1:"), watching
        port = int(url.rstrip("/").rsplit(":", 1)[1])
        for index in range(20):
            _hang_up(port, ["/frame.png", "/state.json"][index % 2], reset=index % 4 < 2)
        with urllib.request.urlopen(url + "frame.png", timeout=60) as reply:
            assert Image.open(io.BytesIO(reply.read())).format == "PNG"
        with urllib.request.urlopen(url + "state.json", timeout=60) as reply:
            assert len(json.loads(reply.read())["levels"]) == 30
        child.terminate()
        out, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
    assert child.returncode == 143 and out == "", err
    assert err == "wsan navigate: interrupted\n"  # and nothing of the clients


# 3. the animation, in memory that does not grow with its frames

# a GIF of FRAMES synthetic 880x560 frames (a fixed noisy background, a square that moves,
# a few held still) through the GIF writer; prints the process's peak RSS in kB
_GIF_OF = textwrap.dedent(
    """
    import resource, sys
    from pathlib import Path
    import numpy as np
    from wsan_nav.tools.view.animate import WRITERS

    frames, out = int(sys.argv[1]), Path(sys.argv[2])
    background = np.random.default_rng(1).integers(0, 256, (560, 880, 4), dtype=np.uint8)
    background[..., 3] = 255
    writer = WRITERS[".gif"](out, 10.0)
    for index in range(frames):
        picture = background.copy()
        column = 10 * (index // 2 % 80)  # each position twice: an unchanged frame
        picture[100:160, column : column + 60, :3] = (200, 30, 30)
        writer.add(picture, index / 10)
    writer.close()
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    """
)


def _gif_peak_kb(frames: int, out: Path) -> int:
    done = subprocess.run(
        [sys.executable, "-c", _GIF_OF, str(frames), str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0 and done.stderr == "", done.stderr
    return int(done.stdout)


def test_a_gifs_memory_does_not_grow_with_its_frames(tmp_path):
    few, many = 40, 400
    small = _gif_peak_kb(few, tmp_path / "few.gif")
    large = _gif_peak_kb(many, tmp_path / "many.gif")
    # each of 360 more frames held would be a palette image of 880x560 bytes: 170 MB more
    assert large - small < 880 * 560 * (many - few) / 1024 / 10, (small, large)
    with Image.open(tmp_path / "many.gif") as gif:
        durations = [frame.info["duration"] for frame in ImageSequence.Iterator(gif)]
        assert gif.n_frames == many // 2 and set(durations) == {200}  # repeats merged
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB")).astype(int)
    column = 10 * ((many - 1) // 2 % 80)  # the square where it went last, and not before
    assert (np.abs(last[100:160, column : column + 60] - (200, 30, 30)) <= 2).all()
    assert (np.abs(last[100:160, column - 10 : column] - (200, 30, 30)) > 2).any(axis=2).all()


def test_a_gif_frame_held_longer_than_a_gif_can_say_is_split_not_an_overflow(tmp_path):
    fps, out = 0.002, tmp_path / "slow.gif"  # 500 s a frame; a GIF's lasts 655.35 s at most
    writer = WRITERS[".gif"](out, fps)
    still = np.full((20, 30, 4), 255, dtype=np.uint8)
    for _ in range(3):  # one picture for 1,500 s, then another for 500 s
        writer.add(still, 0.0)
    moved = still.copy()
    moved[5:10, 5:10, :3] = 0
    writer.add(moved, 0.0)
    writer.close()
    with Image.open(out) as gif:
        frames = [
            (f.info["duration"], np.asarray(f.convert("RGB"))) for f in ImageSequence.Iterator(gif)
        ]
    assert [duration for duration, _ in frames] == [655_350, 655_350, 189_300, 500_000]
    assert all((picture == 255).all() for _, picture in frames[:3])
    assert (frames[-1][1] == moved[..., :3]).all()


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("run")
    trace, scenario = folder / "run.log", folder / "run.json"
    argv = ["navigate", "--nodes", "30", "--trace", trace, "--scenario-out", scenario]
    done = subprocess.run(
        [sys.executable, "-m", "wsan_nav.tools.cli", *map(str, argv)], capture_output=True
    )
    assert done.returncode == 0
    return trace, scenario


def test_a_gif_too_slow_for_a_gifs_frames_is_refused_in_one_line(small_run, tmp_path, capsys):
    trace, scenario = small_run
    argv = ["trace", "animate", trace, "--scenario", scenario, "-o", tmp_path / "slow.gif"]
    status, out, err = run_main([*argv, "--fps", "0.001"], capsys)
    assert status == 2 and out == "" and list(tmp_path.iterdir()) == []
    assert err.startswith("wsan trace: error: --fps 0.001: ") and err.count("\n") == 1, err
