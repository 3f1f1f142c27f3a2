"""One time base across the programs of a rehearsal, synchronised over the bus.

In the manner of AUTOSAR's time synchronisation over CAN (CanTSyn): a time master
sends a SYNC frame with the seconds of its clock at sending, then a FUP (follow-up)
frame with the nanoseconds; a slave notes its own clock when SYNC arrives, and from
the FUP of the same sequence counter on its time is the master's time at SYNC plus
its own clock since. Freshness (``firmware/secoc.py``) compares a sender's clock with
a receiver's, so every device of every program must read this one time base; the
same works between machines on SocketCAN. The frames are ``SIM_TIME_SYNC`` and
``SIM_TIME_FUP`` of the DBC (simulation class: medium layers consume them).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

import can

from wsan_nav.bus.frames import to_frame, to_message
from wsan_nav.dbc import SIM_SENDER, TYPE_MASK, load_database
from wsan_nav.dbc.protocol import choices
from wsan_nav.firmware.frames import Codec

_DB = load_database()
SYNC_ID = _DB.get_message_by_name("SIM_TIME_SYNC").frame_id
FUP_ID = _DB.get_message_by_name("SIM_TIME_FUP").frame_id
SYNC_TYPE = choices("SIM_TIME_SYNC", "Type")["SYNC_NOT_CRC"]
FUP_TYPE = choices("SIM_TIME_FUP", "Type")["FUP_NOT_CRC"]
PERIOD_S = 0.2  # how often the master sends a SYNC/FUP pair


def monotonic_s() -> float:
    """A program's own clock (s): never goes back, unaffected by the wall time."""
    return time.monotonic()


class TimeMaster:
    """Sends SYNC/FUP pairs on ``buses`` every ``period_s``; its time starts at 0."""

    def __init__(
        self,
        buses: Iterable[can.BusABC],
        local: Callable[[], float] = monotonic_s,
        period_s: float = PERIOD_S,
    ) -> None:
        self.buses, self._local, self._period = list(buses), local, period_s
        self._epoch = local()
        self._codec = Codec()
        self._next = 0.0
        self.counter = 0
        self.pairs_sent = 0

    def now_s(self) -> float:
        """The global time: seconds since the master started."""
        return self._local() - self._epoch

    def millis(self) -> int:
        return int(self.now_s() * 1000)

    def poll(self) -> None:
        """Send a pair if one is due."""
        if self.now_s() < self._next:
            return
        self._next = self.now_s() + self._period
        common = {"Crc": 0, "SequenceCounter": self.counter, "Domain": 0}
        for bus in self.buses:
            sent = self.now_s()
            seconds, nanoseconds = int(sent), int((sent - int(sent)) * 1e9)
            sync = self._codec.encode(
                "SIM_TIME_SYNC", SIM_SENDER, Type=SYNC_TYPE, SyncTimeSec=seconds, **common
            )
            bus.send(to_message(sync))
            fup = self._codec.encode(
                "SIM_TIME_FUP",
                SIM_SENDER,
                Type=FUP_TYPE,
                Overflow=0,
                SyncTimeNSec=nanoseconds,
                **common,
            )
            bus.send(to_message(fup))
        self.counter = (self.counter + 1) % 16
        self.pairs_sent += 1


class TimeSlave:
    """The global time as one program reads it, set by the master's SYNC/FUP pairs."""

    def __init__(self, local: Callable[[], float] = monotonic_s) -> None:
        self._local = local
        self._codec = Codec()
        self._sync: tuple[int, int, float] | None = None  # counter, seconds, received at
        self._offset: float | None = None
        self._last_s = 0.0
        self.pairs = 0

    @property
    def synced(self) -> bool:
        """True once a whole SYNC/FUP pair arrived."""
        return self._offset is not None

    def consume(self, message: can.Message) -> bool:
        """Take a SYNC or FUP frame (True); any other frame is not ours (False)."""
        if not message.is_extended_id or message.arbitration_id & TYPE_MASK not in (
            SYNC_ID,
            FUP_ID,
        ):
            return False
        received = self._local()
        try:
            decoded = self._codec.decode(to_frame(message))
        except ValueError:
            return True  # a broken time frame is still a time frame: never firmware's
        signals = decoded.signals
        if decoded.name == "SIM_TIME_SYNC" and signals["Type"] == SYNC_TYPE:
            self._sync = (signals["SequenceCounter"], signals["SyncTimeSec"], received)
        elif decoded.name == "SIM_TIME_FUP" and signals["Type"] == FUP_TYPE:
            if self._sync is not None and self._sync[0] == signals["SequenceCounter"]:
                _, seconds, at = self._sync
                sent = seconds + signals["Overflow"] * 2**32 + signals["SyncTimeNSec"] / 1e9
                self._offset = sent - at
                self.pairs += 1
            self._sync = None
        return True

    def seconds(self) -> float:
        """The global time in s, at the local clock's resolution (0 before the first
        pair); it never goes back, so a correction that would set it back holds it."""
        if self._offset is None:
            return 0.0
        self._last_s = max(self._last_s, self._local() + self._offset)
        return self._last_s

    def millis(self) -> int:
        """The global time in ms (the HAL clock of every device of a rehearsal)."""
        return int(self.seconds() * 1000)
