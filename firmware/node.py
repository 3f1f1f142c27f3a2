"""Node firmware: a superloop over the HAL running both sides of the paper.

Algorithm 1 (level assignment) and the node side of Algorithm 2 (answer the UGV,
act as B, A or C). The firmware knows its own id, whether it is a target, and what
arrives in frames; it never sees a coordinate, the graph or python-can.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from dbc import NONE_ID, UGV_ID, UNASSIGNED_LEVEL
from firmware.frames import Codec, FrameError
from firmware.hal import Hal
from firmware.prng import XorShift32, mix_seed

INFINITE_LEVEL = UNASSIGNED_LEVEL
F1, F2, F3 = 0, 1, 2  # actuation frequencies of A, B and C
ALGORITHM_1 = frozenset({"LEVEL"})


@dataclass(frozen=True)
class NodeConfig:
    """Tunables of the node firmware.

    A level counts as settled after ``settle_factor * d_estimate * hop_ms`` ms without
    a change: the paper's "some factor of D units of time". As B, a node collects its
    neighbours' replies for ``query_window_ms``.
    """

    d_estimate: int = 40
    hop_ms: int = 10
    settle_factor: float = 2.0
    query_window_ms: int = 30
    frames_per_loop: int = 8
    seed: int = 1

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
        self._settle_ms = config.settle_ms
        self.level = INFINITE_LEVEL
        self.broadcasts = 0
        self.frames_sent = 0
        self.frames_received = 0
        self.sent_by_type: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.actuating: int | None = None
        self._last_change_ms = 0
        self._rng = XorShift32(mix_seed(config.seed, node_id))
        # state while acting as B: phase, reply deadline, replies (neighbour -> level)
        self._b_phase: int | None = None
        self._b_deadline = 0
        self._b_replies: dict[int, int] = {}

    # -- superloop -------------------------------------------------------------------
    def setup(self) -> None:
        """Power-on: actuator off; Algorithm 1 lines 1-5."""
        self._actuate(None)
        self._last_change_ms = self.hal.millis()
        if self.is_target:
            self._set_level(0)

    def loop(self) -> None:
        """Handle up to ``frames_per_loop`` received frames, then the B timer; return."""
        for _ in range(self.config.frames_per_loop):
            frame = self.hal.recv()
            if frame is None:
                break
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
        if self._b_phase is not None and self.hal.millis() >= self._b_deadline:
            self._finish_as_b()

    @property
    def settled(self) -> bool:
        """True once the level has been quiet for the settle time."""
        return self.hal.millis() - self._last_change_ms >= self._settle_ms

    def wake_at(self) -> int | None:
        """When ``loop()`` next has timed work, else None (tickless idle)."""
        settle = self._last_change_ms + self._settle_ms
        if self._b_phase is None:
            return settle if settle > self.hal.millis() else None
        return min(settle, self._b_deadline) if settle > self.hal.millis() else self._b_deadline

    @property
    def algorithm2_frames(self) -> int:
        """Frames this node sent for Algorithm 2."""
        return sum(n for name, n in self.sent_by_type.items() if name not in ALGORITHM_1)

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

    # -- Algorithm 2, lines 15-36 --------------------------------------------------------
    def _on_ugv_request(self, sender: int, signals: dict[str, int]) -> None:
        if sender != UGV_ID:
            self.dropped["not_from_ugv"] += 1
            return
        self._send(
            "LEVEL_REPLY",
            Dest=UGV_ID,
            Phase=signals["Phase"],
            Level=self.level,
            IsTarget=int(self.is_target),
        )

    def _on_nb_on(self, sender: int, signals: dict[str, int]) -> None:
        if signals["Dest"] != self.node_id:
            return
        if sender != UGV_ID or self.level == INFINITE_LEVEL:
            self.dropped["not_from_ugv" if sender != UGV_ID else "no_level"] += 1
            return
        if signals["Beacon"]:  # single-beacon baseline: B alone actuates
            self._send("NB_IDS", Dest=UGV_ID, Phase=signals["Phase"], NodeA=NONE_ID, NodeC=NONE_ID)
            self._actuate(F2)
            return
        self._b_phase = signals["Phase"]
        self._b_deadline = self.hal.millis() + self.config.query_window_ms
        self._b_replies = {}
        self._send("NB_QUERY", Phase=self._b_phase, Level=self.level)

    def _on_nb_query(self, sender: int, signals: dict[str, int]) -> None:
        if self.level == INFINITE_LEVEL:
            return  # a node without a level cannot help B
        self._send("NB_REPLY", Dest=sender, Phase=signals["Phase"], Level=self.level)

    def _on_nb_reply(self, sender: int, signals: dict[str, int]) -> None:
        if signals["Dest"] != self.node_id or signals["Phase"] != self._b_phase:
            return
        self._b_replies[sender] = signals["Level"]

    def _finish_as_b(self) -> None:
        """Lines 23-25: choose C (lower level) and A (another neighbour), switch on."""
        phase, replies = self._b_phase, self._b_replies
        self._b_phase, self._b_replies = None, {}
        lower = sorted(node for node, level in replies.items() if level < self.level)
        node_c = self._lowest(lower, replies) if lower else NONE_ID
        others = sorted(node for node in replies if node != node_c)
        node_a = self._lowest(others, replies) if others else NONE_ID
        if node_a != NONE_ID:
            self._send("NB_ACTUATE", Dest=node_a, Frequency=F1, Phase=phase)
        if node_c != NONE_ID:
            self._send("NB_ACTUATE", Dest=node_c, Frequency=F3, Phase=phase)
        self._send("NB_IDS", Dest=UGV_ID, Phase=phase, NodeA=node_a, NodeC=node_c)
        self._actuate(F2)

    def _lowest(self, candidates: list[int], levels: dict[int, int]) -> int:
        """The lowest-level candidate; ties broken by the node's seeded PRNG."""
        best = min(levels[node] for node in candidates)
        return self._rng.pick([node for node in candidates if levels[node] == best])

    def _on_nb_actuate(self, sender: int, signals: dict[str, int]) -> None:
        if signals["Dest"] == self.node_id:
            self._actuate(signals["Frequency"])

    def _on_off(self, sender: int, signals: dict[str, int]) -> None:
        if sender != UGV_ID:
            self.dropped["not_from_ugv"] += 1
            return
        if self.node_id in (signals["NodeA"], signals["NodeB"], signals["NodeC"]):
            self._actuate(None)

    def _on_ugv_only(self, sender: int, signals: dict[str, int]) -> None:
        """Frames meant for the UGV (replies of other nodes): not for a node."""

    # -- HAL helpers ----------------------------------------------------------------------
    def _actuate(self, frequency: int | None) -> None:
        self.actuating = frequency
        if frequency is None:
            self.hal.actuator_off()
        else:
            self.hal.actuator_on(frequency)

    def _send(self, name: str, **signals: int) -> None:
        self.hal.send(self.codec.encode(name, self.node_id, **signals))
        self.frames_sent += 1
        self.sent_by_type[name] += 1

    _handlers = {
        "LEVEL": _on_level,
        "UGV_REQUEST": _on_ugv_request,
        "UGV_NB_ON": _on_nb_on,
        "NB_QUERY": _on_nb_query,
        "NB_REPLY": _on_nb_reply,
        "NB_ACTUATE": _on_nb_actuate,
        "UGV_OFF": _on_off,
        "LEVEL_REPLY": _on_ugv_only,
        "NB_IDS": _on_ugv_only,
    }
