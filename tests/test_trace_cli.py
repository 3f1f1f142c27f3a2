"""``wsan trace`` as users of can-utils and cantools expect: replay onto a bus per
channel (``--map``), in a loop (``--loop``), filters that match nothing, channel
numbers of numbered formats (``--channels``), and bus load as canbusload counts it."""

from __future__ import annotations

import functools
import json
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import pytest
from conftest import run_main

from wsan_nav.bus.trace import END_RECORD
from wsan_nav.dbc import SENDER_MASK, SIM_SENDER
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.trace.busload import frame_bits

CODEC = Codec()
LEVEL = CODEC.frame_id("LEVEL", 0)  # LEVEL | sender
WSAN = [sys.executable, "-m", "wsan_nav.tools.cli"]


def _level(sender: int, level: int = 3) -> str:
    return f"{LEVEL | sender:08X}#{level:02X}00"


def _trace(path: Path, lines: list[tuple[float, str, str]]) -> Path:
    """A complete ``.log``: (timestamp, channel, ID#DATA) lines, then the end record
    counting them. Any frame may stand on any channel: a ``.log`` names each."""
    end = CODEC.encode(END_RECORD, SIM_SENDER, Frames=len(lines))
    last = max((t for t, _, _ in lines), default=0.0)
    text = "".join(f"({t:.6f}) {c} {frame} R\n" for t, c, frame in lines)
    text += f"({last:.6f}) sim2 {end.can_id:08X}#{end.data.hex().upper()} R\n"
    path.write_text(text)
    return path


def _three_channels(tmp_path: Path) -> Path:
    """Frames of senders 1-2 on net, 10-11 on ugv, 20 on sim."""
    return _trace(
        tmp_path / "three.log",
        [
            (0.0, "net0", _level(1)),
            (0.1, "ugv1", _level(10)),
            (0.2, "sim2", _level(20)),
            (0.3, "net0", _level(2)),
            (0.4, "ugv1", _level(11)),
        ],
    )


class Listeners:
    """A virtual bus per name, private to the test, that keeps what it hears."""

    def __init__(self, *names: str) -> None:
        self.channels = {name: f"{name}-{uuid.uuid4().hex[:8]}" for name in names}
        self.buses = {
            name: can.Bus(interface="virtual", channel=channel)
            for name, channel in self.channels.items()
        }

        self.arrivals: dict[str, list[tuple[float, can.Message]]] = {n: [] for n in names}
        self.notifiers = [
            can.Notifier(bus, [functools.partial(self._arrived, name)])
            for name, bus in self.buses.items()
        ]

    def _arrived(self, name: str, message: can.Message) -> None:
        self.arrivals[name].append((time.monotonic(), message))

    def heard(self, name: str) -> list[tuple[float, can.Message]]:
        """(when it arrived, by this process's clock; the frame)."""
        time.sleep(0.1)  # what was sent has arrived
        return list(self.arrivals[name])

    def senders(self, name: str) -> list[int]:
        return [m.arbitration_id & SENDER_MASK for _, m in self.heard(name)]

    def close(self) -> None:
        for notifier in self.notifiers:
            notifier.stop()
        for bus in self.buses.values():
            bus.shutdown()


@pytest.fixture
def listeners():
    made: list[Listeners] = []

    def make(*names: str) -> Listeners:
        made.append(Listeners(*names))
        return made[-1]

    yield make
    for each in made:
        each.close()


def _replay(trace: Path, *options: str) -> list[str]:
    return ["trace", "replay", str(trace), "--interface", "virtual", *options]


# --- replay --map ------------------------------------------------------------------------


def test_map_plays_each_channel_onto_its_own_bus_and_skips_the_rest(tmp_path, capsys, listeners):
    heard = listeners("net", "ugv")
    bus = heard.channels
    status, out, err = run_main(
        _replay(_three_channels(tmp_path), "--fast", "--map", f"net={bus['net']},ugv={bus['ugv']}"),
        capsys,
    )
    assert (status, err) == (0, "")
    assert heard.senders("net") == [1, 2]
    assert heard.senders("ugv") == [10, 11]
    assert "net 2 onto virtual" in out and "ugv 2 onto virtual" in out
    assert "1 frames of channels not in --map skipped (sim 1)" in out


def test_map_onto_one_bus_channel_shares_it(tmp_path, capsys, listeners):
    heard = listeners("both")
    both = heard.channels["both"]
    status, _, _ = run_main(
        _replay(_three_channels(tmp_path), "--fast", "--map", f"net={both},ugv={both}"), capsys
    )
    assert status == 0
    assert heard.senders("both") == [1, 10, 2, 11]  # in trace order, one bus


def test_map_keeps_the_spacing_across_channels(tmp_path, capsys, listeners):
    trace = _trace(
        tmp_path / "spaced.log",
        [(5.0, "net0", _level(1)), (5.25, "ugv1", _level(10)), (5.5, "net0", _level(2))],
    )
    heard = listeners("net", "ugv")
    bus = heard.channels
    status, _, _ = run_main(_replay(trace, "--map", f"net={bus['net']},ugv={bus['ugv']}"), capsys)
    assert status == 0
    net = [when for when, _ in heard.heard("net")]
    ugv = [when for when, _ in heard.heard("ugv")]
    assert len(net) == 2 and len(ugv) == 1
    # one time base over both channels: the ugv frame halfway between the net frames
    assert ugv[0] - net[0] == pytest.approx(0.25, abs=0.08)
    assert net[1] - net[0] == pytest.approx(0.5, abs=0.08)


def test_one_bus_without_map_plays_every_channel(tmp_path, capsys, listeners):
    heard = listeners("all")
    status, out, _ = run_main(
        _replay(_three_channels(tmp_path), "--fast", "--channel", heard.channels["all"]), capsys
    )
    assert status == 0 and heard.senders("all") == [1, 10, 20, 2, 11]
    assert out.startswith("replayed 5 frames onto virtual") and "skipped" not in out


@pytest.mark.parametrize(
    "value",
    ["", "net", "net=", "=vcan0", "foo=vcan0", "net=vcan0,net=vcan1", "net=vcan0,,ugv=vcan1"],
)
def test_a_bad_map_is_one_line_naming_it(tmp_path, capsys, value):
    status, out, err = run_main(_replay(_three_channels(tmp_path), "--map", value), capsys)
    assert status == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "--map" in err, err
    assert "Traceback" not in err


def test_map_and_only_do_not_go_together(tmp_path, capsys):
    status, _, err = run_main(
        _replay(_three_channels(tmp_path), "--map", "net=a", "--only", "net"), capsys
    )
    assert status == 2 and "--map" in err and len(err.strip().splitlines()) == 1


# --- replay --loop -----------------------------------------------------------------------


def test_loop_plays_the_trace_n_times(tmp_path, capsys, listeners):
    heard = listeners("all")
    status, out, _ = run_main(
        _replay(
            _three_channels(tmp_path), "--fast", "--loop", "3", "--channel", heard.channels["all"]
        ),
        capsys,
    )
    assert status == 0
    assert heard.senders("all") == [1, 10, 20, 2, 11] * 3
    assert "replayed 15 frames" in out and "in 3 loops" in out


def test_each_loop_restarts_the_time_base(tmp_path, capsys, listeners):
    trace = _trace(tmp_path / "two.log", [(7.0, "net0", _level(1)), (7.3, "net0", _level(2))])
    heard = listeners("all")
    status, _, _ = run_main(
        _replay(trace, "--loop", "2", "--channel", heard.channels["all"]), capsys
    )
    assert status == 0
    stamps = [when for when, _ in heard.heard("all")]
    assert len(stamps) == 4
    # the second loop keeps the trace's spacing (a time base kept from the first loop
    # would find its timestamps past and send them at once) and starts at once
    assert stamps[3] - stamps[2] == pytest.approx(0.3, abs=0.1)
    assert stamps[2] - stamps[1] == pytest.approx(0.0, abs=0.1)


def test_loop_cannot_read_standard_input_twice(capsys):
    status, out, err = run_main(
        ["trace", "replay", "-", "--loop", "2", "--interface", "virtual"], capsys
    )
    assert status == 2 and "--loop" in err and len(err.strip().splitlines()) == 1


def test_ctrl_c_ends_an_endless_loop_cleanly(tmp_path):
    trace = _trace(
        tmp_path / "slow.log", [(0.0, "net0", _level(1)), (0.2, "net0", _level(2))]
    )  # one loop every 0.2 s: the replay is always waiting
    child = subprocess.Popen(
        [*WSAN, *_replay(trace, "--loop")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        began = child.stderr.readline()  # its buses open, the replay begins: not a guess
        assert began.strip() == f"wsan trace: replaying {trace} until Ctrl-C", began
        child.send_signal(signal.SIGINT)
        out, err = child.communicate(timeout=60)
    finally:
        child.kill()
    assert child.returncode == 128 + signal.SIGINT
    assert "Traceback" not in err and err.strip() == "wsan trace: interrupted"
    [line] = out.splitlines()
    assert line.startswith("replayed ") and line.endswith("; interrupted")
    assert int(line.split()[1]) >= 0


# --- filters that match nothing ----------------------------------------------------------


def test_decode_names_the_one_filter_that_matched_nothing(tmp_path, capsys):
    trace = _three_channels(tmp_path)
    status, out, err = run_main(
        ["trace", "decode", trace, "--message", "LEVEL", "--node", "999"], capsys
    )
    assert (status, out) == (1, "")
    assert err.strip() == "no frame matches --node 999"  # LEVEL alone matches frames


def test_decode_names_every_filter_that_matched_nothing(tmp_path, capsys):
    trace = _three_channels(tmp_path)
    status, _, err = run_main(
        ["trace", "decode", trace, "--node", "998", "--node", "1", "--since", "100"], capsys
    )
    assert status == 1
    assert err.strip() == "no frame matches --node 998, nor --since 100.0"


def test_decode_filters_each_matching_but_not_together(tmp_path, capsys):
    trace = _three_channels(tmp_path)
    status, _, err = run_main(["trace", "decode", trace, "--node", "1", "--since", "0.2"], capsys)
    assert status == 1 and err.strip() == "no frame matches --node 1 --since 0.2"


def test_replay_names_a_map_entry_that_matched_nothing(tmp_path, capsys, listeners):
    trace = _trace(tmp_path / "net.log", [(0.0, "net0", _level(1))])
    heard = listeners("net", "ugv")
    bus = heard.channels
    status, _, err = run_main(
        _replay(trace, "--fast", "--map", f"net={bus['net']},ugv={bus['ugv']}"), capsys
    )
    assert status == 1 and heard.senders("net") == [1]
    assert err.strip() == f"no frame matches --map ugv={bus['ugv']}"


# --- --channels for numbered formats -----------------------------------------------------


def _convert(source: Path, target: Path) -> Path:
    """python-can's ``can.logconvert``, in this process."""
    with can.LogReader(str(source)) as reader, can.Logger(str(target)) as writer:
        for message in reader:
            writer.on_message_received(message)
    return target


def _shifted_blf(tmp_path: Path) -> Path:
    """.log -> .trc -> .blf: python-can's TRC reader counts from 1, its BLF writer
    from 0, so every frame lands one channel up (net on 2, ugv on 3 in the file)."""
    trc = _convert(_three_channels(tmp_path), tmp_path / "three.trc")
    return _convert(trc, tmp_path / "shifted.blf")


def _channels_of(capsys, trace: Path, *options: str) -> dict[str, int]:
    status, out, _ = run_main(["trace", "stats", trace, "--json", *options], capsys)
    assert status in (0, 1)
    return json.loads(out)["channels"]


def test_channels_tells_a_shifted_trace_which_number_is_which(tmp_path, capsys):
    blf = _shifted_blf(tmp_path)
    assert _channels_of(capsys, blf) != {"net": 2, "ugv": 2, "sim": 1}  # read one up
    fixed = _channels_of(capsys, blf, "--channels", "net=2,ugv=3,sim=4")
    assert fixed == {"net": 2, "ugv": 2, "sim": 1}
    status, out, _ = run_main(
        ["trace", "decode", blf, "--channels", "net=2,ugv=3,sim=4", "--node", "10"], capsys
    )
    assert out.split()[1] == "ugv"


def test_channels_numbers_as_the_file_holds_them(tmp_path, capsys):
    trc = _convert(_three_channels(tmp_path), tmp_path / "three.trc")
    assert _channels_of(capsys, trc) == {"net": 2, "ugv": 2, "sim": 1}  # 1, 2, 3 in the file
    swapped = _channels_of(capsys, trc, "--channels", "net=2,ugv=1,sim=3")
    assert swapped == {"ugv": 2, "net": 2, "sim": 1}
    frames = run_main(["trace", "decode", trc, "--channels", "net=2,ugv=1"], capsys)[1]
    by_sender = {line.split()[2]: line.split()[1] for line in frames.splitlines()}
    assert by_sender["1"] == "ugv" and by_sender["10"] == "net"
    # a number not named (3 here) is told from the message type: LEVEL is a net frame
    assert by_sender["20"] == "net"


def test_channels_steers_a_replay_map(tmp_path, capsys, listeners):
    blf = _shifted_blf(tmp_path)
    heard = listeners("net", "ugv")
    bus = heard.channels
    status, _, _ = run_main(
        _replay(
            blf,
            "--fast",
            "--channels",
            "net=2,ugv=3",
            "--map",
            f"net={bus['net']},ugv={bus['ugv']}",
        ),
        capsys,
    )
    assert status == 0
    # sim's number (4) is not named: its frame is told from its type, LEVEL: a net frame
    assert heard.senders("net") == [1, 20, 2] and heard.senders("ugv") == [10, 11]


@pytest.mark.parametrize(
    "value", ["", "net", "net=x", "net=-1", "foo=1", "net=1,ugv=1", "net=1,net=2"]
)
def test_bad_channels_are_one_line_naming_it(tmp_path, capsys, value):
    trc = _convert(_three_channels(tmp_path), tmp_path / "three.trc")
    for command in ("decode", "stats"):
        status, out, err = run_main(["trace", command, trc, "--channels", value], capsys)
        assert status == 2 and out == ""
        assert len(err.strip().splitlines()) == 1 and "--channels" in err, err


def test_channels_on_a_trace_that_names_them_is_refused(tmp_path, capsys):
    status, _, err = run_main(
        ["trace", "stats", _three_channels(tmp_path), "--channels", "net=0"], capsys
    )
    assert status == 2 and "--channels" in err and len(err.strip().splitlines()) == 1


# --- bus load ----------------------------------------------------------------------------


def _bits(sender: int, level: int = 3) -> int:
    return frame_bits(LEVEL | sender, True, bytes([level, 0]))


def _load(capsys, trace: Path, *options: str) -> dict:
    status, out, err = run_main(["trace", "stats", trace, "--json", *options], capsys)
    assert status == 0, err
    return json.loads(out)


def test_bitrate_per_channel_and_in_every_form(tmp_path, capsys):
    trace = _three_channels(tmp_path)
    loads = _load(capsys, trace, "--bitrate", "net=500k,ugv=125000")["bus_load"]
    assert {c: list(r) for c, r in loads.items()} == {"net": ["500000"], "ugv": ["125000"]}
    loads = _load(capsys, trace, "--bitrate", "1M,ugv=125k")["bus_load"]
    assert {c: list(r) for c, r in loads.items()} == {
        "net": ["1000000"],
        "ugv": ["125000"],
        "sim": ["1000000"],
    }
    net = loads["net"]["1000000"]
    assert net["frames"] == 2 and net["bits"] == _bits(1) + _bits(2)


@pytest.mark.parametrize("value", ["", "fast", "net=fast", "foo=500k", "0", "net=", "9M"])
def test_a_bad_bitrate_is_one_line_naming_it(tmp_path, capsys, value):
    status, out, err = run_main(
        ["trace", "stats", _three_channels(tmp_path), "--bitrate", value], capsys
    )
    assert status == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "--bitrate" in err, err


def _back_to_back(path: Path, bitrate: int, start: float, count: int) -> Path:
    """Frames as a bit-timed channel records them: each stamped at the end of its time
    on the wire, the next starting as it ends (timestamps in whole microseconds: at
    125 kbit/s a bit is 8 us)."""
    lines, end = [], start
    for index in range(count):
        sender = 1 + index % 50
        end += _bits(sender) / bitrate
        lines.append((round(end, 6), "net0", _level(sender)))
    return _trace(path, lines)


def test_a_trace_recorded_at_the_bitrate_is_never_over_capacity(tmp_path, capsys):
    trace = _back_to_back(tmp_path / "timed.log", 125_000, 0.0, 60)  # 0.05 s, 5 windows
    load = _load(capsys, trace, "--bitrate", "125k")["bus_load"]["net"]["125000"]
    assert load["busy_peak"] == pytest.approx(1.0) and load["busy_peak"] <= 1.0
    # canbusload's count of the bits received in a window takes in the frame that began
    # in the window before: over 100 % of a bus that never was
    assert load["peak"] > 1.0
    status, out, _ = run_main(["trace", "stats", trace, "--bitrate", "125k"], capsys)
    assert "OVER CAPACITY" not in out


def test_frames_that_overlap_are_over_capacity(tmp_path, capsys):
    # 20 frames at one instant (a channel without bit timing): about 2,000 bits in a
    # window of 1,250
    trace = _trace(tmp_path / "burst.log", [(0.005, "net0", _level(n)) for n in range(1, 21)])
    load = _load(capsys, trace, "--bitrate", "125k")["bus_load"]["net"]["125000"]
    bits = sum(_bits(n) for n in range(1, 21))
    assert load["busy_peak"] == pytest.approx(bits / 125_000 / 0.01)
    assert load["busy_peak"] > 1
    status, out, _ = run_main(["trace", "stats", trace, "--bitrate", "125k"], capsys)
    assert "OVER CAPACITY" in out


def test_a_frame_s_time_is_shared_out_over_the_windows_it_crosses(tmp_path, capsys):
    bits = _bits(5)
    # ends a quarter of its length after the boundary at 0.01 s
    end = 0.01 + bits / 4 / 125_000
    trace = _trace(tmp_path / "one.log", [(end, "net0", _level(5))])
    load = _load(capsys, trace, "--bitrate", "125k", "--window", "0.01")["bus_load"]["net"]
    load = load["125000"]
    assert load["busy_peak"] == pytest.approx(0.75 * bits / 1250, rel=1e-4)
    assert load["busy_peak_at_s"] == pytest.approx(0.0)
    assert load["peak"] == pytest.approx(bits / 1250)  # received: all in window 1
    assert load["peak_at_s"] == pytest.approx(0.01)


# canbusload's exact length (can-utils lib canframelen.c, cfl_exact), transcribed: the
# frame as a bitmap, the CRC over it, then its stuff bits counted five at a time.


def _crc_bitwise(crc: int, data: int, bits: int) -> int:
    mask = 0x80
    for _ in range(bits):
        bit = bool(crc & 0x4000)
        if data & mask:
            bit = not bit
        crc = (crc << 1) & 0xFFFF
        if bit:
            crc ^= 0x4599
        mask >>= 1
    return crc & 0x7FFF


def cfl_exact(can_id: int, extended: bool, data: bytes) -> int:
    bitmap = bytearray(16)
    dlc = len(data)
    if extended:
        bitmap[0] = (can_id & 0x1FFFFFFF) >> 23
        bitmap[1] = (((can_id >> 18) & 0x3F) << 3 | 3 << 1 | ((can_id >> 17) & 0x01)) & 0xFF
        bitmap[2] = (can_id >> 9) & 0xFF
        bitmap[3] = (can_id >> 1) & 0xFF
        bitmap[4] = (can_id & 0x1) << 7 | dlc
        bitmap[5 : 5 + dlc] = data
        start, end = 1, 40 + 8 * dlc
    else:
        bitmap[0] = (can_id & 0x7FF) >> 9
        bitmap[1] = (can_id >> 1) & 0xFF
        bitmap[2] = ((can_id << 7) & 0xFF) | dlc
        bitmap[3 : 3 + dlc] = data
        start, end = 5, 24 + 8 * dlc
    crc, position = 0, start
    if position % 8:
        crc = _crc_bitwise(crc, (bitmap[position // 8] << (position % 8)) & 0xFF, 8 - position % 8)
        position += 8 - position % 8
    for index in range(position // 8, end // 8):
        crc = _crc_bitwise(crc, bitmap[index], 8)
    crc_be = ((crc << 1) & 0xFFFF).to_bytes(2, "big")
    bitmap[end // 8 : end // 8 + 2] = crc_be
    end += 15
    leading_zeros = [5, 4, 3, 3, 2, 2, 2, 2] + [1] * 8 + [0] * 16
    mask, lookfor, i, stuffed = 0x1F, 0, start, 0
    while i < end:
        bits = ((bitmap[i // 8] << 8 | bitmap[i // 8 + 1]) >> (16 - 5 - i % 8)) & 0xFFFF
        lookfor = 0 if lookfor else mask
        change = (bits & mask) ^ lookfor
        if change:
            i += leading_zeros[change]
            mask = 0x1F
        else:
            i += 5 if mask == 0x1F else 4
            if i <= end:
                stuffed += 1
                mask = 0x1E
    return end - start + stuffed + 3 + 7 + 3


def test_our_bits_are_canbusload_s_exact_bits():
    import random

    draw = random.Random(11)
    cases = [(0, False, b""), (0x7FF, False, b"\xff" * 8), (0x1FFFFFFF, True, b"\x00" * 8)]
    cases += [
        (LEVEL | sender, True, bytes([level, 0])) for sender in range(64) for level in range(8)
    ]
    for _ in range(3000):
        extended = draw.random() < 0.5
        can_id = draw.getrandbits(29 if extended else 11)
        cases.append(
            (can_id, extended, bytes(draw.getrandbits(8) for _ in range(draw.randint(0, 8))))
        )
    for can_id, extended, data in cases:
        assert frame_bits(can_id, extended, data) == cfl_exact(can_id, extended, data), (
            hex(can_id),
            extended,
            data.hex(),
        )


def test_canbusload_lines_per_window(tmp_path, capsys):
    trace = _trace(
        tmp_path / "seconds.log",
        [(0.5, "net0", _level(1)), (0.9, "net0", _level(2)), (2.25, "net0", _level(3))],
    )
    status, out, _ = run_main(
        ["trace", "stats", trace, "--bitrate", "net=500k", "--window", "1", "--canbusload"],
        capsys,
    )
    assert status == 0
    lines = [line.split() for line in out.splitlines() if "net@500000" in line]
    first = _bits(1) + _bits(2)
    # start, channel@bitrate, frames, bits, payload bits, % (bits * 100 // bitrate)
    assert lines == [
        ["0.000000", "net@500000", "2", str(first), "32", f"{first * 100 // 500_000}%"],
        ["2.000000", "net@500000", "1", str(_bits(3)), "16", f"{_bits(3) * 100 // 500_000}%"],
    ]
    data = _load(capsys, trace, "--bitrate", "net=500k", "--window", "1", "--canbusload")
    assert data["canbusload"]["net"]["500000"][0][1:4] == [2, first, 32]


def test_the_stats_output_names_its_bit_counting_and_both_peaks(tmp_path, capsys):
    status, out, _ = run_main(["trace", "stats", _three_channels(tmp_path)], capsys)
    assert status == 0
    assert "canbusload -e" in out and "peak busy" in out and "peak received" in out
