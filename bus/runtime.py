"""Two ways to run firmware images on python-can buses.

``CooperativeScheduler``: one thread, an emulated millisecond clock, delivery delays
and the order of the node loops drawn from a seeded RNG, so the asynchrony of a
radio network happens and happens the same way every time.

``ThreadedRuntime``: one thread per device on the wall clock, like the paper's
Java testbed.
"""

from __future__ import annotations

import heapq
import random
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import can

from bus.medium import drain
from firmware.hal import Frame


class Device(Protocol):
    """A firmware image: what both runtimes drive."""

    def setup(self) -> None: ...

    def loop(self) -> None: ...

    def wake_at(self) -> int | None:
        """Clock value of the next timed work, or None (tickless idle)."""


class BusHal:
    """The firmware HAL over one python-can bus."""

    def __init__(self, bus: can.BusABC, clock: Callable[[], int]) -> None:
        self.bus = bus
        self._clock = clock
        self.actuator: int | None = None
        self.frames_sent = 0
        self.frames_delivered = 0
        self.non_data_frames = 0

    def millis(self) -> int:
        return self._clock()

    def send(self, frame: Frame) -> None:
        message = can.Message(
            timestamp=self._clock() / 1000.0,
            arbitration_id=frame.can_id,
            is_extended_id=frame.extended,
            data=frame.data,
            check=False,
        )
        self.bus.send(message)
        self.frames_sent += 1

    def actuator_on(self, frequency: int) -> None:
        self.actuator = frequency

    def actuator_off(self) -> None:
        self.actuator = None

    def _received(self) -> list[Frame]:
        """Everything the bus holds for us now, as firmware frames."""
        frames = []
        for message in drain(self.bus):
            if message.is_error_frame or message.is_remote_frame:
                self.non_data_frames += 1
                continue
            frames.append(
                Frame(message.arbitration_id, bytes(message.data), message.is_extended_id)
            )
        return frames


class ScheduledHal(BusHal):
    """HAL of the cooperative scheduler: frames become visible after a random delay."""

    def __init__(
        self,
        bus: can.BusABC,
        clock: Callable[[], int],
        rng: random.Random,
        delay_ms: tuple[int, int],
    ) -> None:
        super().__init__(bus, clock)
        self._rng = rng
        self._delay_ms = delay_ms
        self._pending: list[tuple[int, int, Frame]] = []
        self._arrivals = 0

    def collect(self) -> None:
        """Move frames off the bus into the delay line (the scheduler calls this)."""
        now = self._clock()
        low, high = self._delay_ms
        for frame in self._received():
            self._arrivals += 1
            due = now + self._rng.randint(low, high)
            heapq.heappush(self._pending, (due, self._arrivals, frame))

    def next_due(self) -> int | None:
        """When the next delayed frame becomes visible, if any."""
        return self._pending[0][0] if self._pending else None

    def recv(self) -> Frame | None:
        if self._pending and self._pending[0][0] <= self._clock():
            self.frames_delivered += 1
            return heapq.heappop(self._pending)[2]
        return None


class ThreadedHal(BusHal):
    """HAL of the threaded runtime: frames are visible as soon as the bus has them."""

    def __init__(self, bus: can.BusABC, clock: Callable[[], int]) -> None:
        super().__init__(bus, clock)
        self._inbox: deque[Frame] = deque()

    def recv(self) -> Frame | None:
        if not self._inbox:
            self._inbox.extend(self._received())
        if self._inbox:
            self.frames_delivered += 1
            return self._inbox.popleft()
        return None

    def wait(self, timeout_s: float) -> None:
        """Block until a frame arrives or the timeout passes (the CPU's sleep)."""
        if self._inbox:
            return
        message = self.bus.recv(timeout=timeout_s)
        if message is None:
            return
        if message.is_error_frame or message.is_remote_frame:
            self.non_data_frames += 1
        else:
            self._inbox.append(
                Frame(message.arbitration_id, bytes(message.data), message.is_extended_id)
            )

    def idle(self) -> bool:
        """True when nothing is buffered for the firmware."""
        return not self._inbox


@dataclass
class RunOutcome:
    """How a run ended: ``finished`` (done() became true) and the clock at the end."""

    finished: bool
    clock_ms: int
    reason: str


class CooperativeScheduler:
    """Single-threaded, seeded, discrete-event runtime on an emulated ms clock."""

    def __init__(self, seed: int, delay_ms: tuple[int, int] = (1, 10)) -> None:
        if not 1 <= delay_ms[0] <= delay_ms[1]:
            raise ValueError("delivery delays must satisfy 1 <= min <= max")
        self.seed = seed
        self.delay_ms = delay_ms
        self.now = 0
        self._rng = random.Random(f"{seed}:loop-order")
        self._entries: list[tuple[Device, ScheduledHal]] = []

    def clock(self) -> int:
        """The emulated clock in ms."""
        return self.now

    def hal(self, bus: can.BusABC, name: object) -> ScheduledHal:
        """A HAL for ``bus``; ``name`` seeds its delivery delays."""
        return ScheduledHal(
            bus, self.clock, random.Random(f"{self.seed}:delay:{name}"), self.delay_ms
        )

    def add(self, device: Device, hal: ScheduledHal) -> None:
        """Register a device and the HAL it was built with."""
        self._entries.append((device, hal))

    def run(self, done: Callable[[], bool], time_limit_ms: int) -> RunOutcome:
        """Set up every device, then step until ``done()`` or nothing can happen."""
        order = list(self._entries)
        self._rng.shuffle(order)
        for device, _ in order:
            device.setup()
        self._collect()
        while not done():
            wake = self._next_event()
            if wake is None:
                return RunOutcome(False, self.now, "stalled: no frame in flight, no timer set")
            if wake > time_limit_ms:
                return RunOutcome(False, self.now, f"time limit of {time_limit_ms} ms reached")
            self.now = max(self.now, wake)
            ready = [
                (device, hal)
                for device, hal in self._entries
                if (due := hal.next_due()) is not None
                and due <= self.now
                or (timer := device.wake_at()) is not None
                and timer <= self.now
            ]
            self._rng.shuffle(ready)
            for device, _ in ready:
                device.loop()
            self._collect()
        return RunOutcome(True, self.now, "done")

    def _collect(self) -> None:
        for _, hal in self._entries:
            hal.collect()

    def _next_event(self) -> int | None:
        times = [t for _, hal in self._entries if (t := hal.next_due()) is not None]
        times += [t for device, _ in self._entries if (t := device.wake_at()) is not None]
        return min(times) if times else None

    def in_flight(self) -> bool:
        """True while any frame is still waiting to be delivered."""
        return any(hal.next_due() is not None for _, hal in self._entries)


class ThreadedRuntime:
    """One thread per device on the wall clock."""

    def __init__(self, poll_s: float = 0.02) -> None:
        self._start = time.monotonic()
        self._poll_s = poll_s
        self._entries: list[tuple[Device, ThreadedHal]] = []
        self._stop = threading.Event()
        self._errors: list[BaseException] = []

    def clock(self) -> int:
        """Wall-clock ms since the runtime was made."""
        return int((time.monotonic() - self._start) * 1000)

    def hal(self, bus: can.BusABC, name: object) -> ThreadedHal:
        """A HAL for ``bus`` (``name`` is unused: the asynchrony is real)."""
        return ThreadedHal(bus, self.clock)

    def add(self, device: Device, hal: ThreadedHal) -> None:
        """Register a device and the HAL it was built with."""
        self._entries.append((device, hal))

    def run(self, done: Callable[[], bool], time_limit_ms: int) -> RunOutcome:
        """Start one thread per device; stop them all when ``done()`` or at the limit."""
        threads = [
            threading.Thread(target=self._superloop, args=entry, daemon=True, name=f"device-{i}")
            for i, entry in enumerate(self._entries)
        ]
        for thread in threads:
            thread.start()
        finished = False
        try:
            while self.clock() < time_limit_ms and not self._errors:
                if done():
                    finished = True
                    break
                time.sleep(0.01)
        finally:
            self._stop.set()
            for thread in threads:
                thread.join()
        if self._errors:
            raise RuntimeError("a device thread failed") from self._errors[0]
        reason = "done" if finished else f"time limit of {time_limit_ms} ms reached"
        return RunOutcome(finished, self.clock(), reason)

    def in_flight(self) -> bool:
        """True while any device has frames buffered but not yet handled."""
        return any(not hal.idle() for _, hal in self._entries)

    def _superloop(self, device: Device, hal: ThreadedHal) -> None:
        try:
            device.setup()
            while not self._stop.is_set():
                device.loop()
                if hal.idle():
                    wake = device.wake_at()
                    timeout = self._poll_s
                    if wake is not None:
                        timeout = min(timeout, max(0.0, (wake - self.clock()) / 1000.0))
                    hal.wait(timeout)
        except BaseException as error:  # reported by run()
            self._errors.append(error)
