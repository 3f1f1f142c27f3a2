"""Hostile firmware for the security tests: what an attacker's node would run.

``Sinkhole``: advertises level 0 and claims to be a target, without being one and
without the deployment's key. ``Replayer``: sits next to a victim node, records its
level broadcasts and plays them back later, unchanged (so after the victim dies its
neighbours keep hearing it: a "zombie" route). ``Babbler`` and ``Spoofer``: floods
under other nodes' ids. The forgers (``ForgeActuate``, ``ForgeOff``, ``ForgeNbOn``,
``ForgeIds``, ``ForgeReflood``): a radio next to a victim that makes up Algorithm 2's
commands under the ids they claim, in plain and secured form (a made-up MAC).

Every attacker counts what it sent by the sender id the frame claims and its message
name (``sent``), and keeps every frame with its send time (``log``), so a trace can be
checked against it: frames under a victim's id are the victim's plus the attacker's.
"""

from __future__ import annotations

from collections import Counter

from wsan_nav.dbc import NONE_ID, SENDER_MASK, UGV_ID
from wsan_nav.dbc.protocol import FRESH, MAC, choices, meaning, secured_forms
from wsan_nav.firmware.frames import Codec, Decoded, FrameError
from wsan_nav.firmware.hal import Frame, Hal

FAKE_MAC = 0x2A
MALFORMED = "malformed"  # what ``sent`` calls a frame that decodes as no message


class _Attacker:
    """What every attacker shares: its HAL, codec, and counts of what it sent."""

    def __init__(self, hal: Hal, codec: Codec) -> None:
        self.hal, self.codec = hal, codec
        self.sent: Counter[tuple[int, str]] = Counter()  # (claimed sender, name) -> frames
        self.log: list[tuple[int, Frame]] = []  # (send time in ms, frame), in order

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
        self.log.append((self.hal.millis(), frame))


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
            self._heard.add(frame.can_id & SENDER_MASK)
        now = self.hal.millis()
        if now >= self._next and now < self.until_ms:
            self._next = now + self.period_ms
            for node in sorted(self._heard)[:8]:
                self._transmit(self.codec.encode("LEVEL", node, Level=0), "LEVEL")  # a target
                self._transmit(Frame(self.codec.frame_id("LEVEL", node), b"\xff"), MALFORMED)

    def wake_at(self) -> int | None:
        return self._next if self._next < self.until_ms else None


class _Forger(_Attacker):
    """A radio next to ``victim`` without the key: it hears what the victim hears and
    sends each forged command twice, plain and in its secured form with a made-up MAC
    (so it is tried whichever mode the field runs)."""

    def __init__(self, victim: int, hal: Hal, codec: Codec, period_ms: int = 100) -> None:
        super().__init__(hal, codec)
        self.victim, self.period_ms = victim, period_ms
        self._next: int | None = None
        self._count = 0

    def _forge(self, name: str, sender: int, **signals: int) -> None:
        self._transmit(self.codec.encode(name, sender, **signals), name)
        form = secured_forms()[name]
        secured = {signal: signals[signal] for signal in form.carried}
        if form.fresh_bits:
            secured[FRESH] = self.hal.millis() & ((1 << form.fresh_bits) - 1)
        secured[MAC] = FAKE_MAC
        self._transmit(self.codec.encode(form.name, sender, **secured), form.name)

    def _heard(self) -> list[Decoded]:
        """What arrived since the last loop, by plain meaning (a MAC hides nothing)."""
        heard = []
        while (frame := self.hal.recv()) is not None:
            try:
                name, sender, signals = self.codec.decode(frame)
            except FrameError:
                continue
            heard.append(Decoded(meaning(name), sender, signals))
        return heard

    def wake_at(self) -> int | None:
        return self._next


class _PeriodicForger(_Forger):
    """Sends its forgery every ``period_ms``, for ever."""

    phase = 0  # the latest phase its frames carry: forgeries that claim one claim it

    def setup(self) -> None:
        self._next = self.hal.millis()

    def loop(self) -> None:
        for decoded in self._heard():
            self.phase = decoded.signals.get("Phase", self.phase)  # UGV's or the nodes' answers
        now = self.hal.millis()
        if now >= self._next:
            self._next = now + self.period_ms
            self._count += 1
            self._send_forgery()

    def _send_forgery(self) -> None:
        raise NotImplementedError


class ForgeActuate(_PeriodicForger):
    """Tells the victim to actuate at f2, under the id of one of its neighbours, for the
    phase in progress (a phase whose end the victim heard it would not take)."""

    def __init__(self, victim: int, hal: Hal, codec: Codec, claimed: int) -> None:
        super().__init__(victim, hal, codec)
        self.claimed = claimed

    def _send_forgery(self) -> None:
        f2 = choices("NB_ACTUATE", "Frequency")["F2"]
        self._forge("NB_ACTUATE", self.claimed, Dest=self.victim, Frequency=f2, Phase=self.phase)


class ForgeNbOn(_PeriodicForger):
    """Tells the victim, as the UGV, to become B of a triplet (heard when the victim is
    within the UGV's range)."""

    def _send_forgery(self) -> None:
        self._forge("UGV_NB_ON", UGV_ID, Dest=self.victim, Phase=self._count % 256, Beacon=0)


class ForgeReflood(_PeriodicForger):
    """Asks the field, as the victim, to re-flood its levels: a new epoch every time."""

    def __init__(self, victim: int, hal: Hal, codec: Codec) -> None:
        super().__init__(victim, hal, codec, period_ms=250)

    def _send_forgery(self) -> None:
        self._forge("REFLOOD", self.victim, Epoch=(100 + self._count) % 256)


class ForgeOff(_Forger):
    """Ends phases early: ``delay_ms`` after a B it hears reports its triplet, it
    switches the triplet off as the UGV."""

    def __init__(self, victim: int, hal: Hal, codec: Codec, delay_ms: int = 40) -> None:
        super().__init__(victim, hal, codec)
        self.delay_ms = delay_ms
        self._due: list[tuple[int, dict[str, int]]] = []

    def loop(self) -> None:
        now = self.hal.millis()
        for decoded in self._heard():
            if decoded.name == "NB_IDS":
                signals = decoded.signals
                off = {"Phase": signals["Phase"], "NodeA": signals["NodeA"]}
                minimum = choices("UGV_OFF", "Reason")["MINIMUM"]
                off.update(NodeB=decoded.sender, NodeC=signals["NodeC"], Reason=minimum)
                self._due.append((now + self.delay_ms, off))
        while self._due and self._due[0][0] <= now:
            self._forge("UGV_OFF", UGV_ID, **self._due.pop(0)[1])
        self._next = self._due[0][0] if self._due else None


class ForgeIds(_Forger):
    """Sends the UGV the wrong triplet: as soon as a B it hears queries its neighbours,
    it reports, as B, that B has neither A nor C."""

    def loop(self) -> None:
        for decoded in self._heard():
            if decoded.name == "NB_QUERY":
                phase = decoded.signals["Phase"]
                self._forge(
                    "NB_IDS", decoded.sender, Dest=UGV_ID, Phase=phase, NodeA=NONE_ID, NodeC=NONE_ID
                )
