"""What a run looked like at any moment, rebuilt frame by frame from what its buses
carried: the state a view draws (``wsan trace animate`` from a trace, ``wsan watch``
from live buses).

Everything comes from frames, read with the DBC: a node's level from its ``LEVEL``
frames, the triplet from B's ``NB_IDS`` (and its end from ``UGV_OFF``), the UGV's place
from its start and each ``MOVE_CMD``, the listener readings from ``ADC_SAMPLE``, node
faults from ``SIM_EVENT``. Only where the nodes stand, and the UGV's start and step,
come from the scenario or mission file: no CAN frame carries a coordinate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wsan_nav.bus.channels import INTERNAL
from wsan_nav.dbc import NONE_ID, UGV_ID, UNASSIGNED_LEVEL
from wsan_nav.dbc.protocol import choices, frequency_set, plain_of
from wsan_nav.tools.trace.busload import frame_bits
from wsan_nav.tools.trace.records import Record
from wsan_nav.tools.trace.verify.model import EVENTS
from wsan_nav.ugv.adc import frames_per_set, sample_rows
from wsan_nav.ugv.move import displacement

#: the bus load strip's bitrate for a channel the run did not time: CAN's common one
NOMINAL_BITRATE = 500_000
#: SIM_EVENT codes that power a node down, and the one that powers it up again
_EVENT = choices("SIM_EVENT", "Event")
_DOWN = frozenset({_EVENT["CRASH"], _EVENT["REMOVE"]})
_UP = _EVENT["REBOOT"]
_FREQUENCY_NAMES = {code: name for name, code in choices("NB_ACTUATE", "Frequency").items()}
_BEACON_NAMES = {code: name.lower() for name, code in choices("UGV_NB_ON", "Beacon").items()}


@dataclass(frozen=True)
class Field:
    """Where the devices stand, and what a view needs to know of the UGV: the part of a
    run no frame carries."""

    positions: np.ndarray  # (n, 2): the field's nodes, then attackers' own nodes
    field_nodes: int
    rc: float
    width: float
    height: float
    targets: frozenset[int]
    # node id -> attack kind; an attacker beside its victim is under the victim's id
    attackers: dict[int, str]
    start: tuple[float, float] | None  # the UGV's start; None: a run of Algorithm 1 only
    step: float  # the drive's step: a MOVE_CMD's Distance is in 1/1024 of it
    listeners: int
    bitrates: dict[str, int]  # trace channel -> the bitrate its load is counted at
    # every frame an attacker sent, (send time ms, frame id, data) -> its attacker's key
    # in ``attackers`` (a scenario's, on the scheduler's clock, where the trace stamps a
    # frame when it was sent; none otherwise: then an attacker shows from the start)
    attack_frames: dict[tuple[int, int, bytes], int] = field(default_factory=dict)
    max_level: int | None = None  # the colour scale's top (the run's, if known)
    code_max: int = 4095  # the listener ADC's top code (its bits')

    @property
    def devices(self) -> int:
        return len(self.positions)

    def bitrate(self, channel: str) -> int:
        return self.bitrates.get(channel, NOMINAL_BITRATE)


@dataclass(frozen=True)
class Triplet:
    """A phase's actuating nodes as B announced them (``NB_IDS``): role -> (node,
    frequency name); A or C missing when B named none."""

    phase: int
    beacon: str
    members: dict[str, tuple[int, str]]


@dataclass
class MissionState:
    """The run as of the last frame applied (``apply``, in trace order)."""

    field: Field
    window_s: float = 0.1  # the bus load strip's window
    time_s: float = 0.0
    levels: np.ndarray | None = None  # advertised level per device, -1: none yet
    down: set[int] = field(default_factory=set)  # powered off by a fault
    attackers_heard: set[int] = field(default_factory=set)  # attacker ids that sent a frame
    faults: list[tuple[float, str, int]] = field(default_factory=list)  # (s, kind, node)
    asked: tuple[int, int, str] | None = None  # (phase, B, beacon) of the UGV's UGV_NB_ON
    triplet: Triplet | None = None
    phases: int = 0  # phases the UGV began
    path: list[tuple[float, float]] = field(default_factory=list)
    readings: list[tuple[int, ...]] | None = None  # the last complete ADC sample set
    # channel -> (its first window, bits in each window from there on)
    load_bits: dict[str, tuple[int, list[int]]] = field(default_factory=dict)
    frames: int = 0
    attack_frames: int = 0  # frames an attacker sent (drawn as its, not as the field's)
    ended: str | None = None  # the reason of the last UGV_OFF
    _parts: dict[tuple[int, int], dict[int, dict[str, int]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.levels is None:
            self.levels = np.full(self.field.devices, -1, dtype=np.int64)
        if not self.path and self.field.start is not None:
            self.path.append(self.field.start)

    @property
    def ugv(self) -> tuple[float, float] | None:
        """Where the UGV stands now."""
        return self.path[-1] if self.path else None

    def apply(self, record: Record) -> None:
        """Take one frame into the state (frames in the order the trace holds them)."""
        self.time_s = max(self.time_s, record.timestamp)
        self.frames += 1
        self._count_load(record)
        frame = record.frame
        attacker = self.field.attack_frames.get(
            (round(record.timestamp * 1000), frame.can_id, bytes(frame.data))
        )
        if attacker is not None:  # whatever it claims to be, it is the attacker's
            self.attackers_heard.add(attacker)
            self.attack_frames += 1
            return
        name = plain_of().get(record.name, record.name)
        handler = _HANDLERS.get(name)
        if handler is not None:
            handler(self, record)

    def load(self, channel: str) -> tuple[np.ndarray, np.ndarray]:
        """The channel's bus load so far: each window's start (s) and busy fraction,
        every window from the first frame's to the last's (empty ones 0)."""
        first, bits = self.load_bits.get(channel, (0, []))
        starts = (first + np.arange(len(bits))) * self.window_s
        return starts, np.asarray(bits, dtype=float) / (self.field.bitrate(channel) * self.window_s)

    def _count_load(self, record: Record) -> None:
        frame = record.frame
        index = int(record.timestamp // self.window_s)
        first, bits = self.load_bits.setdefault(record.channel, (index, []))
        if index < first:  # a frame stamped before the first one's window: counted there
            index = first
        bits.extend([0] * (index - first + 1 - len(bits)))
        bits[index - first] += frame_bits(frame.can_id, frame.extended, frame.data, frame.remote)

    def _device(self, node: int) -> bool:
        return 0 <= node < self.field.devices

    def _on_level(self, record: Record) -> None:
        if not self._device(record.sender):
            return
        level = record.signals["Level"]
        self.levels[record.sender] = -1 if level == UNASSIGNED_LEVEL else level
        self._heard(record.sender)

    def _heard(self, node: int) -> None:
        if node in self.field.attackers:
            self.attackers_heard.add(node)

    def _on_nb_on(self, record: Record) -> None:
        if record.sender != UGV_ID:
            return
        phase = record.signals["Phase"]
        if self.asked is None or self.asked[0] != phase:
            self.phases += 1  # a new phase (a repeated request is the same one)
        if self.triplet is not None and self.triplet.phase != phase:
            self.triplet = None  # the last phase's triplet is off
        beacon = _BEACON_NAMES.get(record.signals["Beacon"], str(record.signals["Beacon"]))
        self.asked = (phase, record.signals["Dest"], beacon)
        self.ended = None

    def _on_ids(self, record: Record) -> None:
        if self.asked is None or record.sender != self.asked[1]:
            return  # not the B the UGV asked
        phase, b, beacon = self.asked
        f_a, f_b, f_c = (_FREQUENCY_NAMES[f] for f in frequency_set(UGV_ID))
        members = {"B": (b, "" if beacon == "hop" else f_b)}
        for role, node, frequency in (
            ("A", record.signals["NodeA"], f_a),
            ("C", record.signals["NodeC"], f_c),
        ):
            if node != NONE_ID and self._device(node):
                members[role] = (node, frequency)
        self.triplet = Triplet(phase, beacon, members)
        self._heard(b)

    def _on_off(self, record: Record) -> None:
        if record.sender == UGV_ID:
            self.triplet = None
            self.ended = _OFF_REASONS.get(record.signals["Reason"], str(record.signals["Reason"]))

    def _on_move(self, record: Record) -> None:
        if self.ugv is None:
            return
        dx, dy = displacement(
            record.signals["Heading"], record.signals["Distance"], self.field.step
        )
        x, y = self.ugv
        self.path.append((x + dx, y + dy))

    def _on_sample(self, record: Record) -> None:
        if record.channel != INTERNAL:
            return
        key = (record.signals["Seq"], record.signals["Set"])
        parts = self._parts.setdefault(key, {})
        parts[record.signals["Part"]] = record.signals
        if len(parts) == frames_per_set(self.field.listeners):
            self.readings = sample_rows(parts, self.field.listeners)
            self._parts = {}

    def _on_event(self, record: Record) -> None:
        node, event = record.signals["Node"], record.signals["Event"]
        kind = EVENTS.get(event, str(event))
        self.faults.append((record.timestamp, kind, node))
        if event in _DOWN:
            self.down.add(node)
        elif event == _UP:
            self.down.discard(node)
            if self._device(node):
                self.levels[node] = -1  # a rebooted node has no level until it floods again


_OFF_REASONS = {code: name.lower() for name, code in choices("UGV_OFF", "Reason").items()}
_HANDLERS = {
    "LEVEL": MissionState._on_level,
    "UGV_NB_ON": MissionState._on_nb_on,
    "NB_IDS": MissionState._on_ids,
    "UGV_OFF": MissionState._on_off,
    "MOVE_CMD": MissionState._on_move,
    "ADC_SAMPLE": MissionState._on_sample,
    "SIM_EVENT": MissionState._on_event,
}
