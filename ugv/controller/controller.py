"""UGV controller firmware: the UGV side of Algorithm 2 and Eqs. 3-4.

A superloop over two HALs: the network channel (requests, B, the triplet) and the
UGV's internal channel (``ADC_SAMPLE`` in, ``MOVE_CMD`` out). It sees only frames
and its ADC's calibration; it never sees a coordinate.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from enum import Enum

from wsan_nav.dbc import ADC_ID, CONTROLLER_ID, NONE_ID, UGV_ID, UNASSIGNED_LEVEL, stream_id
from wsan_nav.dbc.protocol import choices, plain_of
from wsan_nav.firmware.frames import Codec, FrameError
from wsan_nav.firmware.hal import Frame, Hal
from wsan_nav.firmware.prng import XorShift32, mix_seed
from wsan_nav.firmware.secoc import link
from wsan_nav.ugv.adc import AdcSpec, frames_per_set, sample_rows
from wsan_nav.ugv.controller.recovery import ids_wait_ms, recovery_for
from wsan_nav.ugv.controller.stepping import Move, stepping_for

_FREQUENCY = choices("NB_ACTUATE", "Frequency")
F1, F2, F3 = _FREQUENCY["F1"], _FREQUENCY["F2"], _FREQUENCY["F3"]
_SECURED = frozenset(plain_of())  # secured forms: unreadable without the key
_ANSWERS = frozenset({"LEVEL_REPLY", "NB_IDS"})  # addressed to the UGV that asked
#: who actuates for a phase (``UGV_NB_ON.Beacon``): the paper's triplet, B alone, or the
#: next hop B names (the prior work's node-to-node guidance)
BEACONS = {name.lower(): code for name, code in choices("UGV_NB_ON", "Beacon").items()}


class State(Enum):
    """Where the controller is in Algorithm 2."""

    REQUEST = "request"  # line 3: asking for levels
    BACKOFF = "backoff"  # hardened: waiting before a new phase after a recovery
    LEASE = "lease"  # before UGV_NB_ON: a B that never relayed the last UGV_OFF may
    # have crashed, its members are on until their lease runs out
    WAIT_IDS = "wait_ids"  # lines 5-6: B is choosing A and C
    MOVING = "moving"  # lines 7-11
    CLOSING = "closing"  # the mission is over: its last UGV_OFF again until B relays it
    DONE = "done"


class Outcome(str, Enum):
    """How a navigation ended."""

    REACHED = "reached"  # B is a target
    UNREACHABLE = "unreachable"  # every node in range has no level
    NO_REPLY = "no_reply"  # nobody answered the request (none in range, or all lost)
    JAMMED = "jammed"  # B found no lower-level neighbour
    B_SILENT = "b_silent"  # B never reported A and C
    NO_SIGNAL = "no_signal"  # every listener reads the same: the ADC sees no gradient
    STUCK = "stuck"  # phase after phase without reaching a lower level
    PHASE_LIMIT = "phase_limit"


@dataclass(frozen=True)
class ControllerConfig:
    """Tunables of the UGV controller (time in ms of the HAL clock)."""

    listeners: int = 8
    adc: AdcSpec = field(default_factory=AdcSpec)
    beacon: str = "triplet"  # a key of BEACONS
    stepping: str = "fixed"  # the paper's step, or "adaptive" (ugv/controller/stepping.py)
    rho: float = 5.0  # the listener circle's radius (the UGV's own geometry)
    step: float = 5.0  # the drive's step: MOVE_CMD distances are in its 1/1024ths
    tolerance: float = 0.05  # adaptive: a minimum when Newton's step is shorter than this
    max_step: float = 8.0  # adaptive: the longest move, in steps
    refinements: int = 8  # adaptive: moves shorter than rho before it stops anyway
    reply_window_ms: int = 30
    ids_timeout_ms: int = 80
    actuation_settle_ms: int = 25
    retries: int = 3
    stale_ms: int = 160  # a member's lease and a hop: after a UGV_OFF, how long a member
    # of a B that never relayed it may still be on
    max_phases: int = 500
    max_steps_per_phase: int = 2000
    stall_steps: int = 3
    max_stuck_phases: int = 4
    frames_per_loop: int = 80
    seed: int = 1
    # hardened mode (off: the paper's exact behaviour)
    hardened: bool = False
    recoveries: int = 8  # new phases after a lost triplet, a jam or no signal
    backoff_ms: int = 60  # first wait before such a phase; doubles up to 8x
    vanish_sets: int = 3  # an active channel reading zero everywhere this often: lost
    repeats: int = 2  # send UGV_OFF this many times
    resettle_ms: int = 2000  # wait this long when levels stop decreasing (re-convergence)
    reflood_wait_ms: int = 600  # after asking for a re-flood, wait at least this long
    auth_key: bytes | None = None  # authenticated mode: the network's SecOC master key
    ugv_id: int = UGV_ID  # this UGV's sender id (the DBC's UGV, UGV2, ...)
    ugvs: int = 1  # UGVs in the field: with more, a phase that fails may wait its turn
    turns: int = 40  # ... this many times (paper mode; hardened mode recovers instead)
    turn_ms: int = 100  # ... each time for 1 to 4 times this long


OFF_REASONS = {name.lower(): code for name, code in choices("UGV_OFF", "Reason").items()}


@dataclass
class PhaseRecord:
    """One phase: the triplet, steps taken, and why it ended."""

    phase: int
    b: int
    a: int | None
    c: int | None
    b_level: int
    steps: int = 0
    end: str = ""
    step_at_minimum: int | None = None
    minimum_ms: int | None = None  # when the UGV decided it stood at the minimum


class UgvController:
    """Call ``setup()`` once, then ``loop()`` until ``finished``."""

    def __init__(self, net: Hal, internal: Hal, codec: Codec, config: ControllerConfig) -> None:
        self.net, self.internal, self.codec, self.config = net, internal, codec, config
        self.ugv_id = config.ugv_id
        self.radio = link(codec, config.auth_key, self.ugv_id, net.millis)  # the network's codec
        self.state = State.REQUEST
        self.outcome: Outcome | None = None
        self.phases: list[PhaseRecord] = []
        self.steps = 0
        self.final_b: int | None = None
        self.frames_sent: Counter[str] = Counter()
        self.frames_received = 0  # = frames_handled + frames_ignored + sum(dropped)
        self.frames_handled = 0
        self.frames_ignored = 0
        self.dropped: Counter[str] = Counter()
        self.zero_readings = 0
        self.saturated_readings = 0
        self._ties = XorShift32(mix_seed(config.seed, stream_id(self.ugv_id)))
        self._phase = 0
        self._deadline = 0
        self._tries = 0
        self._replies: dict[int, tuple[int, bool]] = {}
        self._b: int | None = None
        self._b_level = UNASSIGNED_LEVEL
        self._stuck = 0
        self._recovery = recovery_for(self, config)  # when a phase fails: give up or recover
        self._epoch = 0  # REFLOOD requests sent
        self._active: tuple[int, ...] = ()
        self._triplet: tuple[int, int, int] = (NONE_ID, NONE_ID, NONE_ID)
        self._parts: dict[int, dict[int, dict[str, int]]] = {}  # ADC_SAMPLE: Set -> Part -> signals
        self._stepping = stepping_for(config)  # the paper's fixed step, or adaptive
        self._unrelayed: dict[str, int] | None = None  # the last UGV_OFF, until B relays it
        self._off_ms = 0  # ... when it was sent
        self._closings = 0  # copies of it sent again once the mission was over

    @property
    def finished(self) -> bool:
        """True once the navigation has ended, for better or worse."""
        return self.state is State.DONE

    # -- superloop -------------------------------------------------------------------
    def setup(self) -> None:
        self._start_phase()

    def loop(self) -> None:
        if self.state is State.DONE:  # finished: frames still arrive, and are counted
            for hal in (self.net, self.internal):
                while hal.recv() is not None:
                    self.frames_received += 1
                    self.frames_ignored += 1
            return
        for _ in range(self.config.frames_per_loop):
            frame = self.net.recv()
            if frame is None:
                break
            self._on_network_frame(frame)
        for _ in range(self.config.frames_per_loop):
            frame = self.internal.recv()
            if frame is None:
                break
            self._on_internal_frame(frame)
        self._on_timers()

    def wake_at(self) -> int | None:
        if self.state in (State.REQUEST, State.LEASE, State.WAIT_IDS, State.BACKOFF, State.CLOSING):
            return self._deadline
        return None

    # -- frames ------------------------------------------------------------------------
    def _decode(self, frame: Frame, codec: Codec):
        try:
            return codec.decode(frame)
        except FrameError as error:
            self.dropped[error.reason.value] += 1
            return None

    def _on_network_frame(self, frame: Frame) -> None:
        self.frames_received += 1
        decoded = self._decode(frame, self.radio)
        if decoded is None:
            return
        signals = decoded.signals
        phase = self._phase % 256
        if decoded.name in _SECURED:  # not in authenticated mode: nothing to check it with
            self.frames_ignored += 1
            return
        if decoded.name in _ANSWERS and signals["Dest"] != self.ugv_id:
            self.frames_ignored += 1  # another UGV's answer
            return
        if (
            decoded.name == "LEVEL_REPLY"
            and self.state is State.REQUEST
            and signals["Phase"] == phase
        ):
            self._replies[decoded.sender] = (signals["Level"], bool(signals["IsTarget"]))
        elif (
            decoded.name == "NB_IDS"
            and self.state is State.WAIT_IDS
            and signals["Phase"] == phase
            and decoded.sender == self._b
        ):
            self._on_triplet(signals["NodeA"], signals["NodeC"])
        elif decoded.name == "NB_OFF" and self._relays(decoded.sender, signals["Phase"]):
            self._unrelayed = None
            if self.state is State.CLOSING:
                self.state = State.DONE
        else:  # level broadcasts, B's queries, late replies: heard, not for the UGV now
            self.frames_ignored += 1
            return
        self.frames_handled += 1

    def _on_internal_frame(self, frame: Frame) -> None:
        self.frames_received += 1
        decoded = self._decode(frame, self.codec)
        if decoded is None:
            return
        if decoded.name != "ADC_SAMPLE" or decoded.sender != ADC_ID:
            self.dropped["not_for_controller"] += 1
            return
        signals = decoded.signals
        if (
            self.state is not State.MOVING  # not moving
            or self.net.millis() < self._deadline  # the actuators may not all be on yet
            or signals["Seq"] != self.steps % 256  # taken before the last move
            or signals["Part"] >= frames_per_set(self.config.listeners)  # not of our array
        ):
            self.frames_ignored += 1
            return
        self.frames_handled += 1
        parts = self._parts.setdefault(signals["Set"], {})  # never two sets' parts mixed
        parts[signals["Part"]] = signals
        if len(parts) == frames_per_set(self.config.listeners):
            self._parts = {}
            self._step(sample_rows(parts, self.config.listeners))

    # -- Algorithm 2, UGV side -----------------------------------------------------------
    def _start_phase(self) -> None:
        self.state = State.REQUEST
        self._replies = {}
        self._tries += 1
        self._deadline = self.net.millis() + self.config.reply_window_ms
        self._send_net("UGV_REQUEST", Phase=self._phase % 256)

    def _on_timers(self) -> None:
        if self.state is State.BACKOFF and self.net.millis() >= self._deadline:
            self._start_phase()
        elif self.state is State.REQUEST and self.net.millis() >= self._deadline:
            self._choose_b()
        elif self.state is State.WAIT_IDS and self.net.millis() >= self._deadline:
            if self._tries >= self.config.retries:
                if self._recovery.recover("b_silent"):
                    return
                self.switch_off_b()  # it may have switched a triplet on: off, as a jam's
                self._finish(Outcome.B_SILENT)
            else:
                self._send_nb_on()
        elif self.state is State.LEASE and self.net.millis() >= self._deadline:
            self._send_nb_on()
        elif self.state is State.CLOSING and self.net.millis() >= self._deadline:
            self._close_again()

    def _choose_b(self) -> None:
        """Line 4: B is the neighbour with the lowest level (ties: seeded PRNG)."""
        known = {node: lt for node, lt in self._replies.items() if lt[0] != UNASSIGNED_LEVEL}
        if not known:
            if self._replies:
                if not self._recovery.resettle("unreachable"):  # maybe re-converging
                    self._finish(Outcome.UNREACHABLE)
            elif self._tries >= self.config.retries:
                if not self._recovery.no_reply():
                    self._finish(Outcome.NO_REPLY)
            else:
                self._start_phase()
            return
        lowest = min(level for level, _ in known.values())
        self._b = self._ties.pick(sorted(n for n, (level, _) in known.items() if level == lowest))
        if known[self._b][1]:
            self.final_b = self._b
            self._finish(Outcome.REACHED)
            return
        # Lemma 1: each phase should bring a lower B; count the phases that did not
        # (after a recovery the UGV stands where it was: no progress is owed)
        after_recovery = bool(self.phases) and self.phases[-1].end.startswith("recovery")
        if not after_recovery:
            self._stuck = self._stuck + 1 if lowest >= self._b_level else 0
        self._b_level = lowest
        if self._stuck >= self.config.max_stuck_phases:
            self._stuck = 0
            if not self._recovery.resettle("stuck"):
                self._finish(Outcome.STUCK)
            return
        self._tries = 0
        self._send_nb_on_once_stale_members_are_off()

    def _send_nb_on_once_stale_members_are_off(self) -> None:
        """A B that did not relay the last ``UGV_OFF`` may have crashed: its members stay
        on until their lease runs out, and the new triplet uses their frequencies (a
        deviation: the paper's UGV asks at once)."""
        lease_over = self._off_ms + self.config.stale_ms
        if self._unrelayed is not None and self.net.millis() < lease_over:
            self.state, self._deadline = State.LEASE, lease_over
        else:
            self._send_nb_on()

    def _send_nb_on(self) -> None:
        self.state = State.WAIT_IDS
        self._tries += 1
        self._deadline = self.net.millis() + ids_wait_ms(self.config)
        self._send_net(
            "UGV_NB_ON",
            Dest=self._b,
            Phase=self._phase % 256,
            Beacon=BEACONS[self.config.beacon],
        )

    def _on_triplet(self, node_a: int, node_c: int) -> None:
        a = None if node_a == NONE_ID else node_a
        c = None if node_c == NONE_ID else node_c
        self.phases.append(PhaseRecord(self._phase, self._b, a, c, self._b_level))
        self._triplet = (node_a, self._b, node_c)
        beacon = self.config.beacon
        if c is None and beacon != "single":
            if self._recovery.recover("jammed"):
                return
            self._send_off()
            self._finish(Outcome.JAMMED)
            return
        members = {"triplet": ((F1, a), (F2, self._b), (F3, c)), "single": ((F2, self._b),)}
        roles = members.get(beacon, ((F3, c),))  # hop: C alone, the next hop
        self._active = tuple(k for k, node in roles if node is not None)
        self.state = State.MOVING
        self._deadline = self.net.millis() + self.config.actuation_settle_ms
        self._parts = {}
        self._stepping.start()
        self._recovery.on_triplet()

    # -- what the recovery strategy does to the mission -------------------------------
    def close_phase(self, end: str) -> None:
        """End the current phase early: its record says why, its triplet goes off."""
        self.phases[-1].end = end
        self._send_off("recovery")

    def switch_off_b(self) -> None:
        """B never answered: switch off whatever it switched on for the phase."""
        self._triplet = (NONE_ID, self._b, NONE_ID)
        self._send_off("recovery", members_unknown=True)

    def next_phase_after(self, wait_ms: int) -> None:
        """A new phase, after waiting ``wait_ms``."""
        self._phase += 1
        self._tries = 0
        self.back_off(wait_ms)

    def back_off(self, wait_ms: int) -> None:
        """Request again after ``wait_ms``."""
        self.state = State.BACKOFF
        self._deadline = self.net.millis() + wait_ms

    def request_reflood(self) -> None:
        """Ask the field to re-advertise its levels and drop dead neighbours."""
        self._send_net("REFLOOD", Epoch=self._epoch % 256)
        self._epoch += 1

    def _step(self, samples: list[tuple[int, ...]]) -> None:
        """Lines 8-11: Eq. 3 at every listener, the stepping's move (the paper's: Eq. 4), or a
        minimum."""
        listeners = range(self.config.listeners + 1)
        dark = any(all(samples[j][k] == 0 for j in listeners) for k in self._active)
        if self._recovery.triplet_lost(dark):
            return
        potentials = [self._potential(samples[j]) for j in listeners]
        if min(potentials) == max(potentials):
            if self._recovery.recover("no_signal"):
                return
            self._send_off()
            self._finish(Outcome.NO_SIGNAL)
            return
        # a zero code reads as half the ADC's floor: the potential there is a plateau that
        # no fit describes (a saturated one is off by at most the full scale's d^m)
        readable = all(samples[j][k] > 0 for j in listeners for k in self._active)
        decision = self._stepping.decide(potentials, readable)
        record = self.phases[-1]
        if not isinstance(decision, Move):
            self._local_minimum(decision)
        elif record.steps >= self.config.max_steps_per_phase:
            self._local_minimum("step_limit")
        else:
            self.steps += 1
            record.steps += 1
            self._send_internal(
                "MOVE_CMD",
                Seq=self.steps % 256,
                Heading=decision.heading,
                Distance=decision.distance,
            )

    def _potential(self, codes: tuple[int, ...]) -> float:
        """Eq. 3: U_j = sum over active frequencies of 1 / U_jk."""
        total = 0.0
        for k in self._active:
            code = codes[k]
            if code == 0:
                self.zero_readings += 1
            elif self.config.adc.saturated(code):
                self.saturated_readings += 1
            total += 1.0 / self.config.adc.from_code(code)
        return total

    def _local_minimum(self, reason: str) -> None:
        """Line 12: the triplet off; next phase (line 13 decides at the next request)."""
        record = self.phases[-1]
        record.end, record.step_at_minimum = reason, self.steps
        record.minimum_ms = self.net.millis()
        self._send_off(reason)
        if len(self.phases) >= self.config.max_phases:
            self._finish(Outcome.PHASE_LIMIT)
            return
        self._phase += 1
        self._tries = 0
        self._start_phase()

    def _send_off(self, reason: str = "recovery", members_unknown: bool = False) -> None:
        """``UGV_OFF`` for the triplet; B relays it (``NB_OFF``) if it switched members on,
        which the UGV hears as B's acknowledgement (``_relays``)."""
        a, b, c = self._triplet
        reason_code, phase = OFF_REASONS[reason], self._phase % 256
        signals = {"Phase": phase, "NodeA": a, "NodeB": b, "NodeC": c, "Reason": reason_code}
        for _ in range(self._recovery.repeats):
            self._send_net("UGV_OFF", **signals)
        b_relays = members_unknown or (a, c) != (NONE_ID, NONE_ID)
        self._unrelayed = signals if b_relays else None
        self._off_ms = self.net.millis()

    def _relays(self, sender: int, phase: int) -> bool:
        """``NB_OFF`` from the B of the last ``UGV_OFF``, for its phase."""
        off = self._unrelayed
        return off is not None and (sender, phase) == (off["NodeB"], off["Phase"])

    def _finish(self, outcome: Outcome) -> None:
        """The mission is over. If B has not relayed the last ``UGV_OFF`` (it, or the
        request that would have switched B off, may have been lost, and no later phase
        will end what it left on), send it again until B does, up to ``retries`` times
        (a deviation: the paper sends it once)."""
        self.outcome = outcome
        self.state = State.DONE if self._unrelayed is None else State.CLOSING
        self._deadline = self.net.millis() + self.config.reply_window_ms

    def _close_again(self) -> None:
        if self._closings >= self.config.retries:
            self.state = State.DONE
            return
        self._closings += 1
        self._deadline = self.net.millis() + self.config.reply_window_ms
        self._send_net("UGV_OFF", **self._unrelayed)

    def _send_net(self, name: str, **signals: int) -> None:
        self.net.send(self.radio.encode(name, self.ugv_id, **signals))
        self.frames_sent[self.radio.wire_name(name)] += 1

    def _send_internal(self, name: str, **signals: int) -> None:
        self.internal.send(self.codec.encode(name, CONTROLLER_ID, **signals))
        self.frames_sent[name] += 1
