"""Node firmware: a superloop over the HAL running both sides of the paper.

Algorithm 1 (level assignment) and the node side of Algorithm 2 (answer the UGV,
act as B, A or C). The firmware knows its own id, whether it is a target, and what
arrives in frames; it never sees a coordinate, the graph or python-can.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from wsan_nav.dbc import MAX_NODE_ID, NONE_ID
from wsan_nav.dbc.protocol import (
    choices,
    frequency_owner,
    frequency_set,
    secured_forms,
    sent_by,
    ugv_ids,
)
from wsan_nav.firmware.frames import Codec, FrameError
from wsan_nav.firmware.hal import Hal
from wsan_nav.firmware.prng import XorShift32, mix_seed
from wsan_nav.firmware.repairs import NOT_REPEATED, repairs_for
from wsan_nav.firmware.secoc import link
from wsan_nav.firmware.upkeep import IGNORED, INFINITE_LEVEL, upkeep_for

ALGORITHM_1 = frozenset({"LEVEL", secured_forms()["LEVEL"].name})  # as on the wire
_BEACON = choices("UGV_NB_ON", "Beacon")  # TRIPLET, SINGLE, HOP
_FROM_UGV, _FROM_NODES = sent_by("UGV"), sent_by("NODE")  # the DBC's transmitters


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
    # hardened mode (off: the paper's exact behaviour)
    hardened: bool = False
    refresh_ms: int = 200  # soft state: re-advertise the level this often (+ jitter)
    expiry_refreshes: int = 6  # forget a neighbour not heard for this many refreshes
    min_gap_ms: int = 15  # at most one own LEVEL per this many ms
    max_level: int = 250  # counting up past this (or 3 D) means "no route": unassigned
    rate_per_s: float = 200.0  # per-sender token bucket: sustained frames per second
    rate_burst: int = 12  # ... and the burst it tolerates
    auth_key: bytes | None = None  # authenticated mode: the deployment's SecOC master key
    query_rounds: int = 3  # as B: ask again while no lower-level neighbour answered
    repeats: int = 2  # send each NB_ACTUATE this many times (they are idempotent)
    lease_ms: int = 150  # a member B switched on goes off unless B renews it this often
    reflood_window_ms: int = 80  # after a REFLOOD: forget neighbours not heard again by then
    reflood_holdoff_ms: int = 1000  # act on at most one REFLOOD per this many ms
    ugvs: int = 1  # UGVs in the field: with more, a busy node answers no B's query and a
    # B without a lower neighbour switches nobody on (other UGVs may need them)

    def __post_init__(self) -> None:
        if not 1 <= self.ugvs <= len(ugv_ids()):
            raise ValueError(
                f"ugvs must be 1 to {len(ugv_ids())} (the DBC's UGVs), got {self.ugvs}"
            )

    @property
    def ugv_ids(self) -> frozenset[int]:
        """The sender ids of the deployment's UGVs: UGV frames from others are refused."""
        return frozenset(ugv_ids()[: self.ugvs])

    @property
    def renew_ms(self) -> int:
        """B renews the lease (``NB_ACTUATE`` again) this often: four losses in a row
        before a member goes off while B lasts."""
        return self.lease_ms // 4

    @property
    def settle_ms(self) -> int:
        """Quiet time after which a node treats its level as final (in hardened mode
        at least long enough to forget a dead neighbour and hear two refreshes)."""
        settle = max(1, int(self.settle_factor * self.d_estimate * self.hop_ms))
        if self.hardened:
            settle = max(settle, (self.expiry_refreshes + 2) * self.refresh_ms)
        return settle


class NodeFirmware:
    """One stationary node. Call ``setup()`` once, then ``loop()`` forever."""

    def __init__(
        self, node_id: int, is_target: bool, hal: Hal, codec: Codec, config: NodeConfig
    ) -> None:
        self.node_id = node_id
        self.is_target = is_target
        self.hal = hal
        self.codec = link(codec, config.auth_key, node_id, hal.millis)
        self.config = config
        self._settle_ms = config.settle_ms
        self._ugvs = config.ugv_ids
        self._frames_per_loop = config.frames_per_loop
        self.level = INFINITE_LEVEL
        self.advertised: int | None = None  # the level of the last LEVEL frame sent
        self.broadcasts = 0
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_handled = 0
        self.frames_ignored = 0
        self.sent_by_type: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.actuating: int | None = None
        self._last_change_ms = 0
        self._ties = XorShift32(mix_seed(config.seed, node_id))
        # state while acting as B: phase, reply deadline, replies (neighbour -> level)
        self.b_phase: int | None = None
        self._b_deadline = 0
        self._b_replies: dict[int, int] = {}
        self.b_rounds = 0
        self.act_phase: int | None = None  # the phase the actuator was switched on for
        self.act_by: int | None = None  # ... and the B that switched it on
        self.served: tuple[int, int, int, int] | None = None  # as B: (UGV, phase, A, C)
        self.b_beacon = _BEACON["TRIPLET"]  # as B: who actuates (the UGV_NB_ON's Beacon)
        self._relayed: tuple[int, int] | None = None  # as B: the (UGV, phase) NB_OFF ended
        self._switched_off: tuple[int, int] | None = None  # (B, phase) whose end was heard
        self._switched_off_at = 0  # ... when
        self.serving: int | None = None  # the UGV of the triplet this node was last part of
        self._upkeep = upkeep_for(self)  # how the level is kept: one-shot or soft state
        self._repairs = repairs_for(self)  # how lost Algorithm 2 frames are made good
        self._screen = self._repairs.screen if self._repairs.screens else None

    # -- superloop -------------------------------------------------------------------
    def setup(self) -> None:
        """Power-on: actuator off; Algorithm 1 lines 1-5."""
        self.actuate(None)
        self._last_change_ms = self.hal.millis()
        self._upkeep.start(self.hal.millis())
        if self.is_target:
            self.set_level(0)

    def loop(self) -> None:
        """Handle up to ``frames_per_loop`` received frames, then the timers; return.

        Every received frame ends up counted once: handled, ignored (valid, not for
        this node) or dropped with a reason.
        """
        recv, decode, screen, ugvs = self.hal.recv, self.codec.decode, self._screen, self._ugvs
        for _ in range(self._frames_per_loop):
            frame = recv()
            if frame is None:
                break
            self.frames_received += 1
            try:
                name, sender, signals = decode(frame)
            except FrameError as error:
                self.dropped[error.reason.value] += 1
                continue
            handler = self._handlers.get(name)
            if handler is None:
                outcome = "not_for_nodes"
            elif name not in (
                _FROM_UGV if sender in ugvs else _FROM_NODES if sender <= MAX_NODE_ID else ()
            ):
                outcome = "bad_sender"  # the DBC's transmitters: UGV frames from the UGV
            elif screen is not None and (outcome := screen(sender)):
                pass
            else:
                outcome = handler(self, sender, signals)
            if outcome is None:
                self.frames_handled += 1
            elif outcome == IGNORED:
                self.frames_ignored += 1
            else:
                self.dropped[outcome] += 1
        if self.b_phase is not None and self.hal.millis() >= self._b_deadline:
            self._finish_as_b()
        self._upkeep.timers(self.hal.millis())
        self._repairs.timers(self.hal.millis())

    @property
    def settled(self) -> bool:
        """True once the level has been quiet for the settle time."""
        return self.hal.millis() - self._last_change_ms >= self._settle_ms

    def wake_at(self) -> int | None:
        """When ``loop()`` next has timed work, else None (tickless idle)."""
        times = self._upkeep.wake_times() + self._repairs.wake_times()
        if self.b_phase is not None:
            times.append(self._b_deadline)
        settle = self._last_change_ms + self._settle_ms
        if settle > self.hal.millis():
            times.append(settle)
        return min(times) if times else None

    @property
    def algorithm2_frames(self) -> int:
        """Frames this node sent for Algorithm 2."""
        return sum(n for name, n in self.sent_by_type.items() if name not in ALGORITHM_1)

    # -- Algorithm 1 -------------------------------------------------------------------
    def _on_level(self, sender: int, signals: dict[str, int]) -> str | None:
        self._upkeep.heard(sender, signals["Level"])
        return None

    def set_level(self, level: int) -> None:
        """Take ``level`` and broadcast it (Algorithm 1, lines 4 and 9)."""
        self.level = level
        self.level_changed(self.hal.millis())
        self.broadcast_level()

    def level_changed(self, now: int) -> None:
        """The level changed at ``now``: the settle time starts again."""
        self._last_change_ms = now

    def broadcast_level(self) -> None:
        """Send ``LEVEL`` with the current level."""
        self.send("LEVEL", Level=self.level)
        self.broadcasts += 1
        self.advertised = self.level

    def _on_reflood(self, sender: int, signals: dict[str, int]) -> str | None:
        return self._upkeep.reflood(sender, signals["Epoch"])

    # -- Algorithm 2, lines 15-36 --------------------------------------------------------
    @property
    def busy_with(self) -> int | None:
        """The UGV whose triplet this node is part of now (actuating, or choosing A
        and C as B), else None. One actuator, one B state: another UGV must wait."""
        if self.actuating is None and self.b_phase is None:
            return None
        return self.serving

    def _busy_for(self, ugv: int) -> bool:
        return self.busy_with not in (None, ugv)

    def _on_ugv_request(self, sender: int, signals: dict[str, int]) -> str | None:
        if self._busy_for(sender):
            return IGNORED  # part of another UGV's triplet: not a candidate B
        self._repairs.phase_began(signals["Phase"])
        phase, target = signals["Phase"], int(self.is_target)
        self.send("LEVEL_REPLY", Dest=sender, Phase=phase, Level=self.level, IsTarget=target)
        return None

    def _on_nb_on(self, sender: int, signals: dict[str, int]) -> str | None:
        passed = self._repairs.phase_passed(sender, signals["Phase"])
        if signals["Dest"] != self.node_id or self._busy_for(sender):
            return None if passed else IGNORED
        if self.level == INFINITE_LEVEL:
            return "no_level"
        if (repeated := self._repairs.repeated_nb_on(sender, signals["Phase"])) != NOT_REPEATED:
            return repeated
        self.serving = sender
        if signals["Beacon"] == _BEACON["SINGLE"]:  # a baseline: B alone actuates
            self.send("NB_IDS", Dest=sender, Phase=signals["Phase"], NodeA=NONE_ID, NodeC=NONE_ID)
            self.act_phase, self.act_by = signals["Phase"], self.node_id
            self.actuate(frequency_set(sender)[1])
            return None
        self.b_phase, self.b_beacon = signals["Phase"], signals["Beacon"]
        self._b_deadline = self.hal.millis() + self.config.query_window_ms
        self._b_replies = {}
        self.b_rounds = 1
        self.send("NB_QUERY", Phase=self.b_phase, Level=self.level)
        return None

    def _on_nb_query(self, sender: int, signals: dict[str, int]) -> str | None:
        if self.level == INFINITE_LEVEL:
            return IGNORED  # a node without a level cannot help B
        if self.config.ugvs > 1 and self.busy_with is not None:
            return IGNORED  # B may serve another UGV: only an idle node offers itself
        self.send("NB_REPLY", Dest=sender, Phase=signals["Phase"], Level=self.level)
        return None

    def _on_nb_reply(self, sender: int, signals: dict[str, int]) -> str | None:
        if signals["Dest"] != self.node_id or signals["Phase"] != self.b_phase:
            return IGNORED
        self._b_replies[sender] = signals["Level"]
        return None

    def _finish_as_b(self) -> None:
        """Lines 23-25: choose C (lower level) and A (another neighbour), switch on
        (or, by the repairs strategy, ask the neighbours again)."""
        phase, replies = self.b_phase, self._b_replies
        if self.level == INFINITE_LEVEL:  # soft state let it expire while B asked
            self.b_phase, self._b_replies = None, {}
            self.send("NB_IDS", Dest=self.serving, Phase=phase, NodeA=NONE_ID, NodeC=NONE_ID)
            return
        lower = sorted(node for node, level in replies.items() if level < self.level)
        if self._repairs.ask_again(replies, lower):
            self._b_deadline = self.hal.millis() + self.config.query_window_ms
            self.send("NB_QUERY", Phase=phase, Level=self.level)
            return
        self.b_phase, self._b_replies = None, {}
        if not lower and self.config.ugvs > 1:  # a jam: switch nobody on, keep them free
            self.send("NB_IDS", Dest=self.serving, Phase=phase, NodeA=NONE_ID, NodeC=NONE_ID)
            return
        node_c = self._lowest(lower, replies) if lower else NONE_ID
        others = sorted(node for node in replies if node != node_c)
        node_a = self._lowest(others, replies) if others else NONE_ID
        if self.b_beacon == _BEACON["HOP"]:  # the next hop alone: no A
            node_a = NONE_ID
        self.served = (self.serving, phase, node_a, node_c)
        self.announce(phase, node_a, node_c)

    def announce(self, phase: int, node_a: int, node_c: int) -> None:
        """Lines 24-25: "NB" to A and C, their ids to the UGV, our own actuator on, at
        the frequencies of the UGV served."""
        for _ in range(self._repairs.repeats):
            self.switch_members_on(phase, node_a, node_c)
        self.send("NB_IDS", Dest=self.serving, Phase=phase, NodeA=node_a, NodeC=node_c)
        self.act_phase, self.act_by = phase, self.node_id
        if self.b_beacon != _BEACON["HOP"]:  # a hop's B guides by its next hop alone
            self.actuate(frequency_set(self.serving)[1])
        self._repairs.began_leading(self.hal.millis())

    def switch_members_on(self, phase: int, node_a: int, node_c: int) -> None:
        """``NB_ACTUATE`` to A and C (those there are) at the served UGV's frequencies."""
        f_a, _, f_c = frequency_set(self.serving)
        for member, frequency in ((node_a, f_a), (node_c, f_c)):
            if member != NONE_ID:
                self.send("NB_ACTUATE", Dest=member, Frequency=frequency, Phase=phase)

    def _lowest(self, candidates: list[int], levels: dict[int, int]) -> int:
        """The lowest-level candidate; ties broken by the node's seeded PRNG."""
        best = min(levels[node] for node in candidates)
        return self._ties.pick([node for node in candidates if levels[node] == best])

    def _on_nb_actuate(self, sender: int, signals: dict[str, int]) -> str | None:
        ugv = frequency_owner(signals["Frequency"])
        if ugv not in self._ugvs:  # another UGV's set, and that UGV is not in the field
            return "foreign_frequency" if signals["Dest"] == self.node_id else IGNORED
        passed = self._repairs.phase_passed(ugv, signals["Phase"])  # a later phase's B
        if signals["Dest"] != self.node_id:
            return None if passed else IGNORED
        if self._busy_for(ugv):
            return "busy"  # already part of another UGV's triplet
        switched_on = (sender, signals["Phase"])
        if switched_on == self._switched_off:  # a renewal of a phase whose end it heard
            if self.hal.millis() - self._switched_off_at > 2 * self.config.hop_ms:
                self._repairs.renewed_after_end(signals["Phase"])  # B missed it: tell B
            return IGNORED
        if (self.act_by, self.act_phase, self.actuating) != (*switched_on, signals["Frequency"]):
            self._repairs.stopped_leading()  # a member now, not B
            self.act_phase, self.act_by, self.serving = signals["Phase"], sender, ugv
            self.actuate(signals["Frequency"])
        self._repairs.leased(self.hal.millis())
        return None

    def _on_off(self, sender: int, signals: dict[str, int]) -> str | None:
        """The triplet of B for the phase is off: B, and whoever B switched on for it
        (the authenticated UGV_OFF names B only), or a node it names. B relays it
        (``NB_OFF``) to the nodes it switched on: they may be out of the UGV's range."""
        phase, b = signals["Phase"], signals["NodeB"]
        passed = self._repairs.phase_passed(sender, phase)
        switched_on_by_b = (self.act_phase, self.act_by) == (phase, b)
        named = self.node_id in (signals["NodeA"], b, signals["NodeC"])
        if not (named or switched_on_by_b) or self._busy_for(sender):
            return None if passed else IGNORED
        self.phase_over()
        if b == self.node_id:
            self.relay_off(sender, phase)
        return None

    def _leads(self, member: int, phase: int) -> bool:
        """As B: ``phase`` is this node's own, not ended yet, with ``member`` in it."""
        served = self.served
        return (
            served is not None
            and served[1] == phase
            and member in served[2:]
            and (self.act_by, self.act_phase) == (self.node_id, phase)
            and self._switched_off != (self.node_id, phase)
        )

    def relay_off(self, ugv: int, phase: int) -> bool:
        """As B of ``ugv``'s ``phase``: send ``NB_OFF`` to the nodes it switched on, once
        per phase however many signals of its end arrive. True if it was sent."""
        if not self._relay_due(ugv, phase):
            return False
        self._relayed = (ugv, phase)
        for _ in range(self._repairs.repeats):
            self.send("NB_OFF", Phase=phase)
        return True

    def _relay_due(self, ugv: int, phase: int) -> bool:
        """As B of ``ugv``'s ``phase``: it switched others on, and has not relayed yet."""
        served = self.served
        return (
            served is not None
            and served[:2] == (ugv, phase)
            and served[2:] != (NONE_ID, NONE_ID)
            and self._relayed != (ugv, phase)
        )

    def _on_nb_off(self, sender: int, signals: dict[str, int]) -> str | None:
        """B relays the UGV's UGV_OFF: off, if B switched this node on for the phase. As
        B, from a member (hardened): the phase ended, B missed it; off, and relay."""
        if self._leads(sender, signals["Phase"]):
            self.phase_over()
            self.relay_off(self.served[0], signals["Phase"])
            return None
        ended = (sender, signals["Phase"])
        if (self.act_by, self.act_phase) != ended or self._switched_off == ended:
            return IGNORED  # not switched on by the sender for the phase, or heard it ended
        self.phase_over()  # (its lease may have run out: the end is noted all the same)
        return None

    def _on_ugv_only(self, sender: int, signals: dict[str, int]) -> str | None:
        """Frames meant for the UGV (replies of other nodes): not for a node."""
        return IGNORED

    def phase_over(self) -> None:
        """The phase this node actuates for has ended: off, and it stays off for that
        phase: B's renewal of it, sent before B heard the end, is ignored; one later than
        two hops after the end means that B missed it (``renewed_after_end``)."""
        self._switched_off = (self.act_by, self.act_phase)
        self._switched_off_at = self.hal.millis()
        self._repairs.stopped_leading()
        self.actuate(None)

    # -- HAL helpers ----------------------------------------------------------------------
    def actuate(self, frequency: int | None) -> None:
        self.actuating = frequency
        if frequency is None:
            self.hal.actuator_off()
        else:
            self.hal.actuator_on(frequency)

    def send(self, name: str, **signals: int) -> None:
        """Encode (plain or secured, by the link) and send one frame; count it."""
        self.hal.send(self.codec.encode(name, self.node_id, **signals))
        self.frames_sent += 1
        self.sent_by_type[self.codec.wire_name(name)] += 1

    def _unreadable(self, sender: int, signals: dict[str, int]) -> str | None:
        """A secured frame without the key (paper mode): nothing to check it with."""
        return IGNORED

    _handlers = {
        "LEVEL": _on_level,
        "UGV_REQUEST": _on_ugv_request,
        "UGV_NB_ON": _on_nb_on,
        "NB_QUERY": _on_nb_query,
        "NB_REPLY": _on_nb_reply,
        "NB_ACTUATE": _on_nb_actuate,
        "UGV_OFF": _on_off,
        "NB_OFF": _on_nb_off,
        "LEVEL_REPLY": _on_ugv_only,
        "NB_IDS": _on_ugv_only,
        "REFLOOD": _on_reflood,
        **dict.fromkeys((form.name for form in secured_forms().values()), _unreadable),
    }
