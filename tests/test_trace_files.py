"""Trace files: written atomically, recognisably complete or not, and a ``wsan trace``
that gives the right problems and exit status on hostile files and options.

References are independent of the code under test: the end record's id and payload
are spelled out from the DBC's numbering, counts come from the files' own lines.
"""

from __future__ import annotations

import ast
import json
import os
import random
import resource
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from wsan_nav.bus.factory import resolve_bus_config
from wsan_nav.bus.trace import (
    FORMATS,
    FORMER_END_IDS,
    INCOMPLETE,
    LOG_NAMES,
    NETWORK,
    TRACE_EPOCH_S,
    TraceFrame,
    TraceLayoutError,
    TraceProblem,
    TraceRecorder,
    check_trace_path,
    read_trace,
)
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.cli import main
from wsan_nav.tools.hil.launcher import HilError, _Tap
from wsan_nav.tools.navigate import run_navigation
from wsan_nav.tools.trace.busload import frame_bits
from wsan_nav.tools.trace.records import load
from wsan_nav.tools.trace.replay import replay
from wsan_nav.ugv.plant.deployment import random_deployment

END_ID = (0x2E3 << 17) | 0x1FFFF  # SIM_TRACE_END, sent by SIM_SENDER (the DBC's numbering)
OLD_END_ID = (0x2E3 << 15) | 0x7FFF  # ... in the layout of "wsan-nav 1": 15 sender bits
LEVEL_TYPE = 0x024 << 17  # LEVEL: BO_ 2152202240 in the DBC
NB_IDS_TYPE = 0x010 << 17  # NB_IDS: BO_ 2149580800
BLF_HEADER_BYTES = 144
NO_END = "incomplete trace: no end-of-trace record: cut short, or not recorded by wsan-nav"
CODEC = Codec()


def _cli(capsys, *args) -> tuple[int, str, str]:
    """``wsan`` in this process: exit status, stdout, stderr (argparse exits too)."""
    try:
        status = main([str(arg) for arg in args])
    except SystemExit as exit_:
        status = exit_.code
    out, err = capsys.readouterr()
    return status, out, err


def _problems(path) -> list[str]:
    return [item.message for item in read_trace(path) if isinstance(item, TraceProblem)]


def _frames(path) -> list[TraceFrame]:
    return [item for item in read_trace(path) if isinstance(item, TraceFrame)]


def _record(path: Path, nodes=range(20), extra=()) -> TraceRecorder:
    """A recorder on a private virtual channel that has recorded one LEVEL frame per
    node, then the ``extra`` messages; still open."""
    config = resolve_bus_config("virtual")
    recorder = TraceRecorder(path)
    recorder.tap(config.open(), NETWORK)
    sender = config.open()
    try:
        for node in nodes:
            frame = CODEC.encode("LEVEL", node, Level=node % 7)
            sender.send(
                can.Message(
                    timestamp=0.001 * (node + 1),
                    arbitration_id=frame.can_id,
                    data=frame.data,
                    is_extended_id=True,
                )
            )
        for message in extra:
            sender.send(message)
        recorder.poll()
    finally:
        sender.shutdown()
    return recorder


def _finished_log(tmp_path: Path) -> Path:
    """A complete trace of 20 LEVEL frames, 1 ms apart from 1 ms."""
    path = tmp_path / "small.log"
    _record(path).close()
    return path


def _capped(*argv: str, cap_mb: int = 512) -> subprocess.CompletedProcess:
    """``python argv`` in a child whose address space is capped: code whose memory
    grows with an option's value or a timestamp fails there with MemoryError."""

    def cap() -> None:
        limit = cap_mb * 2**20
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, *argv],
        capture_output=True,
        text=True,
        preexec_fn=cap,
        env=env,
        timeout=600,
    )


def _capped_wsan(*args: str, cap_mb: int = 512) -> subprocess.CompletedProcess:
    return _capped("-m", "wsan_nav.tools.cli", *args, cap_mb=cap_mb)


# --- writing: partial file, end record, rename ------------------------------------------


@pytest.mark.parametrize("suffix", FORMATS)
def test_a_trace_is_written_partial_and_renamed_into_place_with_its_end_record(tmp_path, suffix):
    path = tmp_path / f"run{suffix}"
    recorder = _record(path)
    partial = tmp_path / f"run.{os.getpid()}.partial{suffix}"
    assert recorder.partial == partial and partial.exists() and not path.exists()
    assert recorder.close() == path
    assert path.exists() and not partial.exists()
    with can.LogReader(str(path)) as reader:  # python-can's own reading of the file
        *frames, end = list(reader)
    assert len(frames) == 20
    assert (end.arbitration_id, end.is_extended_id) == (END_ID, True)
    assert bytes(end.data) == struct.pack("<I", 20)
    if suffix == ".log":
        assert end.channel == LOG_NAMES["sim"]
    assert _problems(path) == [] and len(_frames(path)) == 20


@pytest.mark.parametrize("suffix", FORMATS)
def test_abort_keeps_the_previous_trace_and_a_partial_file_reported_incomplete(
    tmp_path, suffix, capsys
):
    path = tmp_path / f"run{suffix}"
    path.write_bytes(b"the previous run's trace")
    recorder = _record(path)
    partial = recorder.abort()
    assert partial == recorder.partial and partial.exists()
    assert path.read_bytes() == b"the previous run's trace"
    assert _problems(partial) == [NO_END]
    assert len(_frames(partial)) == 20
    status, _, err = _cli(capsys, "trace", "stats", partial)
    assert status == 1 and NO_END in err


def test_the_first_of_close_and_abort_decides(tmp_path):
    aborted = _record(tmp_path / "a.log")
    partial = aborted.abort()
    assert aborted.close() == partial and aborted.abort() == partial
    assert partial.exists() and not (tmp_path / "a.log").exists()
    closed = _record(tmp_path / "b.log")
    path = closed.close()
    assert closed.abort() == path == tmp_path / "b.log" and not closed.partial.exists()
    closed.poll()  # a runtime observer polling after the end writes nothing
    assert _problems(path) == []


# --- a real run, interrupted -------------------------------------------------------------


def _navigate(trace: Path, *more: str) -> subprocess.Popen:
    """``wsan navigate`` (400 nodes) recording ``trace``, SIGINT as in a terminal."""
    return subprocess.Popen(
        [sys.executable, "-m", "wsan_nav.tools.cli", "navigate", "--nodes", "400"]
        + ["--trace", str(trace), *more],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished 400-node ``wsan navigate`` (run.log, run.json), and a finished
    100-node run recorded in every format (small.log, small.asc, ...)."""
    folder = tmp_path_factory.mktemp("finished")
    run = _navigate(folder / "run.log", "--scenario-out", str(folder / "run.json"))
    deployment = random_deployment(100, 400, 300, density=10, seed=3, resample=True)
    for suffix in FORMATS:
        run_navigation(
            deployment, resolve_bus_config(), "sched", 3, trace_path=folder / f"small{suffix}"
        )
    _, err = run.communicate(timeout=600)
    assert run.returncode == 0, err
    return folder


def test_finished_runs_are_complete_in_every_format(finished, capsys):
    reference = [(f.can_id, f.data) for f in _frames(finished / "small.log")]
    assert len(reference) > 500  # a small mission: every channel, many frames
    for suffix in FORMATS:
        trace = finished / f"small{suffix}"
        assert _problems(trace) == [], suffix
        assert [(f.can_id, f.data) for f in _frames(trace)] == reference, suffix
        assert _cli(capsys, "trace", "stats", trace)[0] == 0, suffix
    assert not list(finished.glob("*.partial.*"))
    assert _problems(finished / "run.log") == []
    status, out, _ = _cli(
        capsys, "trace", "verify", finished / "run.log", "--scenario", finished / "run.json"
    )
    assert status == 0, out


def _partial_ready(partial: Path, suffix: str) -> bool:
    """The child has written frames to its partial file (a BLF starts with a header)."""
    try:
        size = partial.stat().st_size
    except FileNotFoundError:
        return False
    return size > (BLF_HEADER_BYTES if suffix == ".blf" else 0)


@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_an_interrupted_run_leaves_the_previous_trace_and_an_incomplete_partial(
    tmp_path, finished, number, capsys
):
    runs = {}
    for suffix in FORMATS:
        trace = tmp_path / f"run{suffix}"
        shutil.copyfile(finished / f"small{suffix}", trace)  # the previous run's trace
        runs[suffix] = _navigate(trace)
    waiting, deadline = set(FORMATS), time.monotonic() + 300
    while waiting:
        for suffix in sorted(waiting):
            child = runs[suffix]
            assert child.poll() is None, f"{suffix}: the run ended before it was signalled"
            if _partial_ready(tmp_path / f"run.{child.pid}.partial{suffix}", suffix):
                child.send_signal(number)
                waiting.discard(suffix)
        assert time.monotonic() < deadline, f"no partial file for {sorted(waiting)}"
        time.sleep(0.01)
    for suffix, child in runs.items():
        child.communicate(timeout=120)
        assert child.returncode != 0, suffix
        trace = tmp_path / f"run{suffix}"
        assert trace.read_bytes() == (finished / f"small{suffix}").read_bytes(), suffix
        partial = tmp_path / f"run.{child.pid}.partial{suffix}"
        assert partial.exists(), f"{suffix}: no partial file left"
        assert any(p.startswith("incomplete trace") for p in _problems(partial)), suffix
        status, _, err = _cli(capsys, "trace", "stats", partial)
        assert status == 1 and "incomplete trace" in err, suffix
        status, out, _ = _cli(
            capsys, "trace", "verify", partial, "--scenario", finished / "run.json"
        )
        assert status == 1 and "incomplete trace" in out, suffix


@pytest.mark.parametrize("suffix", FORMATS)
def test_a_trace_cut_in_half_is_incomplete(tmp_path, finished, suffix, capsys):
    whole = (finished / f"small{suffix}").read_bytes()
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(whole[: len(whole) // 2])
    assert any(p.startswith("incomplete trace") for p in _problems(cut))
    status, _, err = _cli(capsys, "trace", "stats", cut)
    assert status == 1 and "incomplete trace" in err


# --- reading: the end record -------------------------------------------------------------


def _edit(path: Path, out: Path, change) -> Path:
    out.write_text("\n".join(change(path.read_text().splitlines())) + "\n")
    return out


def test_the_end_record_must_be_last_once_and_count_the_frames(tmp_path):
    trace = _finished_log(tmp_path)
    lines = trace.read_text().splitlines()
    assert len(lines) == 21 and f" {LOG_NAMES['sim']} {END_ID:08X}#14000000" in lines[-1]
    dropped = _edit(trace, tmp_path / "dropped.log", lambda ls: ls[:5] + ls[6:])
    assert _problems(dropped) == [
        "incomplete trace: the end-of-trace record counts 20 frames, 19 read"
    ]
    later = f"({TRACE_EPOCH_S + 1}.000000) net {LEVEL_TYPE | 5:08X}#0300 R"
    appended = _edit(trace, tmp_path / "appended.log", lambda ls: ls + [later])
    assert _problems(appended) == ["incomplete trace: 1 frames after the end-of-trace record"]
    twice = _edit(trace, tmp_path / "twice.log", lambda ls: ls + ls)
    assert _problems(twice) == [
        "timestamp 0.001 s is before the previous 0.02 s",
        "incomplete trace: 21 frames after the end-of-trace record",
    ]
    short = _edit(trace, tmp_path / "short.log", lambda ls: ls[:-1] + [ls[-1][:-4] + " R"])
    assert _problems(short) == [NO_END]  # the id with a wrong payload is a frame, not the end
    assert len(_frames(short)) == 21


def test_traces_of_other_tools_have_no_end_record(tmp_path, capsys):
    candump = tmp_path / "candump.log"
    candump.write_text(
        f"(1.000000) can0 {LEVEL_TYPE | 5:08X}#0300\n(1.000100) can0 {LEVEL_TYPE | 6:08X}#0400\n"
    )
    assert _problems(candump) == [NO_END]
    logged = tmp_path / "logger.asc"
    with can.Logger(str(logged)) as writer:  # what python -m can.logger writes
        writer.on_message_received(
            can.Message(timestamp=1.0, arbitration_id=LEVEL_TYPE | 5, data=b"\x03\x00")
        )
    assert _problems(logged) == [NO_END]
    status, _, err = _cli(capsys, "trace", "stats", candump)
    assert status == 1 and err.strip().endswith(NO_END)


def _in_former_layout(trace: Path, out: Path) -> Path:
    """``trace``'s frames at the ids of the layout "wsan-nav 1" (bits 28..15 the type,
    14..0 the sender: UGV 32766, UGV2 32765, SIM_SENDER 32767), written as ``out``."""
    with can.LogReader(str(trace)) as reader, can.Logger(str(out)) as writer:
        for message in reader:
            kind, sender = message.arbitration_id >> 17, message.arbitration_id & 0x1FFFF
            old_sender = sender if sender < 0x1FFFC else sender - 0x1FFFF + 0x7FFF
            message.arbitration_id = kind << 15 | old_sender
            writer.on_message_received(message)
    return out


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".csv", ".trc"])
def test_a_trace_of_the_former_layout_is_refused_in_one_line_naming_it(
    tmp_path, finished, suffix, capsys
):
    """Its ids name other messages and senders here (its NB_ACTUATE would read as
    UGV_OFF_AUTH): no verdict, an error naming the file and both layouts; a .log is
    refused before a frame is decoded, another format when its end record is reached
    (what came before it was reported as it was read)."""
    old = _in_former_layout(finished / "run.log", tmp_path / f"old{suffix}")
    assert _frames(finished / "run.log")  # the same frames in this layout: read
    assert FORMER_END_IDS == {OLD_END_ID: "wsan-nav 1"}
    with pytest.raises(TraceLayoutError, match="wsan-nav 1 .15 sender bits.*wsan-nav 2"):
        _frames(old)
    for command in (["decode"], ["stats"], ["verify", "--scenario", finished / "run.json"]):
        status, out, err = _cli(capsys, "trace", command[0], old, *command[1:])
        assert status == 2, (command, err)
        last = err.splitlines()[-1]
        assert f"{old}: recorded with the frame ids of wsan-nav 1 (15 sender bits)" in last
        if suffix == ".log" or command[0] != "decode":
            assert out == "" and err == last + "\n", command


def test_the_end_record_is_no_record_and_is_never_replayed(tmp_path, capsys):
    trace = _finished_log(tmp_path)
    with can.LogReader(str(trace)) as reader:
        assert [m.arbitration_id for m in reader][-1] == END_ID  # in the file, ...
    records, problems = load(trace)  # ... but not a record
    assert problems == [] and len(records) == 20
    assert {r.name for r in records} == {"LEVEL"}
    status, out, _ = _cli(capsys, "trace", "decode", trace)
    assert status == 0 and len(out.splitlines()) == 20 and "SIM_TRACE_END" not in out
    config = resolve_bus_config("virtual")
    listener = config.open()
    try:
        sent, problems = replay(trace, config, realtime=False)
        received = []
        while (message := listener.recv(timeout=0)) is not None:
            received.append(message.arbitration_id)
    finally:
        listener.shutdown()
    assert sent == 20 and problems == [] and END_ID not in received and len(received) == 20


def test_the_rehearsal_tap_writes_its_trace_the_same_way(tmp_path):
    network, internal = resolve_bus_config("virtual"), resolve_bus_config("virtual")
    range_frame = CODEC.encode("SIM_RANGE", 0x1FFFF, Node=4, InRange=1)
    level = CODEC.encode("LEVEL", 4, Level=2)
    move = CODEC.encode("MOVE_CMD", 0, Seq=0, Heading=0, Distance=1024)
    for name, finish in (("closed.log", "close"), ("aborted.log", "abort")):
        path = tmp_path / name
        tap = _Tap(path, network, internal)
        senders = [network.open(), internal.open()]
        try:
            for bus, frame in zip(
                [senders[0], senders[0], senders[1]], [level, range_frame, move], strict=True
            ):
                bus.send(can.Message(arbitration_id=frame.can_id, data=frame.data))
            deadline = time.monotonic() + 30
            while tap.frames < 3 and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            for bus in senders:
                bus.shutdown()
        written = tap.abort() if finish == "abort" else tap.close(linger_s=0)
        channels = [f.channel for f in _frames(written)]
        assert channels == ["net", "sim", "ugv"], name
        if finish == "close":
            assert written == path and _problems(path) == []
        else:
            assert written.name == f"aborted.{os.getpid()}.partial.log"
            assert not path.exists() and _problems(written) == [NO_END]


class _Opening:
    """A bus configuration that keeps the buses it opens (to break one under a tap)."""

    def __init__(self) -> None:
        self.config, self.buses = resolve_bus_config("virtual"), []

    def open(self) -> can.BusABC:
        self.buses.append(self.config.open())
        return self.buses[-1]


def test_a_rehearsal_tap_whose_bus_dies_leaves_a_partial_and_says_so(tmp_path, monkeypatch):
    thread_errors = []
    monkeypatch.setattr(threading, "excepthook", thread_errors.append)
    network, internal = _Opening(), _Opening()
    path = tmp_path / "hil.log"
    tap = _Tap(path, network, internal)
    sender = network.config.open()
    try:
        frame = CODEC.encode("LEVEL", 4, Level=2)
        sender.send(can.Message(arbitration_id=frame.can_id, data=frame.data))
        deadline = time.monotonic() + 30
        while tap.frames < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        sender.shutdown()
    network.buses[0].shutdown()  # as when its bus server dies: the next read raises
    with pytest.raises(HilError, match="the trace stopped recording") as raised:
        tap.close(linger_s=0.1)
    partial = tmp_path / f"hil.{os.getpid()}.partial.log"
    assert str(partial) in str(raised.value) and not path.exists()
    assert _problems(partial) == [NO_END] and len(_frames(partial)) == 1
    assert thread_errors == []


# --- CAN FD is not classic CAN -----------------------------------------------------------


@pytest.mark.parametrize("suffix", FORMATS)
def test_can_fd_and_oversized_frames_are_problems_not_frames(tmp_path, suffix):
    fd = can.Message(
        timestamp=1.0, arbitration_id=LEVEL_TYPE | 9, is_fd=True, data=bytes(range(12))
    )
    path = tmp_path / f"fd{suffix}"
    _record(path, nodes=[1], extra=[fd]).close()
    items = list(read_trace(path))
    frames = [i for i in items if isinstance(i, TraceFrame)]
    problems = [i.message for i in items if isinstance(i, TraceProblem)]
    assert [f.can_id for f in frames] == [LEVEL_TYPE | 1]
    if suffix == ".trc":  # python-can's TRC writer drops CAN FD frames: the count tells
        assert problems == ["incomplete trace: the end-of-trace record counts 2 frames, 1 read"]
    else:
        assert len(problems) == 1 and problems[0].startswith("CAN FD frame: not classic CAN")


def test_fd_lines_and_more_than_8_bytes_are_not_classic_can(tmp_path):
    log = tmp_path / "fd.log"
    log.write_text(
        "(1.0) can0 00480005##1AABB\n"  # candump's CAN FD line
        "(1.1) can0 00480005#00112233445566778899\n"  # 10 bytes in a classic line
        "(1.2) can0 00480005#0300\n"
    )
    problems = _problems(log)
    assert [p.startswith("CAN FD frame: not classic CAN") for p in problems] == [
        True,
        True,
        False,
    ]
    assert problems[-1] == NO_END and len(_frames(log)) == 1
    csv = tmp_path / "fd.csv"
    csv.write_text(
        "timestamp,arbitration_id,extended,remote,error,dlc,data\n"
        "1.0,0x00480005,1,0,0,12,AAECAwQFBgcICQoL\n"
    )
    assert _problems(csv)[0] == "CAN FD frame: not classic CAN (12 data bytes)"
    trc = tmp_path / "fd.trc"
    trc.write_text(
        ";$FILEVERSION=2.1\n;$STARTTIME=45000.0\n;$COLUMNS=N,O,T,B,I,d,R,L,D\n"
        "      1         0.000 FD  1  0120009 Rx -  9    " + " ".join(["AA"] * 12) + "\n"
    )
    assert _problems(trc)[0] == "CAN FD frame: not classic CAN (FD flag)"


# --- bus load: memory bounded by the trace -----------------------------------------------


def test_bus_load_has_one_window_per_window_with_frames():
    probe = (
        "from wsan_nav.tools.trace.busload import bus_load\n"
        "print(bus_load([(0.0005, 100), (0.0007, 50), (1e8, 100)], 1_000_000, 1e-6))\n"
    )
    result = _capped("-c", probe)  # 1e14 windows from the first frame to the last
    assert result.returncode == 0, result.stderr[-500:]
    windows = ast.literal_eval(result.stdout)  # (start, load) pairs
    assert len(windows) == 3
    assert [load for _, load in windows] == pytest.approx([100.0, 50.0, 100.0])
    assert windows[-1][0] == pytest.approx(1e8)


def test_stats_mean_and_peak_from_the_frames(tmp_path, capsys):
    path = tmp_path / "load.log"
    lines = [
        "(0.000100) net 00480005#0300",
        "(0.000200) net 00480006#0400",
        "(5.000100) net 00480007#0500",
    ]
    path.write_text("\n".join(lines) + "\n")
    status, out, _ = _cli(
        capsys, "trace", "stats", path, "--json", "--bitrate", "125k", "--window", "0.01"
    )
    assert status == 1  # no end record
    load = json.loads(out)["bus_load"]["net"]["125000"]
    bits = [
        frame_bits(LEVEL_TYPE | sender, True, data)
        for sender, data in ((5, b"\x03\x00"), (6, b"\x04\x00"), (7, b"\x05\x00"))
    ]
    assert load["peak"] == pytest.approx((bits[0] + bits[1]) / (125_000 * 0.01))
    # over the windows from the one the first frame began in (0.72 ms on the wire before
    # 0.1 ms: the window from -0.01 s) to the last that holds a frame: -0.01 .. 5.01 s
    assert load["mean"] == pytest.approx(sum(bits) / 125_000 / 5.02)
    assert load["mean"] <= load["peak"]


def test_the_mean_load_never_exceeds_the_peak(tmp_path, capsys):
    # frames packed into one window near its end: over the first-to-last timestamps the
    # "mean" was above the busiest window
    path = tmp_path / "packed.log"
    stamps = [0.0099, 0.0100, 0.0101]
    path.write_text("".join(f"({t:.6f}) net 00480005#0300\n" for t in stamps))
    status, out, _ = _cli(capsys, "trace", "stats", path, "--json", "--window", "0.01")
    assert status == 1  # no end record
    for at_bitrate in json.loads(out)["bus_load"]["net"].values():
        assert at_bitrate["mean"] <= at_bitrate["peak"] + 1e-12


def _jumped(finished: Path, tmp_path: Path) -> Path:
    """The finished trace with one more line, at 1e8 s (on the trace's clock)."""
    jumped = tmp_path / "jump.log"
    jumped.write_text(
        (finished / "run.log").read_text()
        + f"({TRACE_EPOCH_S + 100_000_000}.000000) net {LEVEL_TYPE | 5:08X}#0100 R\n"
    )
    return jumped


def test_hostile_stats_options_and_timestamps_stay_within_memory(tmp_path, finished, capsys):
    trace = finished / "run.log"
    status, _, err = _cli(capsys, "trace", "stats", trace, "--window", "1e-9")
    assert status == 2, err[-500:]
    assert len(err.strip().splitlines()) == 1 and "--window" in err
    jumped = _jumped(finished, tmp_path)
    for window in ("0.01", "1e-6"):  # 1e10 and 1e14 windows from the first frame to the last
        result = _capped_wsan("trace", "stats", str(jumped), "--window", window)
        assert result.returncode == 1, result.stderr[-500:]
        assert "Traceback" not in result.stderr
        assert "incomplete trace: 1 frames after the end-of-trace record" in result.stderr
        first = float(jumped.read_text().split(")", 1)[0][1:]) - TRACE_EPOCH_S
        assert f"over {1e8 - first:.3f} s" in result.stdout


# --- output to a closed pipe -------------------------------------------------------------


def test_decode_into_a_closed_pipe_ends_quietly(finished):
    child = subprocess.Popen(
        [sys.executable, "-m", "wsan_nav.tools.cli", "trace", "decode", str(finished / "run.log")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert child.stdout.readline()  # like `| head -1`
    child.stdout.close()
    err = child.stderr.read()
    assert child.wait(timeout=120) == 128 + signal.SIGPIPE
    assert err == b""


# --- options ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args, option",
    [
        (["decode", "{trace}", "--message", "NOPE"], "--message"),
        (["decode", "{trace}", "--node", "-1"], "--node"),
        (["decode", "{trace}", "--since", "nan"], "--since"),
        (["decode", "{trace}", "--until", "nan"], "--until"),
        (["decode", "{trace}", "--since", "5", "--until", "2"], "--since"),
        (["replay", "{trace}", "--only", "foo"], "--only"),
        (["stats", "{trace}", "--window", "inf"], "--window"),
        (["stats", "{trace}", "--bitrate", "1e400k"], "--bitrate"),
        (["stats", "{trace}", "--nodes", "0"], "--nodes"),
    ],
)
def test_bad_filters_and_options_are_refused_in_one_line(tmp_path, capsys, args, option):
    trace = _finished_log(tmp_path)
    status, out, err = _cli(capsys, "trace", *[a.format(trace=trace) for a in args])
    assert status == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and option in err, err


def test_an_unknown_message_lists_the_dbcs(tmp_path, capsys):
    _, _, err = _cli(capsys, "trace", "decode", _finished_log(tmp_path), "--message", "NOPE")
    for name in ("LEVEL", "NB_IDS", "ADC_SAMPLE", "SIM_EVENT"):
        assert name in err
    assert "SIM_TRACE_END" not in err  # never a record


def test_filters_that_match_nothing_say_so(finished, capsys):
    trace = finished / "run.log"
    lines = trace.read_text().splitlines()
    ids = [line.split()[2].split("#")[0] for line in lines]
    nb_ids = sum(int(i, 16) & ~0x1FFFF == NB_IDS_TYPE for i in ids)
    node = next(n for n in range(17, 400) if f"{NB_IDS_TYPE | n:08X}" not in ids)
    status, out, err = _cli(capsys, "trace", "decode", trace, "--node", node, "--message", "NB_IDS")
    assert (status, out) == (1, "")
    assert err.strip() == f"no frame matches --node {node} --message NB_IDS"
    status, out, _ = _cli(capsys, "trace", "decode", trace, "--message", "NB_IDS")
    assert status == 0 and len(out.splitlines()) == nb_ids > 0
    status, out, err = _cli(capsys, "trace", "replay", trace, "--fast", "--only", "sim")
    assert status == 1 and err.strip() == "no frame matches --only sim"


# --- hostile files -----------------------------------------------------------------------


def _writer_only(path: Path) -> Path:
    """What python-can writes with no frame: the format's header alone."""
    can.Logger(str(path)).stop()
    return path


HOSTILE = {
    "garbage.log": lambda p: p.write_bytes(random.Random(1).randbytes(200_000)),
    "nul.log": lambda p: p.write_bytes(b"\0" * 5000 + b"\n(1.0) can0 00480005#03\0\0\n"),
    "garbage.asc": lambda p: p.write_bytes(random.Random(2).randbytes(50_000)),
    "garbage.trc": lambda p: p.write_bytes(b"\0" * 1000 + random.Random(3).randbytes(50_000)),
    "garbage.blf": lambda p: p.write_bytes(b"LOGG" + random.Random(4).randbytes(50_000)),
    "notblf.blf": lambda p: p.write_bytes(random.Random(5).randbytes(1000)),
    "empty.log": lambda p: p.write_bytes(b""),
    "empty.blf": lambda p: p.write_bytes(b""),
    "header.csv": _writer_only,
    "header.asc": _writer_only,
    "header.trc": _writer_only,
    "header.blf": _writer_only,
    "wrong-header.csv": lambda p: p.write_text("time,id,data\n1.0,0x00480005,AwA=\n"),
}


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_hostile_files_give_problems_and_exit_1(tmp_path, capsys, name):
    path = tmp_path / name
    HOSTILE[name](path)
    problems = _problems(path)
    assert problems and problems[-1].startswith("incomplete trace"), problems
    if name.startswith("wrong-header"):
        assert problems[0].startswith("not a python-can CSV header")
    for command in ("stats", "decode"):
        status, _, err = _cli(capsys, "trace", command, path)
        assert status == 1 and "incomplete trace" in err, (command, err[-300:])


def test_timestamps_going_backwards_are_a_problem(tmp_path):
    trace = _finished_log(tmp_path)
    swapped = _edit(trace, tmp_path / "back.log", lambda ls: [ls[1], ls[0], *ls[2:]])
    assert _problems(swapped) == ["timestamp 0.001 s is before the previous 0.002 s"]
    assert len(_frames(swapped)) == 20


def test_a_huge_line_is_skipped_in_bounded_memory(tmp_path):
    trace = _finished_log(tmp_path)
    lines = trace.read_text().splitlines()
    huge = tmp_path / "huge.log"
    with huge.open("w") as out:
        out.write("\n".join(lines[:3]) + "\n")
        for _ in range(64):  # 64 MiB without a newline
            out.write("A" * 2**20)
        out.write("\n" + "\n".join(lines[3:]) + "\n")
    result = _capped_wsan("trace", "stats", str(huge), cap_mb=400)
    assert result.returncode == 1, result.stderr[-500:]
    assert result.stderr.strip() == "line 4: line longer than 4096 characters"
    assert "frames           20 " in result.stdout


@pytest.mark.parametrize("args", [["stats", "{dir}"], ["decode", "{dir}"], ["stats", "run.xyz"]])
def test_a_directory_or_an_unknown_suffix_is_one_line_and_exit_2(tmp_path, capsys, args):
    folder = tmp_path / "folder.log"
    folder.mkdir()
    status, _, err = _cli(capsys, "trace", *[a.format(dir=folder) for a in args])
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert ("is a directory" in err) == (args[1] == "{dir}")


def test_decode_streams_a_million_lines_in_flat_memory(tmp_path):
    big = tmp_path / "big.log"
    with big.open("w") as out:
        for i in range(1_000_000):
            out.write(f"({i / 1000:.6f}) can0 {LEVEL_TYPE | (i % 400):08X}#{i % 7:02X}00\n")
    result = _capped_wsan("trace", "decode", str(big), "--node", "0", cap_mb=400)
    assert result.returncode == 1, result.stderr[-500:]
    assert result.stderr.strip() == f"line 1000001: {NO_END}"
    assert len(result.stdout.splitlines()) == 2500


@pytest.fixture(scope="module")
def mission_log(tmp_path_factory) -> Path:
    """A small mission's trace as ``.log``: frames on all three channels."""
    return _small_mission(tmp_path_factory.mktemp("convert") / "run.log")


def _small_mission(path: Path) -> Path:
    """A 40-node mission recorded to ``path`` by ``wsan navigate`` in a child process."""
    status = subprocess.run(
        [sys.executable, "-m", "wsan_nav.tools.cli", "navigate", "--nodes", "40",
         "--area", "250x180", "--resample", "--seed", "2", "--trace", str(path)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert status.returncode == 0, status.stderr
    return path


def _channels(path: Path) -> list[tuple[int, str]]:
    return [(f.can_id, f.channel) for f in read_trace(path) if isinstance(f, TraceFrame)]


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".trc", ".csv"])
def test_can_logconvert_there_and_back_keeps_the_channel_split(mission_log, suffix, tmp_path):
    """python-can's own converter, ``.log`` -> each format -> ``.log``: every frame
    keeps its channel (net, ugv; the end record, on sim, keeps the trace complete)."""
    original = _channels(mission_log)
    assert {channel for _, channel in original} == {"net", "ugv"}
    there, back = tmp_path / f"run{suffix}", tmp_path / "back.log"
    for source, target in ((mission_log, there), (there, back)):
        _logconvert(source, target)
        assert _channels(target) == original, target.name
        assert _problems(target) == [], target.name


@pytest.mark.parametrize("source, target", [(".blf", ".asc"), (".asc", ".blf"), (".blf", ".trc")])
def test_can_logconvert_between_numbered_formats_keeps_the_split(
    mission_log, source, target, tmp_path
):
    """Numbered formats to each other (not from ``.trc``: python-can reads its channels
    from 1 and writes the others' from 0, one channel up; the README says so)."""
    first, second = tmp_path / f"run{source}", tmp_path / f"again{target}"
    for inp, out in ((mission_log, first), (first, second)):
        _logconvert(inp, out)
    assert _channels(second) == _channels(mission_log)


def _logconvert(source: Path, target: Path) -> None:
    """``python -m can.logconvert source target`` in a child process, which must succeed."""
    converted = subprocess.run(
        [sys.executable, "-m", "can.logconvert", str(source), str(target)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert converted.returncode == 0, converted.stderr


def _timed(path: Path) -> list[tuple]:
    return [
        (f.can_id, f.channel, f.data, f.timestamp)
        for f in read_trace(path)
        if isinstance(f, TraceFrame)
    ]


def test_a_mission_records_to_gzip_and_reads_back(mission_log, tmp_path):
    path = _small_mission(tmp_path / "run.log.gz")
    assert _problems(path) == [] and not list(tmp_path.glob("*partial*"))
    assert _timed(path) == _timed(mission_log)


def test_an_mf4_made_by_can_logconvert_reads_back(mission_log, tmp_path, children_with_asammdf):
    """MF4 (asammdf) as can.logconvert writes it reads back as the .log it came from."""
    mf4 = tmp_path / "run.mf4"
    _logconvert(mission_log, mf4)
    reference, again = _timed(mission_log), _timed(mf4)
    assert [row[:3] for row in again] == [row[:3] for row in reference]
    assert all(abs(a[3] - r[3]) <= 1e-4 for a, r in zip(again, reference, strict=True))
    assert _problems(mf4) == []


def test_a_mission_records_mf4_as_its_log_would_read(mission_log, tmp_path, children_with_asammdf):
    path = _small_mission(tmp_path / "run.mf4")
    assert _problems(path) == [] and not list(tmp_path.glob("*partial*"))
    reference, again = _timed(mission_log), _timed(path)
    assert [row[:3] for row in again] == [row[:3] for row in reference]  # channels too
    assert all(abs(a[3] - r[3]) <= 1e-4 for a, r in zip(again, reference, strict=True))


def test_an_interrupted_mf4_recording_leaves_its_partial_log(tmp_path):
    recorder = _record(tmp_path / "run.mf4")
    partial = recorder.abort()
    assert partial.suffix == ".log" and not (tmp_path / "run.mf4").exists()
    assert len(_frames(partial)) == 20 and any(INCOMPLETE in p for p in _problems(partial))


def test_candump_lines_are_read_from_standard_input(mission_log):
    piped = subprocess.run(
        [sys.executable, "-m", "wsan_nav.tools.cli", "trace", "stats", "-", "--json"],
        input=mission_log.read_text(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert piped.returncode == 0, piped.stderr
    assert json.loads(piped.stdout)["frames"] == len(_timed(mission_log))
    live = "(1.000000) vcan0 00480005#0300\n(1.000100) vcan0 00480006#0400\n"  # candump -L
    decoded = subprocess.run(
        [sys.executable, "-m", "wsan_nav.tools.cli", "trace", "decode", "-"],
        input=live, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert decoded.stdout.count(" LEVEL ") == 2 and " net " in decoded.stdout
    assert decoded.returncode == 1 and "no end-of-trace record" in decoded.stderr


def test_mf4_without_asammdf_is_refused_naming_it(tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "asammdf" else real(name, *a)
    )
    with pytest.raises(ValueError, match="asammdf"):
        check_trace_path(tmp_path / "run.mf4", reading=True)


def _child_has_asammdf() -> bool:
    probe = "import can.io.mf4 as mf4; print(mf4.asammdf is not None)"
    child = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    return child.stdout.strip() == "True"


def test_children_run_without_asammdf_unless_a_test_asks(request):
    """The suite's children run as a plain install's (tests/conftest.py); the MF4 tests
    get asammdf back, or they would test nothing."""
    assert not _child_has_asammdf()
    request.getfixturevalue("children_with_asammdf")
    assert _child_has_asammdf()


@pytest.mark.parametrize(
    "argv",
    [["levels", "--nodes", "40"], ["navigate", "--nodes", "40", "--area", "200x150"]],
)
def test_any_command_into_a_closed_pipe_ends_quietly(argv):
    """Every subcommand, not only the trace's: ``wsan levels | head`` with the reader gone
    before the summary is printed exits as SIGPIPE would, with nothing on stderr."""
    child = subprocess.Popen(
        [sys.executable, "-m", "wsan_nav.tools.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    child.stdout.close()  # the only reader, gone before the child can have written
    err = child.stderr.read()
    assert child.wait(timeout=300) == 128 + signal.SIGPIPE
    assert err == b""
