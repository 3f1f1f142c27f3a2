"""The world the UGVs live in, and each UGV's own hardware on its internal channel.

``Actuators`` is the field's: which node actuates at which frequency, whichever UGV's
triplet it is part of. ``Plant`` is one UGV's view of the geometry: node positions,
its true pose, and the three frequencies its listeners are tuned to. ``AdcFrontEnd``
and ``Drive`` are the UGV's hardware, emulated here: they talk to the controller only
through ``ADC_SAMPLE`` and ``MOVE_CMD`` frames.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Collection, Iterable, Sequence

import numpy as np

from wsan_nav.dbc import ADC_ID, CONTROLLER_ID, UGV_ID
from wsan_nav.dbc.protocol import frequency_set
from wsan_nav.firmware.frames import Codec, FrameError
from wsan_nav.firmware.hal import Hal
from wsan_nav.ugv.adc import AdcSpec, sample_frames
from wsan_nav.ugv.move import displacement
from wsan_nav.ugv.plant.deployment import Deployment
from wsan_nav.ugv.plant.physics import ActuatorPhysics, ListenerArray


class Actuators:
    """The actuators switched on in the field, shared by every UGV's plant.

    ``log`` keeps every switch with the time it happened (``clock``: the mission's ms),
    so that a phase's field can be rebuilt as it really was when the UGV stopped in it
    (``on_at``): whether A, B and C were all on, and nobody else at their frequencies.
    """

    def __init__(self, clock: Callable[[], int] | None = None) -> None:
        self.on: dict[int, int] = {}  # node -> frequency
        self.frequency_conflicts = 0  # switch-ons at a frequency another node used
        self.log: list[tuple[int, int, int | None]] = []  # (ms, node, frequency or None)
        self._clock = clock or (lambda: 0)

    def changed(self, node: int, frequency: int | None) -> None:
        """A node's actuator switched (called from its HAL)."""
        self.log.append((self._clock(), node, frequency))
        if frequency is None:
            self.on.pop(node, None)
            return
        self.on[node] = frequency
        if sum(1 for f in self.on.values() if f == frequency) > 1:
            self.frequency_conflicts += 1


def on_at(log: Iterable[Sequence], ms: int) -> dict[int, int]:
    """The actuators on (node -> frequency) at time ``ms`` by a switch log of
    (ms, node, frequency or None) entries in time order."""
    on: dict[int, int] = {}
    for when, node, frequency in log:
        if when > ms:
            break
        if frequency is None:
            on.pop(node, None)
        else:
            on[node] = frequency
    return on


class Plant:
    """Geometry and physics for one UGV: the field, the actuators, its pose and radio
    range, and its listeners tuned to its frequencies (``frequency_set(ugv)``)."""

    def __init__(
        self,
        deployment: Deployment,
        physics: ActuatorPhysics,
        listeners: ListenerArray,
        start: tuple[float, float],
        step: float,
        set_radio_range: Callable[[Collection[int]], None] | None = None,
        actuators: Actuators | None = None,
        ugv: int = UGV_ID,
    ) -> None:
        if not step > 0:
            raise ValueError(f"the step must be positive, got {step}")
        self.deployment = deployment
        self.physics = physics
        self.listeners = listeners
        self.step = step
        self.position = np.array(start, dtype=float)
        self.path: list[tuple[float, float]] = [(float(start[0]), float(start[1]))]
        self.field = actuators or Actuators()
        self.frequencies = frequency_set(ugv)
        self._set_radio_range = set_radio_range
        self._offsets = listeners.offsets()
        self.update_radio_range()

    @property
    def moves(self) -> int:
        """Steps the drive has executed."""
        return len(self.path) - 1

    @property
    def actuators(self) -> dict[int, int]:
        """The actuators on in the field: node -> frequency."""
        return self.field.on

    @property
    def frequency_conflicts(self) -> int:
        return self.field.frequency_conflicts

    def actuator_changed(self, node: int, frequency: int | None) -> None:
        """A node's actuator switched (called from its HAL)."""
        self.field.changed(node, frequency)

    def nodes_in_range(self, point: np.ndarray | None = None) -> list[int]:
        """Nodes within r_c of ``point`` (default: the UGV)."""
        point = self.position if point is None else point
        distance = np.linalg.norm(self.deployment.positions - point, axis=1)
        return np.flatnonzero(distance <= self.deployment.rc).tolist()

    def update_radio_range(self) -> None:
        """Tell the radio medium which nodes the UGV can hear now."""
        if self._set_radio_range is not None:
            self._set_radio_range(self.nodes_in_range())

    def sample(self) -> tuple[int, np.ndarray]:
        """The steps executed so far and U_jk after them at each listener j (rows, centre
        first) for each of this UGV's frequencies k (columns: its A, B and C), read
        together: the drive's thread (threaded runtime) sets the position, then appends
        it to the path in one step, so both come from the path, and a set never carries
        the count of one pose with the field of the next."""
        path = self.path
        moves = len(path) - 1
        points = np.array(path[moves]) + self._offsets
        values = np.zeros((len(points), len(self.frequencies)))
        positions = self.deployment.positions
        on = self.actuators.copy()  # node threads switch actuators while the plant reads
        for k, frequency in enumerate(self.frequencies):
            sources = [node for node, f in on.items() if f == frequency]
            values[:, k] = self.physics.field(positions[sources], points)
        return moves, values

    def move(self, heading: int, distance: int) -> None:
        """One ``MOVE_CMD``: ``distance`` (1/1024 steps) toward ``heading``; re-range the
        radio."""
        self.position = self.position + displacement(heading, distance, self.step)
        self.path.append((float(self.position[0]), float(self.position[1])))
        self.update_radio_range()


class AdcFrontEnd:
    """Samples every listener every ``period_ms`` and publishes ``ADC_SAMPLE`` frames.

    A sample set carries ``Seq`` = the drive's executed steps mod 256, so the
    controller can tell readings taken after its last move from older ones.
    """

    def __init__(
        self,
        hal: Hal,
        codec: Codec,
        plant: Plant,
        spec: AdcSpec,
        period_ms: int,
        rng: np.random.Generator,
    ) -> None:
        self.hal, self.codec, self.plant, self.spec = hal, codec, plant, spec
        self.period_ms = period_ms
        self.rng = rng
        self.sets_published = 0
        self.frames_ignored = 0
        self._next_sample: int | None = 0

    def setup(self) -> None:
        self._next_sample = self.hal.millis()

    def loop(self) -> None:
        while self.hal.recv() is not None:  # nothing is addressed to the ADC
            self.frames_ignored += 1
        if self._next_sample is not None and self.hal.millis() >= self._next_sample:
            self._publish()
            self._next_sample = self.hal.millis() + self.period_ms

    def wake_at(self) -> int | None:
        return self._next_sample

    def halt(self) -> None:
        """The mission is over: sample no more."""
        self._next_sample = None

    def _publish(self) -> None:
        moves, values = self.plant.sample()
        noise = (
            self.rng.normal(0.0, self.spec.noise_lsb, values.shape) if self.spec.noise_lsb else None
        )
        rows = [
            [
                self.spec.to_code(value, 0.0 if noise is None else noise[listener, k])
                for k, value in enumerate(row)
            ]
            for listener, row in enumerate(values)
        ]
        for signals in sample_frames(moves % 256, rows, self.sets_published):
            self.hal.send(self.codec.encode("ADC_SAMPLE", ADC_ID, **signals))
        self.sets_published += 1


class Drive:
    """The point-mass drive: executes each ``MOVE_CMD`` once, in sequence."""

    def __init__(self, hal: Hal, codec: Codec, plant: Plant) -> None:
        self.hal, self.codec, self.plant = hal, codec, plant
        self.dropped: Counter[str] = Counter()

    def setup(self) -> None:
        pass

    def loop(self) -> None:
        while (frame := self.hal.recv()) is not None:
            try:
                decoded = self.codec.decode(frame)
            except FrameError as error:
                self.dropped[error.reason.value] += 1
                continue
            if decoded.name != "MOVE_CMD" or decoded.sender != CONTROLLER_ID:
                self.dropped["not_for_drive"] += 1
                continue
            signals = decoded.signals
            if signals["Seq"] != (self.plant.moves + 1) % 256:
                self.dropped["out_of_sequence"] += 1
                continue
            if signals["Distance"] < 1:
                self.dropped["out_of_range"] += 1
                continue
            self.plant.move(signals["Heading"], signals["Distance"])

    def wake_at(self) -> int | None:
        return None
