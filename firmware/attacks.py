"""Hostile firmware for the security tests: what an attacker's node would run.

``Sinkhole``: advertises level 0 and claims to be a target, without being one and
without the deployment's key. ``Replayer``: sits next to a victim node, records its
level broadcasts and plays them back later, unchanged (so after the victim dies its
neighbours keep hearing it: a "zombie" route). ``Babbler`` and ``Spoofer``: floods
under other nodes' ids.

Every attacker counts what it sent by the sender id the frame claims and its message
name (``sent``), so a trace can be checked against it: frames under a victim's id are
the victim's plus the attacker's.
"""

from __future__ import annotations

from collections import Counter

from wsan_nav.dbc import SENDER_MASK, UGV_ID
from wsan_nav.firmware.frames import Codec, FrameError
from wsan_nav.firmware.hal import Frame, Hal

FAKE_MAC = 0x2A
MALFORMED = "malformed"  # what ``sent`` calls a frame that decodes as no message


class _Attacker:
    """What every attacker shares: its HAL, codec, and counts of what it sent."""

    def __init__(self, hal: Hal, codec: Codec) -> None:
        self.hal, self.codec = hal, codec
        self.sent: Counter[tuple[int, str]] = Counter()  # (claimed sender, name) -> frames

    @property
    def frames_sent(self) -> int:
        """Frames sent in all."""
        return sum(self.sent.values())

    def setup(self) -> None:
        pass

    def _transmit(self, frame: Frame, name: str | None = None) -> None:
        if name is None:
            name = self.codec.decode(frame).name
        self.hal.send(frame)
        self.sent[(frame.can_id & SENDER_MASK, name)] += 1


class Sinkhole(_Attacker):
    """A node that says it is a target."""

    def __init__(self, node_id: int, hal: Hal, codec: Codec, period_ms: int = 50) -> None:
        super().__init__(hal, codec)
        self.node_id, self.period_ms = node_id, period_ms
        self._next = 0

    def setup(self) -> None:
        self._next = self.hal.millis()

    def loop(self) -> None:
        while (frame := self.hal.recv()) is not None:
            try:
                decoded = self.codec.decode(frame)
            except FrameError:
                continue
            phase = decoded.signals.get("Phase", 0)
            if decoded.name == "UGV_REQUEST":
                self._send("LEVEL_REPLY", Dest=UGV_ID, Phase=phase, Level=0, IsTarget=1)
                self._send("LEVEL_REPLY_AUTH", Phase=phase, Level=0, IsTarget=1, Mac=FAKE_MAC)
            elif decoded.name == "NB_QUERY":
                self._send("NB_REPLY", Dest=decoded.sender, Phase=phase, Level=0)
                self._send("NB_REPLY_AUTH", Dest=decoded.sender, Phase=phase, Level=0, Mac=FAKE_MAC)
        if self.hal.millis() >= self._next:
            self._next = self.hal.millis() + self.period_ms
            self._send("LEVEL", Level=0)
            fresh = self.hal.millis() & 0xFFFF  # a freshness value that looks right
            self._send("LEVEL_AUTH", Level=0, Fresh=fresh, Mac=FAKE_MAC)

    def wake_at(self) -> int | None:
        return self._next

    def _send(self, name: str, **signals: int) -> None:
        self._transmit(self.codec.encode(name, self.node_id, **signals), name)


class Replayer(_Attacker):
    """Records the level broadcasts it overhears and replays each ``delay_ms`` later."""

    def __init__(self, hal: Hal, codec: Codec, delay_ms: int = 1000) -> None:
        super().__init__(hal, codec)
        self.delay_ms = delay_ms
        self._queue: list[tuple[int, Frame]] = []

    def loop(self) -> None:
        while (frame := self.hal.recv()) is not None:
            try:
                decoded = self.codec.decode(frame)
            except FrameError:
                continue
            if decoded.name in ("LEVEL", "LEVEL_AUTH"):
                self._queue.append((self.hal.millis() + self.delay_ms, frame))
        now = self.hal.millis()
        while self._queue and self._queue[0][0] <= now:
            _, frame = self._queue.pop(0)
            self._transmit(frame)
            self._queue.append((now + self.delay_ms, frame))  # and again, for ever

    def wake_at(self) -> int | None:
        return self._queue[0][0] if self._queue else None


class Babbler(_Attacker):
    """Floods valid, high-priority frames under a victim's sender id, every millisecond."""

    def __init__(self, victim: int, hal: Hal, codec: Codec, until_ms: int = 3000) -> None:
        super().__init__(hal, codec)
        self.until_ms = until_ms
        self.frame = codec.encode("NB_ACTUATE", victim, Dest=32000, Frequency=0, Phase=0)

    def loop(self) -> None:
        while self.hal.recv() is not None:
            pass  # it listens to nothing
        if self.hal.millis() < self.until_ms:
            self._transmit(self.frame, "NB_ACTUATE")

    def wake_at(self) -> int | None:
        now = self.hal.millis()
        return now + 1 if now + 1 < self.until_ms else None


class Spoofer(_Attacker):
    """Sends frames that claim to come from each node it hears (their own id) and
    malformed frames, every ``period_ms``."""

    def __init__(self, hal: Hal, codec: Codec, period_ms: int = 20, until_ms: int = 3000) -> None:
        super().__init__(hal, codec)
        self.period_ms, self.until_ms = period_ms, until_ms
        self._heard: set[int] = set()
        self._next = 0

    def setup(self) -> None:
        self._next = self.hal.millis()

    def loop(self) -> None:
        while (frame := self.hal.recv()) is not None:
            self._heard.add(frame.can_id & 0x7FFF)
        now = self.hal.millis()
        if now >= self._next and now < self.until_ms:
            self._next = now + self.period_ms
            for node in sorted(self._heard)[:8]:
                self._transmit(self.codec.encode("LEVEL", node, Level=0), "LEVEL")  # a target
                self._transmit(Frame(self.codec.frame_id("LEVEL", node), b"\xff"), MALFORMED)

    def wake_at(self) -> int | None:
        return self._next if self._next < self.until_ms else None
