"""Hostile firmware for the security tests: what an attacker's node would run.

``Sinkhole``: advertises level 0 and claims to be a target, without being one and
without the deployment's key. ``Replayer``: sits next to a victim node, records its
level broadcasts and plays them back later, unchanged (so after the victim dies its
neighbours keep hearing it: a "zombie" route).
"""

from __future__ import annotations

from wsan_nav.dbc import UGV_ID
from wsan_nav.firmware.frames import Codec, FrameError
from wsan_nav.firmware.hal import Frame, Hal
from wsan_nav.firmware.secoc import Authenticator

FAKE_MAC = 0x2A


class Sinkhole:
    """A node that says it is a target."""

    def __init__(self, node_id: int, hal: Hal, codec: Codec, period_ms: int = 50) -> None:
        self.node_id, self.hal, self.codec, self.period_ms = node_id, hal, codec, period_ms
        self.frames_sent = 0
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
                self._send(
                    "LEVEL_REPLY_AUTH", Dest=UGV_ID, Phase=phase, Level=0, IsTarget=1, Mac=FAKE_MAC
                )
            elif decoded.name == "NB_QUERY":
                self._send("NB_REPLY", Dest=decoded.sender, Phase=phase, Level=0)
                self._send("NB_REPLY_AUTH", Dest=decoded.sender, Phase=phase, Level=0, Mac=FAKE_MAC)
        if self.hal.millis() >= self._next:
            self._next = self.hal.millis() + self.period_ms
            self._send("LEVEL", Level=0)
            fresh = Authenticator.freshness(self.hal.millis())
            self._send("LEVEL_AUTH", Level=0, Fresh=fresh, Mac=FAKE_MAC)

    def wake_at(self) -> int | None:
        return self._next

    def _send(self, name: str, **signals: int) -> None:
        self.hal.send(self.codec.encode(name, self.node_id, **signals))
        self.frames_sent += 1


class Replayer:
    """Records the level broadcasts it overhears and replays each ``delay_ms`` later."""

    def __init__(self, hal: Hal, codec: Codec, delay_ms: int = 1000) -> None:
        self.hal, self.codec, self.delay_ms = hal, codec, delay_ms
        self.frames_sent = 0
        self._queue: list[tuple[int, Frame]] = []

    def setup(self) -> None:
        pass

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
            self.hal.send(frame)
            self.frames_sent += 1
            self._queue.append((now + self.delay_ms, frame))  # and again, for ever

    def wake_at(self) -> int | None:
        return self._queue[0][0] if self._queue else None


class Babbler:
    """Floods valid, high-priority frames under a victim's sender id, every millisecond."""

    def __init__(self, victim: int, hal: Hal, codec: Codec, until_ms: int = 3000) -> None:
        self.hal, self.until_ms = hal, until_ms
        self.frame = codec.encode("NB_ACTUATE", victim, Dest=32000, Frequency=0, Phase=0)
        self.frames_sent = 0

    def setup(self) -> None:
        pass

    def loop(self) -> None:
        while self.hal.recv() is not None:
            pass  # it listens to nothing
        if self.hal.millis() < self.until_ms:
            self.hal.send(self.frame)
            self.frames_sent += 1

    def wake_at(self) -> int | None:
        now = self.hal.millis()
        return now + 1 if now + 1 < self.until_ms else None


class Spoofer:
    """Sends frames that claim to come from each node it hears (their own id) and
    malformed frames, every ``period_ms``."""

    def __init__(self, hal: Hal, codec: Codec, period_ms: int = 20, until_ms: int = 3000) -> None:
        self.hal, self.codec, self.period_ms, self.until_ms = hal, codec, period_ms, until_ms
        self.frames_sent = 0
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
                self.hal.send(self.codec.encode("LEVEL", node, Level=0))  # "I am a target"
                self.hal.send(Frame(self.codec.frame_id("LEVEL", node), b"\xff"))  # malformed
                self.frames_sent += 2

    def wake_at(self) -> int | None:
        return self._next if self._next < self.until_ms else None
