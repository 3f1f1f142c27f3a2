"""How a node keeps its level: the strategies behind the one node superloop.

``OneShotFlooding`` is Algorithm 1 as the paper has it: a level only ever falls, and
each fall is broadcast once. ``SoftState`` is the hardened mode's: the level is one more
than the lowest level heard from a neighbour recently, re-advertised every refresh
period (with seeded jitter), neighbours not heard for a while are forgotten, broadcasts
are spaced, and a ``REFLOOD`` makes the field re-advertise and forget the silent at
once. The node's configuration chooses one (``upkeep_for``); the node calls the same
four methods whichever it is.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from wsan_nav.dbc import UNASSIGNED_LEVEL
from wsan_nav.firmware.prng import JITTER, XorShift32, mix_seed

if TYPE_CHECKING:
    from wsan_nav.firmware.node import NodeFirmware

INFINITE_LEVEL = UNASSIGNED_LEVEL
IGNORED = "ignored"  # a valid frame that is not for this node


class OneShotFlooding:
    """The paper's Algorithm 1: lines 6-12, nothing timed."""

    def __init__(self, node: NodeFirmware) -> None:
        self.node = node

    def start(self, now: int) -> None:
        """Power-on: nothing to schedule."""

    def heard(self, sender: int, level: int) -> None:
        """A neighbour's ``LEVEL``: take one more than it if that is lower."""
        if self.node.level > level + 1:
            self.node.set_level(level + 1)

    def reflood(self, sender: int, epoch: int) -> str | None:
        """The paper's nodes know no re-flood."""
        return IGNORED

    def timers(self, now: int) -> None:
        """Nothing timed."""

    def wake_times(self) -> list[int]:
        return []


class SoftState:
    """Hardened: soft-state levels kept alive by refreshes, forgotten when silent."""

    def __init__(self, node: NodeFirmware) -> None:
        self.node, self.config = node, node.config
        self._jitter_rng = XorShift32(mix_seed(self.config.seed, node.node_id, JITTER))
        self._table: dict[int, tuple[int, int]] = {}  # neighbour -> (level, heard at)
        self._next_refresh = 0
        self._last_broadcast = -(10**9)
        self._broadcast_due: int | None = None
        self._reflood_epoch: int | None = None
        self._reflood_at = -(10**9)  # when the last REFLOOD was acted on
        self._purge_at: int | None = None  # forget neighbours not re-heard by then

    def start(self, now: int) -> None:
        """Power-on: the first refresh after a seeded jitter."""
        self._next_refresh = now + self._jitter()

    def heard(self, sender: int, level: int) -> None:
        self._table[sender] = (level, self.node.hal.millis())
        self._recompute()

    def reflood(self, sender: int, epoch: int) -> str | None:
        """Pass the request on once, re-advertise now, and forget at the end of the
        window every neighbour that did not re-advertise (dead nodes' levels go without
        waiting for them to expire)."""
        now = self.node.hal.millis()
        if epoch == self._reflood_epoch:
            return IGNORED  # already acted on (the flood comes back from every side)
        if now - self._reflood_at < self.config.reflood_holdoff_ms:
            return "rate_limited"  # bounds what a forged request can make the field send
        self._reflood_epoch, self._reflood_at = epoch, now
        self._purge_at = now + self.config.reflood_window_ms
        self.node.send("REFLOOD", Epoch=epoch)
        self._schedule_broadcast(now)
        self._next_refresh = min(self._next_refresh, now + self.config.reflood_window_ms // 2)
        return None

    def timers(self, now: int) -> None:
        if self._purge_at is not None and now >= self._purge_at:
            self._purge_at = None
            self._recompute(heard_since=self._reflood_at)
        if now >= self._next_refresh:
            self._next_refresh = now + self._jitter()
            self._recompute()
            if self._broadcast_due is None:
                self._schedule_broadcast(now)
        if self._broadcast_due is not None and now >= self._broadcast_due:
            self._broadcast_due = None
            self._last_broadcast = now
            if self.node.level != INFINITE_LEVEL:
                self.node.broadcast_level()

    def wake_times(self) -> list[int]:
        times = [self._next_refresh]
        times += [t for t in (self._broadcast_due, self._purge_at) if t is not None]
        return times

    def _jitter(self) -> int:
        return self.config.refresh_ms + self._jitter_rng.below(max(1, self.config.refresh_ms // 4))

    def _recompute(self, heard_since: int | None = None) -> None:
        """Level = 1 + the lowest level of a neighbour heard recently (0 for targets).

        Neighbours not heard within the expiry time, or since ``heard_since``, are
        forgotten first.
        """
        node, config = self.node, self.config
        now, expiry = node.hal.millis(), config.refresh_ms * config.expiry_refreshes
        oldest = now - expiry if heard_since is None else max(now - expiry, heard_since)
        for neighbour in [n for n, (_, heard) in self._table.items() if heard < oldest]:
            del self._table[neighbour]
        if node.is_target:
            level = 0
        else:
            live = [level for level, _ in self._table.values() if level != INFINITE_LEVEL]
            level = min(live) + 1 if live else INFINITE_LEVEL
            if level > min(config.max_level, 3 * config.d_estimate):
                level = INFINITE_LEVEL
        if level != node.level:
            node.level = level
            node.level_changed(now)
            self._schedule_broadcast(now)

    def _schedule_broadcast(self, now: int) -> None:
        earliest = self._last_broadcast + self.config.min_gap_ms
        self._broadcast_due = max(now, earliest)


def upkeep_for(node: NodeFirmware) -> OneShotFlooding | SoftState:
    """The strategy the node's configuration chooses."""
    return SoftState(node) if node.config.hardened else OneShotFlooding(node)
