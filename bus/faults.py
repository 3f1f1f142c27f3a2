"""Seeded faults of the radio channel, applied per delivery (frame x receiver).

Independent loss, bursty loss (a Gilbert-Elliott two-state channel per receiver),
delay jitter, duplicated deliveries and reordering (a delivery held back past later
ones). The medium applies them in the delay line, so firmware sees only their effect.

The draws for a delivery are a keyed hash of (seed, receiver, frame id, how many frames
of that id the receiver was offered before), not the next numbers of one stream: every
runtime loses the same frames of a mission that takes the same course, even when frames
of different senders interleave differently (a rehearsal on the wall clock and the
in-process run on the emulated clock). The one exception is the bursty channel's state:
a burst is a stretch of consecutive deliveries to one receiver, whoever sent them, so
it follows the order in which frames reach it (which differs between runtimes).
"""

from __future__ import annotations

import hashlib
import math
from collections import Counter
from dataclasses import asdict, dataclass

from wsan_nav.dbc import stream_frame_id


@dataclass(frozen=True)
class ChannelFaults:
    """Fault rates of every link; the default is the paper's perfect network."""

    loss: float = 0.0
    burst_enter: float = 0.0  # Gilbert-Elliott: P(good -> bad) per delivery
    burst_exit: float = 0.5  # P(bad -> good) per delivery
    burst_loss: float = 1.0  # loss probability while bad
    jitter_ms: int = 0  # extra uniform delay 0..jitter_ms
    duplicate: float = 0.0
    reorder: float = 0.0  # probability a delivery is held back by reorder_ms
    reorder_ms: int = 25

    def __post_init__(self) -> None:
        for name in ("loss", "burst_enter", "burst_exit", "burst_loss", "duplicate", "reorder"):
            value = getattr(self, name)
            if not (0.0 <= value <= 1.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a probability in [0, 1], got {value}")
        if self.burst_enter > 0 and self.burst_exit <= 0:
            raise ValueError("a bursty channel needs burst_exit > 0 to leave the bad state")
        if self.jitter_ms < 0 or self.reorder_ms < 0:
            raise ValueError("jitter and reorder delays must be >= 0 ms")

    @property
    def active(self) -> bool:
        """True if any fault is switched on."""
        return self != ChannelFaults()

    @property
    def extra_delay_ms(self) -> int:
        """The most a delivery can be late beyond the medium's own delay: what every
        timeout that waits for an answer must allow for."""
        return self.jitter_ms + (self.reorder_ms if self.reorder else 0)

    def to_json(self) -> dict:
        """The settings, for scenario files."""
        return asdict(self)


class LinkFaults:
    """The fault process of one receiver (``name``: who it is, the same in every runtime)."""

    def __init__(self, faults: ChannelFaults, seed: int, name: object) -> None:
        self.faults = faults
        self._key = f"{seed}:faults:{name}:".encode()
        self._offered: Counter[int] = Counter()  # frame id -> frames of it offered so far
        self._deliveries = 0  # frames offered so far, of any id (the burst state's clock)
        self._bad = False
        self.lost = 0
        self.duplicated = 0
        self.reordered = 0

    def _draws(self, what: bytes) -> list[float]:
        """Eight uniform numbers in [0, 1), the same for the same ``what``."""
        digest = hashlib.blake2b(self._key + what, digest_size=32).hexdigest()
        return [int(digest[i : i + 8], 16) / 2**32 for i in range(0, 64, 8)]

    def _frame_draws(self, can_id: int) -> list[float]:
        """The draws of the next frame with id ``can_id``."""
        count = self._offered[can_id]
        self._offered[can_id] = count + 1
        return self._draws(b"%d:%d" % (stream_frame_id(can_id), count))  # as in wsan-nav 1

    def deliveries(self, due: int, can_id: int) -> list[int]:
        """The times at which one arriving frame is delivered: [], [t] or [t, t2]."""
        f = self.faults
        loss, jitter, reorder, duplicate, later, *_ = self._frame_draws(can_id)
        if f.burst_enter:
            self._deliveries += 1
            burst, loss, *_ = self._draws(b"burst:%d" % self._deliveries)
            self._bad = burst >= f.burst_exit if self._bad else burst < f.burst_enter
        if loss < (f.burst_loss if self._bad else f.loss):
            self.lost += 1
            return []
        if f.jitter_ms:
            due += int(jitter * (f.jitter_ms + 1))
        if f.reorder and reorder < f.reorder:
            self.reordered += 1
            due += f.reorder_ms
        times = [due]
        if f.duplicate and duplicate < f.duplicate:
            self.duplicated += 1
            times.append(due + 1 + int(later * 5))
        return times
