"""On a real Linux kernel's vcan: can-utils' ``canbusload -e`` counts the frames and bits
of a network channel's trace exactly as ``wsan trace stats`` does.

canbusload's intervals are the wall clock's seconds, so what is compared is the totals
over the run: its frames, its (exact, stuffed) bits and its payload bits summed over
every line it printed, against ``stats``' totals for the same channel. These tests skip
themselves where there is no vcan0-vcan2 or no canbusload/canplayer (``tools/vcan-vm.sh
-- .venv/bin/python -m pytest tests/test_socketcan_canbusload.py``); with
``WSAN_REQUIRE_VCAN=1`` they fail instead.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import needs_vcan, require_vcan

require_vcan()
CAN_UTILS = {tool: shutil.which(tool) for tool in ("canbusload", "canplayer")}
MISSING = [tool for tool, path in CAN_UTILS.items() if path is None]
if os.environ.get("WSAN_REQUIRE_VCAN") and MISSING:
    raise RuntimeError(
        f"WSAN_REQUIRE_VCAN is set but can-utils' {', '.join(MISSING)} is missing "
        "(apt-get install can-utils)"
    )
pytestmark = [
    needs_vcan,
    pytest.mark.skipif(
        bool(MISSING), reason=f"needs can-utils' {', '.join(MISSING)} (apt-get install can-utils)"
    ),
]
WSAN = [sys.executable, "-m", "wsan_nav.tools.cli"]
BITRATE = 500_000


def _wsan(*args, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*WSAN, *map(str, args)], capture_output=True, text=True, timeout=timeout, check=False
    )


@pytest.fixture(scope="module")
def mission(tmp_path_factory) -> Path:
    """A network channel's trace of 400 frames: every message type a node sends, many
    senders, seeded random payloads (runs of equal bits: stuffing), and the end record.
    Made here, not by a mission, which takes minutes under the VM's emulation."""
    import random

    from wsan_nav.dbc import SIM_SENDER
    from wsan_nav.dbc.protocol import on_channel, sent_by
    from wsan_nav.firmware.frames import Codec

    codec, rng = Codec(), random.Random(13)
    kinds = sorted(on_channel("radio") & sent_by("NODE"))  # a node may send them all
    lines = []
    for index in range(400):
        kind = codec.database.get_message_by_name(rng.choice(kinds))
        values = {  # each signal at an end of its range or between: long runs, stuffing
            signal.name: rng.choice((low, high, rng.randint(low, high)))
            for signal in kind.signals
            for low, high in [(int(signal.minimum), int(signal.maximum))]
        }
        frame = codec.encode(kind.name, rng.randrange(400), **values)
        lines.append(f"({index / 1000:.6f}) net0 {frame.can_id:08X}#{frame.data.hex().upper()}")
    end = codec.encode("SIM_TRACE_END", SIM_SENDER, Frames=len(lines))
    lines.append(f"(0.400000) sim2 {end.can_id:08X}#{end.data.hex().upper()}")
    path = tmp_path_factory.mktemp("trace") / "run.log"
    path.write_text("\n".join(lines) + "\n")
    return path


def _canbusload_totals(output: str, device: str) -> tuple[int, int, int]:
    """Frames, bits and payload bits summed over canbusload's lines for ``device``:
    `` vcan0@500000   805   74491  36656  74%``."""
    frames = bits = payload = 0
    for line in output.splitlines():
        fields = line.split()
        if fields and fields[0] == f"{device}@{BITRATE}":
            frames, bits, payload = (
                frames + int(fields[1]),
                bits + int(fields[2]),
                payload + int(fields[3]),
            )
    return frames, bits, payload


def test_canbusload_counts_what_trace_stats_computes(mission):
    stats = _wsan("trace", "stats", mission, "--bitrate", "net=500k", "--canbusload", "--json")
    assert stats.returncode == 0, stats.stderr
    data = json.loads(stats.stdout)
    load = data["bus_load"]["net"][str(BITRATE)]
    payload = sum(line[3] for line in data["canbusload"]["net"][str(BITRATE)])
    assert load["frames"] > 200

    monitor = subprocess.Popen(
        [CAN_UTILS["canbusload"], "-e", f"vcan0@{BITRATE}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(1.5)  # its socket is bound (it prints from its first second on)
        assert monitor.poll() is None, monitor.communicate()
        # canplayer: the net channel only (vcan0=net0), timestamps ignored, 1 ms apart,
        # so that no burst overruns canbusload's socket buffer
        played = subprocess.run(
            [CAN_UTILS["canplayer"], "-I", str(mission), "-t", "-g", "1", "vcan0=net0"],
            capture_output=True,
            text=True,
            timeout=600,
            check=False,
        )
        assert played.returncode == 0, played.stderr
        time.sleep(2.5)  # canbusload prints the last second's counts
    finally:
        monitor.send_signal(signal.SIGTERM)
        out, err = monitor.communicate(timeout=30)
    assert _canbusload_totals(out, "vcan0") == (
        load["frames"],
        int(load["bits"]),
        payload,
    ), (err, out[-2000:])
