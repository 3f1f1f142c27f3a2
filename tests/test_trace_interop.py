"""Traces of other tools and through other tools: ``trace stats`` on any capture
(python-can's writers, can-utils), bounded memory on a gzip bomb, can-utils'
``log2asc``/``asc2log`` round trips that still verify, and ``.mf4`` bus channels that
asammdf can select one by one."""

from __future__ import annotations

import gzip
import json
import random
import re
import shutil
import subprocess
import sys
from collections import Counter
from decimal import Decimal
from pathlib import Path

import can
import pytest

from tests.test_trace_files import _cli
from wsan_nav.bus.trace import TRACE_EPOCH_S, TraceFrame, read_trace
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.trace.records import MAX_FRAMES_VARIABLE

CODEC = Codec()
NOW = 1_766_000_000.0  # a time of day (December 2025), as a capture of a real bus has
needs_can_utils = pytest.mark.skipif(
    shutil.which("log2asc") is None or shutil.which("asc2log") is None,
    reason="needs can-utils' log2asc and asc2log (apt-get install can-utils)",
)



def _capture(seed: int, count: int = 300) -> list[can.Message]:
    """Frames of another bus: random standard and extended ids and payloads on two
    channels (0 and 1), from a time of day, no end record."""
    rng = random.Random(seed)
    ids = [(rng.getrandbits(29), True) for _ in range(6)]
    ids += [(rng.getrandbits(11), False) for _ in range(6)]
    frames, now = [], NOW
    for _ in range(count):
        can_id, extended = rng.choice(ids)
        now += rng.choice((0.0005, 0.001, 0.002))
        frames.append(
            can.Message(
                timestamp=round(now, 6),
                arbitration_id=can_id,
                is_extended_id=extended,
                data=rng.randbytes(rng.randint(0, 8)),
                channel=rng.choice((0, 1)),
                is_rx=True,
            )
        )
    return frames


def _write(path: Path, frames: list[can.Message], names=("can0", "can1")) -> Path:
    """``frames`` through python-can's writer of the format (a ``.log``'s channels by
    ``names``, as ``can.logger`` on those buses writes them)."""
    with can.Logger(str(path)) as writer:
        for frame in frames:
            if path.suffix == ".log":
                frame = can.Message(**{**_fields(frame), "channel": names[frame.channel]})
            writer.on_message_received(frame)
    return path


def _fields(frame: can.Message) -> dict:
    return {
        "timestamp": frame.timestamp,
        "arbitration_id": frame.arbitration_id,
        "is_extended_id": frame.is_extended_id,
        "data": frame.data,
        "channel": frame.channel,
        "is_rx": True,
    }


def _id_text(frame) -> str:
    return f"{frame.arbitration_id:0{8 if frame.is_extended_id else 3}X}"


# --- stats on any capture ------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".csv", ".trc"])
def test_stats_of_a_capture_of_another_bus_needs_no_scenario(tmp_path, capsys, suffix):
    """Frame counts, per-id rates, duration and bus load of a capture that holds no
    frame of ours and no end record; the wsan-specific parts are left out, said so."""
    frames = _capture(seed=len(suffix))
    path = _write(tmp_path / f"capture{suffix}", frames)
    status, out, err = _cli(capsys, "trace", "stats", path, "--json", "--bitrate", "500k")
    assert status == 0, err[-400:]
    data = json.loads(out)
    assert data["frames"] == len(frames) and data["problems"] == []
    assert "a capture of another bus" in data["note"] and "none expected" in data["note"]
    duration = frames[-1].timestamp - frames[0].timestamp
    assert data["duration_s"] == pytest.approx(duration, abs=2e-6)
    per_id = Counter()
    for key, rates in data["by_id"].items():
        per_id[key.split()[1]] += rates["frames"]
        assert rates["per_s"] == pytest.approx(rates["frames"] / duration, rel=1e-4)
    assert per_id == Counter(_id_text(f) for f in frames)
    loads = data["bus_load"]
    assert sum(load["500000"]["frames"] for load in loads.values()) == len(frames)
    if suffix == ".log":  # the buses as the capture names them
        names = [("can0", "can1")[f.channel] for f in frames]
        assert data["channels"] == dict(Counter(names))
        pairs = {(name, _id_text(f)) for name, f in zip(names, frames, strict=True)}
        assert len(data["by_id"]) == len(pairs)
    status, out, _ = _cli(capsys, "trace", "stats", path)
    assert status == 0 and "note             a capture of another bus" in out
    assert f"by id            {len(data['by_id'])} ids" in out and "by phase" not in out


@needs_can_utils
def test_stats_of_a_capture_made_with_can_utils(tmp_path, capsys):
    """asc2log's ``.log`` (candump's format, stamped at its time of day, can0/can1)."""
    frames = _capture(seed=9)
    asc = _write(tmp_path / "capture.asc", frames)
    log = tmp_path / "capture.log"
    subprocess.run(["asc2log", "-I", asc, "-O", log], check=True, capture_output=True)
    status, out, err = _cli(capsys, "trace", "stats", log, "--json")
    assert status == 0, err[-400:]
    data = json.loads(out)
    assert data["frames"] == len(frames)
    assert data["channels"] == dict(Counter(f"can{f.channel}" for f in frames))
    duration = frames[-1].timestamp - frames[0].timestamp
    assert data["duration_s"] == pytest.approx(duration, abs=2e-6)


def test_a_capture_is_told_from_a_trace_of_ours_by_most_of_its_frames(tmp_path, capsys):
    """Most frames ours (a candump of a run, or a cut trace): no end record is a
    problem, and so is each frame not in the DBC; most not ours: a capture, noted."""
    frame = CODEC.encode("LEVEL", 5, Level=3)
    level = can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=True)
    ours = [
        can.Message(**{**_fields(level), "timestamp": NOW + 1 + i / 1000, "channel": 0})
        for i in range(9)
    ]
    for others, status_wanted in ((8, 1), (10, 0)):
        path = tmp_path / f"mixed{others}.log"
        _write(path, _capture(seed=1, count=others) + ours, ("vcan0",) * 2)
        status, out, err = _cli(capsys, "trace", "stats", path)
        assert status == status_wanted, err
        if status:
            assert err.splitlines()[-1].endswith("no end-of-trace record: cut short, or not "
                                                 "recorded by wsan-nav")  # fmt: skip
            assert len(err.splitlines()) == others + 1 and "LEVEL 9" in out
        else:
            assert err == "" and "note             a capture of another bus: 9 of 19" in out


# --- a gzip bomb ---------------------------------------------------------------------------

LEVEL_LINE = f"({TRACE_EPOCH_S}.000000) net0 {CODEC.encode('LEVEL', 3, Level=0).can_id:08X}#0000\n"


def _bomb(path: Path, lines: int) -> Path:
    """A ``.log.gz`` of ``lines`` copies of one frame: a few KB on disk."""
    with gzip.open(path, "wt", compresslevel=9) as out:
        for _ in range(lines // 1000):
            out.write(LEVEL_LINE * 1000)
    return path


@pytest.fixture(scope="module")
def scenario(tmp_path_factory) -> Path:
    """A small mission's scenario (verify reads it before the trace) and trace."""
    folder = tmp_path_factory.mktemp("mission")
    subprocess.run(
        [sys.executable, "-m", "wsan_nav.tools.cli", "navigate", "--nodes", "40",
         "--area", "250x180", "--resample", "--seed", "2", "--trace", folder / "run.log",
         "--scenario-out", folder / "run.json"],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    return folder / "run.json"


def test_verify_refuses_a_trace_past_the_frame_limit_in_one_line(
    tmp_path, capsys, monkeypatch, scenario
):
    bomb = _bomb(tmp_path / "bomb.log.gz", 3000)
    monkeypatch.setenv(MAX_FRAMES_VARIABLE, "2000")
    status, out, err = _cli(capsys, "trace", "verify", bomb, "--scenario", scenario)
    assert status == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    assert str(bomb) in err and "more than 2,000 frames" in err and MAX_FRAMES_VARIABLE in err
    monkeypatch.setenv(MAX_FRAMES_VARIABLE, "3001")  # at the limit (and "incomplete"): verified
    status, out, _ = _cli(capsys, "trace", "verify", bomb, "--scenario", scenario)
    assert status == 1 and "FAIL" in out
    for bad in ("0", "-5", "many", "1e9"):
        monkeypatch.setenv(MAX_FRAMES_VARIABLE, bad)
        status, _, err = _cli(capsys, "trace", "verify", bomb, "--scenario", scenario)
        assert status == 2 and len(err.strip().splitlines()) == 1, err
        assert MAX_FRAMES_VARIABLE in err


def _peak_rss_mb(*args: str) -> float:
    """Peak resident memory of ``wsan args`` in a child process, in MB: its VmHWM, which
    starts again at exec (``getrusage``'s maximum keeps the forking test process's)."""
    code = (
        "import re, sys\n"
        "from wsan_nav.tools.cli import main\n"
        "status = main(sys.argv[1:])\n"
        "with open('/proc/self/status') as status:\n"
        "    print(re.search(r'VmHWM:\\s+(\\d+) kB', status.read()).group(1), file=sys.stderr)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=900
    )
    assert "Traceback" not in result.stderr, result.stderr[-500:]
    return int(result.stderr.strip().splitlines()[-1]) / 1024


def test_stats_of_a_gzip_bomb_streams_in_flat_memory(tmp_path):
    """Ten times the frames, the same peak memory (a list of records grew by about
    0.7 KB a frame: 100 MB more here)."""
    small, big = _bomb(tmp_path / "small.log.gz", 15_000), _bomb(tmp_path / "big.log.gz", 150_000)
    assert big.stat().st_size < 20_000
    grown = _peak_rss_mb("trace", "stats", str(big)) - _peak_rss_mb("trace", "stats", str(small))
    assert grown < 25, f"{grown:.0f} MB more for ten times the frames"


# --- can-utils round trips -----------------------------------------------------------------


@pytest.fixture(scope="module")
def mission(scenario) -> tuple[Path, Path]:
    return scenario.with_name("run.log"), scenario


def _verify(capsys, trace: Path, scenario: Path, *more) -> tuple[int, str]:
    status, out, _ = _cli(capsys, "trace", "verify", trace, "--scenario", scenario, *more)
    return status, out


def _timed(path: Path) -> list[tuple]:
    return [(f.can_id, f.data, f.timestamp) for f in read_trace(path) if isinstance(f, TraceFrame)]


@needs_can_utils
def test_log2asc_and_asc2log_round_trips_verify(mission, tmp_path, capsys):
    """log2asc writes one header (not one per frame in the first second) and the
    frames' times from the first frame; asc2log stamps them at its time of day (the
    .asc's date, or now): both read back as the trace, and verify passes."""
    trace, scenario = mission
    asc, back = tmp_path / "run.asc", tmp_path / "back.log"
    subprocess.run(["log2asc", "-I", trace, "-O", asc, "net0", "ugv1", "sim2"], check=True)
    assert asc.read_text().count("date ") == 1
    subprocess.run(["asc2log", "-I", asc, "-O", back], check=True, capture_output=True)
    assert float(back.read_text()[1:].split(")")[0]) > 1e9  # at a time of day
    for converted in (asc, back):
        assert _timed(converted) == _timed(trace), converted.name
        status, out = _verify(capsys, converted, scenario)
        assert status == 0 and " 0 failed" in out, (converted.name, out)


def _retimed(path: Path, out: Path, change) -> Path:
    """``path`` with each line's timestamp (as an exact decimal) changed by ``change``
    (line number, timestamp)."""
    lines = path.read_text().splitlines()
    stamped = re.compile(r"^\((\d+\.\d+)\)")
    out.write_text(
        "\n".join(
            stamped.sub(lambda m, i=i: f"({change(i, Decimal(m.group(1))):.6f})", line)
            for i, line in enumerate(lines)
        )
        + "\n"
    )
    return out


@needs_can_utils
def test_verify_still_checks_the_time_of_a_round_tripped_trace(mission, tmp_path, capsys):
    """Read from its first frame, a trace on another clock keeps every check of time
    but its start: one frame moved out of the run still fails; and a trace on the
    emulation's clock shifted whole is not taken for another clock's."""
    trace, scenario = mission
    asc, back = tmp_path / "run.asc", tmp_path / "back.log"
    subprocess.run(["log2asc", "-I", trace, "-O", asc, "net0", "ugv1", "sim2"], check=True)
    subprocess.run(["asc2log", "-I", asc, "-O", back], check=True, capture_output=True)
    last = len(back.read_text().splitlines()) - 2  # the last frame before the end record
    late = _retimed(back, tmp_path / "late.log", lambda i, t: t + (1 if i == last else 0))
    status, out = _verify(capsys, late, scenario)
    assert status == 1 and "FAIL  time order" in out
    shifted = _retimed(trace, tmp_path / "shifted.log", lambda i, t: t + Decimal("0.5"))
    status, out = _verify(capsys, shifted, scenario)
    assert status == 1 and "FAIL  time order" in out


def test_wsan_stamps_from_its_epoch_and_reads_from_0(mission):
    """The trace's first frame is at TRACE_EPOCH_S in the file (log2asc starts there),
    at 0 when read; the times between frames are the file's, to the microsecond."""
    trace, _ = mission
    stamps = [Decimal(line[1:].split(")")[0]) for line in trace.read_text().splitlines()]
    assert stamps[0] == TRACE_EPOCH_S
    read = [f.timestamp for f in read_trace(trace) if isinstance(f, TraceFrame)]
    assert read == [float(s - TRACE_EPOCH_S) for s in stamps[:-1]]


# --- .mf4 bus channels ---------------------------------------------------------------------


def test_asammdf_selects_the_network_channel_alone(mission, tmp_path, children_with_asammdf):
    """asammdf's bus logging with bus channel 1 decodes the network's frames alone and
    with 2 the UGV's: none of ours is on bus channel 0, which asammdf reads as any."""
    asammdf = pytest.importorskip("asammdf")
    trace, scenario = mission
    mf4, field = tmp_path / "run.mf4", tmp_path / "field.dbc"
    for argv in (
        ["navigate", "--nodes", "40", "--area", "250x180", "--resample", "--seed", "2",
         "--trace", mf4],
        ["dbc", "export", "--scenario", scenario, "-o", field],
    ):  # fmt: skip
        subprocess.run([sys.executable, "-m", "wsan_nav.tools.cli", *map(str, argv)], check=True)
    frames = [f for f in read_trace(trace) if isinstance(f, TraceFrame)]
    mdf = asammdf.MDF(str(mf4))
    for number, channel in ((1, "net"), (2, "ugv")):
        extracted = mdf.extract_bus_logging({"CAN": [(str(field), number)]})
        decoded = sum(group.channel_group.cycles_nr for group in extracted.groups)
        assert decoded == sum(f.channel == channel for f in frames), channel
    assert [f.channel for f in read_trace(mf4) if isinstance(f, TraceFrame)] == [
        f.channel for f in frames
    ]


def _reference_load(frames: list[can.Message], bitrate: int, window_s: float) -> dict:
    """Bus load as the definitions say, with every window in a dict (frames in time
    order): canbusload's received bits per window; busy time, each frame on the wire
    over [end - bits / bitrate, end], back-to-back overlaps of 1 us left out."""
    from wsan_nav.tools.trace.busload import frame_bits

    received, busy, previous_end, began = Counter(), Counter(), -1.0, None
    for frame in frames:
        stamp = round(frame.timestamp - frames[0].timestamp, 6)  # from the first frame, in us
        bits = frame_bits(frame.arbitration_id, frame.is_extended_id, bytes(frame.data))
        received[int(stamp // window_s)] += bits
        start = stamp - bits / bitrate
        began = start if began is None else min(began, start)
        if previous_end - 1e-6 <= start < previous_end:
            start = previous_end
        previous_end = max(previous_end, stamp)
        index = int(start // window_s)
        while index * window_s < stamp:
            low, high = max(start, index * window_s), min(stamp, (index + 1) * window_s)
            busy[index] += max(0.0, high - low)
            index += 1
    peak = max(sorted(received), key=lambda w: received[w])
    busiest = max(sorted(busy), key=lambda w: busy[w])
    end_s = (max(received) + 1) * window_s
    return {
        "peak": received[peak] / (bitrate * window_s),
        "peak_at_s": peak * window_s,
        "busy_peak": busy[busiest] / window_s,
        "busy_peak_at_s": busiest * window_s,
        "mean": sum(received.values()) / bitrate / (end_s - (began // window_s) * window_s),
    }


def test_stats_bus_load_of_a_capture_streamed_equals_every_window_kept(tmp_path, capsys):
    """Peaks and mean of a capture's bus (one channel) as computed with every window in
    memory: closing windows as the frames pass them changes nothing."""
    frames = [dataclass_copy(f, channel=0) for f in _capture(seed=4, count=2000)]
    path = _write(tmp_path / "one.log", frames, ("can0", "can0"))
    status, out, err = _cli(
        capsys, "trace", "stats", path, "--json", "--bitrate", "125k", "--window", "0.002"
    )
    assert status == 0, err
    load = json.loads(out)["bus_load"]["can0"]["125000"]
    for key, value in _reference_load(frames, 125_000, 0.002).items():
        assert load[key] == pytest.approx(value, rel=1e-9, abs=1e-9), key


def test_a_frame_back_in_time_counts_and_is_said_to_be_late(tmp_path, capsys):
    frames = _capture(seed=5, count=50)
    frames.insert(40, dataclass_copy(frames[5]))  # again, 35 frames later in the file
    path = _write(tmp_path / "back.log", frames)
    status, out, err = _cli(capsys, "trace", "stats", path, "--window", "0.001")
    assert status == 1 and "is before the previous" in err  # a problem of the file
    assert "frames           51 " in out and "1 frames stamped before a later window" in out


def dataclass_copy(frame: can.Message, **changes) -> can.Message:
    return can.Message(**{**_fields(frame), **changes})
