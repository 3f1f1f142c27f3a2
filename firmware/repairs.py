"""How a node serves Algorithm 2 when frames go missing: the strategies behind the one
node superloop, as ``upkeep.py``'s are for Algorithm 1.

``AsThePaper`` sends everything once, and keeps a stale actuator from breaking Eq. 3's
premise (every mode; deviations from the paper, whose actuators go off by ``UGV_OFF``
only): a later phase switches off a node whose ``UGV_OFF`` was lost; a repeated
``UGV_NB_ON`` is answered with the triplet already formed (its ``NB_IDS`` was lost); and
B re-sends ``NB_ACTUATE`` every ``renew_ms`` while its phase lasts: a lease, without
which a member goes off after ``lease_ms`` (its B crashed, or the end of the phase never
reached it). ``Repairing`` is the hardened mode's: frames from a sender beyond its rate
are dropped, and so is a frame claiming to be this node's own; a repeated ``UGV_NB_ON``
is ignored while B still asks; B asks its neighbours again while no lower one answered;
``NB_ACTUATE`` (idempotent) goes out more than once. The node's configuration chooses
one (``repairs_for``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from wsan_nav.dbc import NONE_ID
from wsan_nav.dbc.protocol import later_phase
from wsan_nav.firmware.upkeep import IGNORED

if TYPE_CHECKING:
    from wsan_nav.firmware.node import NodeFirmware

NOT_REPEATED = "not repeated"  # a UGV_NB_ON of a phase this node serves for the first time


class AsThePaper:
    """The paper's node side of Algorithm 2, with the repairs every mode has (above)."""

    screens = False  # the superloop asks ``screen`` nothing
    repeats = 1  # copies of each NB_ACTUATE

    def __init__(self, node: NodeFirmware) -> None:
        self.node = node
        self.config = node.config
        self._renew_at: int | None = None  # as B: when to renew the members' lease
        self._lease_until: int | None = None  # as a member: off at this time unless renewed

    def screen(self, sender: int) -> str | None:
        """Every sender's frames are taken."""
        return None

    def phase_began(self, phase: int) -> None:
        """A ``UGV_REQUEST`` of a later phase while still actuating for an earlier one: its
        ``UGV_OFF`` and B's ``NB_OFF`` were lost, off it goes (the paper's actuators go
        off by ``UGV_OFF`` only). B does not relay yet: with random delivery delays the
        request may overtake the ``UGV_OFF`` it follows, and B relays when that arrives."""
        node = self.node
        if node.actuating is not None and later_phase(phase, node.act_phase):
            node.phase_over()

    def phase_passed(self, ugv: int, phase: int) -> bool:
        """A ``UGV_NB_ON`` or ``UGV_OFF`` of ``ugv``, or an ``NB_ACTUATE`` at its
        frequencies (a later B's, heard by a node the UGV no longer reaches), for a later
        phase than the one this node last actuated for: they follow the reply window,
        which no ``UGV_OFF`` of the earlier phase is still on its way through, so that
        ``UGV_OFF`` was lost. Off, and as that phase's B, relay it to the members. True
        if the node acted on it."""
        node, earlier = self.node, self.node.act_phase
        if earlier is None or node.serving != ugv or not later_phase(phase, earlier):
            return False
        was_on = node.actuating is not None
        if was_on:
            node.phase_over()
        return node.relay_off(ugv, earlier) or was_on

    def repeated_nb_on(self, ugv: int, phase: int) -> str | None:
        """The triplet formed for this UGV's phase announced again (its ``NB_IDS`` was
        lost): starting afresh, as the pseudo-code does, could pick another C while the
        first one actuates. Phases are counted per UGV: another UGV's phase of the same
        number is a new request."""
        node = self.node
        if node.served and node.served[:2] == (ugv, phase):
            node.serving = ugv
            node.announce(*node.served[1:])
            return None
        return NOT_REPEATED

    def ask_again(self, replies: dict[int, int], lower: list[int]) -> bool:
        """B chooses from the replies of one query window."""
        return False

    def began_leading(self, now: int) -> None:
        """A lease on the members' actuators, renewed every ``renew_ms`` while the phase
        lasts: a member whose B crashed, or ended the phase without the member hearing
        it, goes off within ``lease_ms`` even where the UGV's radio does not reach."""
        served = self.node.served
        if served is not None and served[2:] != (NONE_ID, NONE_ID):
            self._renew_at = now + self.config.renew_ms

    def stopped_leading(self) -> None:
        """As B, the phase ended, or this node is a member now: no more renewals."""
        self._renew_at = None

    def leased(self, now: int) -> None:
        """As a member, B switched the actuator on, or renewed it."""
        self._lease_until = now + self.config.lease_ms

    def renewed_after_end(self, phase: int) -> None:
        """B missed the end of its phase (its UGV_OFF, the UGV's later frames), the
        member did not: it tells B, which goes off and relays (``NB_OFF`` from a member)."""
        self.node.send("NB_OFF", Phase=phase)

    def timers(self, now: int) -> None:
        """As B: renew the lease (``NB_ACTUATE`` again, once each); as a member: off once
        the lease ran out (a later renewal switches it on again: B is still there)."""
        node = self.node
        if self._renew_at is not None and now >= self._renew_at:
            self._renew_at = now + self.config.renew_ms
            node.switch_members_on(*node.served[1:])
        if self._lease_until is not None and now >= self._lease_until:
            self._lease_until = None
            if node.actuating is not None and node.act_by != node.node_id:
                node.actuate(None)

    def wake_times(self) -> list[int]:
        return [t for t in (self._renew_at, self._lease_until) if t is not None]


class Repairing(AsThePaper):
    """Hardened: rate limits, more copies, B asks again, and a repeated ``UGV_NB_ON`` is
    ignored while B still asks."""

    screens = True

    def __init__(self, node: NodeFirmware) -> None:
        super().__init__(node)
        self.repeats = self.config.repeats
        self._buckets: dict[int, tuple[float, int]] = {}  # sender -> (tokens, last frame)

    def screen(self, sender: int) -> str | None:
        """Per-sender token bucket, and no frame may claim to come from this node."""
        if sender == self.node.node_id:
            return "spoofed_self"
        now = self.node.hal.millis()
        rate, burst = self.config.rate_per_s, self.config.rate_burst
        tokens, last = self._buckets.get(sender, (float(burst), now))
        tokens = min(burst, tokens + (now - last) * rate / 1000)
        if tokens < 1.0:
            self._buckets[sender] = (tokens, now)
            return "rate_limited"
        self._buckets[sender] = (tokens - 1.0, now)
        return None

    def repeated_nb_on(self, ugv: int, phase: int) -> str | None:
        """Ignored while B still asks its neighbours for this UGV's phase."""
        node = self.node
        if phase == node.b_phase and ugv == node.serving:
            return IGNORED
        return super().repeated_nb_on(ugv, phase)

    def ask_again(self, replies: dict[int, int], lower: list[int]) -> bool:
        """Within ``query_rounds``, while no lower neighbour or fewer than two answered."""
        node = self.node
        if node.b_rounds < self.config.query_rounds and (not lower or len(replies) < 2):
            node.b_rounds += 1
            return True
        return False


def repairs_for(node: NodeFirmware) -> AsThePaper:
    """The strategy the node's configuration chooses."""
    return Repairing(node) if node.config.hardened else AsThePaper(node)
