"""Node firmware: a superloop over the HAL running Algorithm 1 (level assignment).

The firmware knows its own id, whether it is a target, and what arrives in frames;
it never sees a coordinate, the graph or python-can.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from dbc import UNASSIGNED_LEVEL
from firmware.frames import Codec, FrameError
from firmware.hal import Hal

INFINITE_LEVEL = UNASSIGNED_LEVEL


@dataclass(frozen=True)
class NodeConfig:
    """Tunables of the node firmware.

    A level counts as settled after ``settle_factor * d_estimate * hop_ms`` ms without
    a change: the paper's "some factor of D units of time".
    """

    d_estimate: int = 40
    hop_ms: int = 10
    settle_factor: float = 2.0
    frames_per_loop: int = 8

    @property
    def settle_ms(self) -> int:
        """Quiet time after which a node treats its level as final."""
        return max(1, int(self.settle_factor * self.d_estimate * self.hop_ms))


class NodeFirmware:
    """One stationary node. Call ``setup()`` once, then ``loop()`` forever."""

    def __init__(
        self, node_id: int, is_target: bool, hal: Hal, codec: Codec, config: NodeConfig
    ) -> None:
        self.node_id = node_id
        self.is_target = is_target
        self.hal = hal
        self.codec = codec
        self.config = config
        self.level = INFINITE_LEVEL
        self.broadcasts = 0
        self.frames_sent = 0
        self.frames_received = 0
        self.dropped: Counter[str] = Counter()
        self._last_change_ms = 0

    # -- superloop -------------------------------------------------------------------
    def setup(self) -> None:
        """Power-on: Algorithm 1 lines 1-5."""
        self.hal.actuator_off()
        self._last_change_ms = self.hal.millis()
        if self.is_target:
            self._set_level(0)

    def loop(self) -> None:
        """Handle up to ``frames_per_loop`` received frames and return."""
        for _ in range(self.config.frames_per_loop):
            frame = self.hal.recv()
            if frame is None:
                return
            self.frames_received += 1
            try:
                decoded = self.codec.decode(frame)
            except FrameError as error:
                self.dropped[error.reason.value] += 1
                continue
            handler = self._handlers.get(decoded.name)
            if handler is None:
                self.dropped["not_for_nodes"] += 1
                continue
            handler(self, decoded.sender, decoded.signals)

    @property
    def settled(self) -> bool:
        """True once the level has been quiet for the settle time."""
        return self.hal.millis() - self._last_change_ms >= self.config.settle_ms

    def wake_at(self) -> int | None:
        """When ``loop()`` next has timed work (the settle deadline), else None."""
        deadline = self._last_change_ms + self.config.settle_ms
        return deadline if deadline > self.hal.millis() else None

    # -- Algorithm 1 -------------------------------------------------------------------
    def _on_level(self, sender: int, signals: dict[str, int]) -> None:
        received = signals["Level"]
        if self.level > received + 1:
            self._set_level(received + 1)

    def _set_level(self, level: int) -> None:
        self.level = level
        self._last_change_ms = self.hal.millis()
        self._send("LEVEL", Level=level)
        self.broadcasts += 1

    def _send(self, name: str, **signals: int) -> None:
        self.hal.send(self.codec.encode(name, self.node_id, **signals))
        self.frames_sent += 1

    _handlers = {"LEVEL": _on_level}
