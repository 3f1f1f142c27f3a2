"""Ways to run firmware images on python-can buses: the ``Runtime`` interface.

A runtime owns the clock and drives each device's superloop: ``hal`` makes the HAL of
a device's bus, ``add`` registers the device, ``run`` runs until a goal holds (or
quiescence), ``power_off``/``power_on`` crash and restart a device, ``watch`` adds an
observer that also has timed work (a fault injector). Features use these calls, never
the runtime's type. The program-per-segment runtime of a rehearsal is
``tools/hil/programs.py``'s superloop over ``bus/segment.py``.

``CooperativeScheduler``: one thread, an emulated millisecond clock, delivery delays
and the order of the ready devices drawn from a seeded RNG, so the asynchrony of a
radio network happens and happens the same way every time, on ``radio`` and
``virtual`` alike (byte-identical traces in every mode).

``ThreadedRuntime``: one thread per device on the wall clock, like the paper's
Java testbed.
"""

from __future__ import annotations

import gc
import heapq
import random
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from types import MappingProxyType
from typing import NamedTuple, Protocol

import can

from wsan_nav.bus.delays import DEFAULT_DELAYS, check_delays
from wsan_nav.bus.faults import ChannelFaults, LinkFaults
from wsan_nav.bus.frames import to_frame, to_message
from wsan_nav.bus.medium import drain
from wsan_nav.bus.wire import Wire
from wsan_nav.firmware.hal import Frame


class Device(Protocol):
    """A firmware image: what both runtimes drive."""

    def setup(self) -> None: ...

    def loop(self) -> None: ...

    def wake_at(self) -> int | None:
        """Clock value of the next timed work, or None (tickless idle)."""


class BusHal:
    """The firmware HAL over one python-can bus.

    ``on_send`` and ``on_actuator`` let the runtime and the plant observe the device
    without the firmware knowing.
    """

    def __init__(self, bus: can.BusABC, clock: Callable[[], int]) -> None:
        self.bus = bus
        self._clock = clock
        self.actuator: int | None = None
        self.frames_sent = 0
        self.frames_delivered = 0
        self.non_data_frames = 0
        self.on_send: Callable[[], None] | None = None
        self.on_actuator: Callable[[int | None], None] | None = None

    def millis(self) -> int:
        return self._clock()

    def send(self, frame: Frame) -> None:
        self.transmit(to_message(frame, self._clock() / 1000.0))

    def transmit(self, message: can.Message) -> None:
        """Put ``message`` on the medium now."""
        self.bus.send(message)
        self.frames_sent += 1
        if self.on_send is not None:
            self.on_send()

    def actuator_on(self, frequency: int) -> None:
        self._set_actuator(frequency)

    def actuator_off(self) -> None:
        self._set_actuator(None)

    def _set_actuator(self, frequency: int | None) -> None:
        if frequency != self.actuator:
            self.actuator = frequency
            if self.on_actuator is not None:
                self.on_actuator(frequency)

    def _received(self) -> list[Frame]:
        """Everything the bus holds for us now, as firmware frames."""
        frames = []
        for message in drain(self.bus):
            if message.is_error_frame or message.is_remote_frame:
                self.non_data_frames += 1
                continue
            frames.append(to_frame(message))
        return frames


class _NonData(NamedTuple):
    """An error or remote frame a bus handed over: counted, never given to firmware."""

    can_id: int
    extended: bool


class ScheduledHal(BusHal):
    """HAL of the cooperative scheduler: frames become visible after a random delay."""

    def __init__(
        self,
        bus: can.BusABC,
        clock: Callable[[], int],
        rng: random.Random,
        delay_ms: tuple[int, int],
        group: str = "network",
        frames: dict[int, Frame] | None = None,
        link: LinkFaults | None = None,
        wire: Wire | None = None,
    ) -> None:
        super().__init__(bus, clock)
        self.group = group
        self.link = link
        self.wire = wire
        self.powered = True
        self.frames_missed = 0  # arrived while the device was off
        self._frames = {} if frames is None else frames
        self._rng = rng
        self._delay_ms = delay_ms
        self._pending: list[tuple[int, int, Frame]] = []
        self._arrivals = 0
        # frames the bus handed over as they were sent (``listen``), not yet collected
        self._rx: list[Frame | _NonData] | None = None
        self._signal: Callable[[], None] | None = None
        self._generation: int | None = None  # the bus's filters when last collected
        self._backlog = False  # frames the bus may have queued before ``listen``

    def listen(self, signal: Callable[[], None]) -> bool:
        """Take each frame as the bus delivers it, and ``signal()`` (an RX interrupt
        that reads the frame out of the mailbox), if the bus can hand frames over
        (``radio``); the delay line still takes them in at ``collect``, as if read
        from the bus then. False if it cannot: then it is read at ``collect``."""
        hand_over = getattr(self.bus, "hand_over", None)
        if hand_over is None or not hand_over(self._arrived):
            return False
        self._rx, self._signal = [], signal
        self._generation = self.bus.routing_generation()
        self._backlog = True
        return True

    def _arrived(self, message: can.Message) -> None:
        """A frame the bus hands over: its firmware form, kept until ``collect``."""
        if message.is_error_frame or message.is_remote_frame:
            self._rx.append(_NonData(message.arbitration_id, message.is_extended_id))
        else:
            self._rx.append(self._firmware_frame(message))
        self._signal()

    def _firmware_frame(self, message: can.Message) -> Frame:
        """``message`` as the firmware's frame. Every receiver of a send gets the same
        message (hand-over) or a copy of it: it is converted once, and the firmware
        frame, an immutable value, shared."""
        frame = self._frames.get(message.arbitration_id)
        if frame is None or frame.data != message.data or frame.extended != message.is_extended_id:
            frame = to_frame(message)
            self._frames[message.arbitration_id] = frame
        return frame

    def _delay(self, frame: Frame, now: int) -> None:
        """Into the delay line: visible after this receiver's delay (and, on a faulty
        channel, as its link delivers it: late, twice, or never)."""
        self._arrivals += 1
        low, high = self._delay_ms
        due = now + low + int(self._rng.random() * (high - low + 1))
        if self.link is None:
            heapq.heappush(self._pending, (due, self._arrivals, frame))
        else:
            for when in self.link.deliveries(due, frame.can_id):
                heapq.heappush(self._pending, (when, self._arrivals, frame))

    def collect(self) -> bool:
        """Move frames off the bus into the delay line; True if any arrived."""
        if self._rx is None:
            return self._take_in(drain(self.bus))
        backlog = self._backlog and self._take_in(drain(self.bus))
        self._backlog = False
        if not self._rx:
            return backlog
        handed, self._rx = self._rx, []
        # frames routed by filters changed since are checked as ``recv`` would
        generation = self.bus.routing_generation()
        check = None
        if generation is None or generation != self._generation:
            check, self._generation = self.bus.accepts, generation
        now, before = self._clock(), self._arrivals
        for frame in handed:
            if check is not None and not check(frame.can_id, frame.extended):
                continue
            if not self.powered:
                self.frames_missed += 1
            elif type(frame) is _NonData:
                self.non_data_frames += 1
            else:
                self._delay(frame, now)
        return self._arrivals != before or backlog

    def _take_in(self, messages: Iterable[can.Message]) -> bool:
        """Read ``messages`` (off the bus) into the delay line; True if any arrived."""
        now, before = self._clock(), self._arrivals
        for message in messages:
            if not self.powered:
                self.frames_missed += 1
            elif message.is_error_frame or message.is_remote_frame:
                self.non_data_frames += 1
            else:
                self._delay(self._firmware_frame(message), now)
        return self._arrivals != before

    def send(self, frame: Frame) -> None:
        """On a bit-timed channel the frame waits for the bus (``bus/wire.py``)."""
        if self.wire is None:
            super().send(frame)
        else:
            self.wire.submit(self, self.transmit, to_message(frame), self._clock())

    def next_due(self) -> int | None:
        """When the next delayed frame becomes visible, if any."""
        return self._pending[0][0] if self._pending else None

    def power(self, on: bool) -> None:
        """Switch the device's radio on or off; switching off loses what was queued,
        received or waiting for the bus."""
        self.powered = on
        if not on:
            self.frames_missed += len(self._pending)
            self._pending.clear()
            if self.wire is not None:
                self.wire.cancel(self)

    def recv(self) -> Frame | None:
        pending = self._pending
        if pending and pending[0][0] <= self._clock():
            self.frames_delivered += 1
            return heapq.heappop(pending)[2]
        return None


class ThreadedHal(BusHal):
    """HAL of the threaded runtime: frames are visible as soon as the bus has them,
    or, with ``link`` (the receiver's channel faults), when its delay line says."""

    def __init__(
        self, bus: can.BusABC, clock: Callable[[], int], link: LinkFaults | None = None
    ) -> None:
        super().__init__(bus, clock)
        self.link = link
        self._inbox: deque[Frame] = deque()
        self._pending: list[tuple[int, int, Frame]] = []  # (due, arrival, frame) under faults
        self._arrivals = 0

    def recv(self) -> Frame | None:
        if not self._inbox:  # (the superloop's hot path: the bus only when needed)
            for message in drain(self.bus):
                self._take(message)
            self._release()
        if self._inbox:
            self.frames_delivered += 1
            return self._inbox.popleft()
        return None

    def wait(self, timeout_s: float) -> None:
        """Block until a frame arrives or the timeout passes (the CPU's sleep)."""
        self._release()
        if self._inbox:
            return
        message = self.bus.recv(timeout=timeout_s)
        if message is not None:
            self._take(message)

    def idle(self) -> bool:
        """True when nothing is buffered for the firmware now."""
        self._release()
        return not self._inbox

    def next_due(self) -> int | None:
        """When the next frame held back by the channel faults is due, if any."""
        return self._pending[0][0] if self._pending else None

    def discard(self) -> None:
        """A device that is off: what reached its bus is lost."""
        for message in drain(self.bus):
            self._consumed(message)
        self._inbox.clear()
        self._pending.clear()

    def _consumed(self, message: can.Message) -> bool:
        """A frame this HAL takes for itself before the firmware could see it."""
        return False

    def _take(self, message: can.Message) -> None:
        if self._consumed(message):
            return
        if message.is_error_frame or message.is_remote_frame:
            self.non_data_frames += 1
            return
        frame = to_frame(message)
        if self.link is None:
            self._inbox.append(frame)
            return
        for due in self.link.deliveries(self.millis(), frame.can_id):
            self._arrivals += 1
            heapq.heappush(self._pending, (due, self._arrivals, frame))

    def _release(self) -> None:
        pending, now = self._pending, self.millis()
        while pending and pending[0][0] <= now:
            self._inbox.append(heapq.heappop(pending)[2])


_pause_lock = threading.Lock()
_pauses = 0  # runs in this process now holding the collector off
_collecting_before = False  # whether it was on when the first of them began


@contextmanager
def collector_paused():
    """Python's cycle collector off for as long as any run in this process lasts, and
    then as it was before the first. Counted, because runs may overlap in one process (a
    Dask worker's threads): the first run to end must not switch it on under the others.
    A threaded run needs it off too: under Python 3.11 a collection triggered inside
    ``sys._current_frames`` (Dask's profiler, every 10 ms) holds the interpreter's
    thread-list lock while a GC callback (Dask's) waits for the GIL, and a device thread
    starting then waits for that lock holding the GIL: the process hangs for good."""
    global _pauses, _collecting_before
    with _pause_lock:
        if _pauses == 0:
            _collecting_before = gc.isenabled()
            gc.disable()
        _pauses += 1
    try:
        yield
    finally:
        with _pause_lock:
            _pauses -= 1
            if _pauses == 0 and _collecting_before:
                gc.enable()


class Runtime:
    """The interface of every runtime (python-can's ``BusABC`` is the model: one
    class per way of running, the same calls)."""

    observers: list[Callable[[], None]]
    wires: Mapping[str, Wire] = MappingProxyType({})  # bit-timed channels, by group

    def clock(self) -> int:
        """The runtime's clock in ms (emulated or wall)."""
        raise NotImplementedError

    def hal(self, bus: can.BusABC, name: object, group: str = "network") -> BusHal:
        """The HAL of a device on ``bus``; ``name`` identifies the receiver (seeds)."""
        raise NotImplementedError

    def add(self, device: Device, *hals: BusHal) -> int:
        """Register a device and its HAL(s); its index."""
        raise NotImplementedError

    def replace(self, index: int, device: Device) -> None:
        """Flash another firmware image into a registered device (before it starts)."""
        raise NotImplementedError

    def run(self, until: Callable[[], bool] | None, time_limit_ms: int) -> RunOutcome:
        """Run until ``until()`` holds (None: until nothing is left to do)."""
        raise NotImplementedError

    def power_off(self, index: int) -> None:
        """A device stops: no loop, no reception (a crash)."""
        raise NotImplementedError

    def power_on(self, index: int, device: Device | None = None) -> None:
        """A device (re)starts, with a fresh firmware image if given (a reboot)."""
        raise NotImplementedError

    def watch(self, observer: Device) -> None:
        """Call ``observer`` as the run goes on, and at its own ``wake_at`` times."""
        raise NotImplementedError

    def flush(self) -> None:
        """Take every frame sent so far off the buses now (before range changes)."""

    def stop(self) -> None:
        """End the run's activity (threads; a bit-timed bus's waiting frames)."""


@dataclass
class RunOutcome:
    """How a run ended: ``finished`` (the goal was met), the clock, and why."""

    finished: bool
    clock_ms: int
    reason: str


@dataclass
class _Entry:
    device: Device
    hals: tuple[ScheduledHal, ...]
    planned: int | None = None
    started: bool = False
    alive: bool = True

    def delivered(self) -> int:
        if len(self.hals) == 1:
            return self.hals[0].frames_delivered
        return sum(hal.frames_delivered for hal in self.hals)

    def next_due(self) -> int | None:
        if len(self.hals) == 1:
            return self.hals[0].next_due()
        times = [t for hal in self.hals if (t := hal.next_due()) is not None]
        return min(times) if times else None


class CooperativeScheduler(Runtime):
    """Single-threaded, seeded, discrete-event runtime on an emulated ms clock.

    Devices sleep until their next frame is due or their next timer fires. A bus is
    read after it raised RX (``radio``) or, without that signal, after a device on its
    channel group sent; only frames taken in for a powered device wake it, so the
    events, and the trace, do not depend on which of the two happened.
    """

    def __init__(
        self,
        seed: int,
        delay_ms: tuple[int, int] = DEFAULT_DELAYS,
        faults: ChannelFaults | None = None,
        wires: Callable[[str], Wire | None] | None = None,
    ) -> None:
        self.seed = seed
        self._make_wire = wires
        self.wires: dict[str, Wire] = {}  # by channel group, when bit-timed
        self.delay_ms = check_delays(delay_ms)
        self.faults = faults if faults is not None and faults.active else None
        self.now = 0
        self._rng = random.Random(f"{seed}:loop-order")
        self._entries: list[_Entry] = []
        # the devices' plans: a bucket of entry indices per ms (an index may be in
        # several, only the one equal to its ``planned`` counts) and a heap of the
        # buckets' times, so that planning costs O(1) however many devices there are
        self._timeline: dict[int, list[int]] = {}
        self._times: list[int] = []
        self._dirty: set[str] = set()
        self._polled: list[tuple[int, ScheduledHal]] = []  # buses without an RX signal
        self._signalled: dict[int, None] = {}  # entries whose buses raised RX
        self._frames: dict[int, Frame] = {}  # by id: the last frame converted this step
        self.observers: list[Callable[[], None]] = []

    def clock(self) -> int:
        """The emulated clock in ms."""
        return self.now

    def hal(self, bus: can.BusABC, name: object, group: str = "network") -> ScheduledHal:
        """A HAL for ``bus`` on channel ``group``; ``name`` seeds its delivery delays."""
        rng = random.Random(f"{self.seed}:delay:{name}")
        link = None
        if self.faults is not None and group == "network":
            link = LinkFaults(self.faults, self.seed, name)
        wire = self._wire(group)
        return ScheduledHal(bus, self.clock, rng, self.delay_ms, group, self._frames, link, wire)

    def _wire(self, group: str) -> Wire | None:
        """The wire of channel ``group``, made on first use, if the channel is bit-timed."""
        if group not in self.wires and self._make_wire is not None:
            wire = self._make_wire(group)
            if wire is not None:
                self.wires[group] = wire
        return self.wires.get(group)

    def add(self, device: Device, *hals: ScheduledHal) -> int:
        """Register a device and the HAL(s) it was built with.

        A bus that hands frames over as they are sent (the ``radio`` interface:
        ``RadioBus.hand_over``) gives each to its HAL and signals the arrival, like an
        RX interrupt; a bus with only an ``rx_callback`` signals and is read; other
        buses are polled after a send on their group.
        """
        index = len(self._entries)
        for hal in hals:
            hal.on_send = lambda group=hal.group: self._dirty.add(group)
            signal = partial(self._signalled.__setitem__, index, None)
            if hal.listen(signal):
                continue
            if hasattr(hal.bus, "rx_callback"):
                hal.bus.rx_callback = signal
            else:
                self._polled.append((index, hal))
        self._entries.append(_Entry(device, hals))
        return index

    def replace(self, index: int, device: Device) -> None:
        """Flash another firmware image into a registered device (before it starts)."""
        self._entries[index].device = device

    def power_off(self, index: int) -> None:
        """A device stops: no loop, no reception (a crash or a removal).

        Its plan is dropped at once: left on the timeline, it would make the device
        "ready" later (moving the clock there and drawing on the loop-order shuffle) or
        not, depending on whether a frame for it came in first.
        """
        entry = self._entries[index]
        entry.alive = False
        entry.planned = None
        for hal in entry.hals:
            hal.power(False)

    def power_on(self, index: int, device: Device | None = None) -> None:
        """A device (re)starts, with a fresh firmware image if given (a reboot)."""
        entry = self._entries[index]
        if device is not None:
            entry.device = device
        entry.alive = True
        for hal in entry.hals:
            hal.power(True)
        entry.device.setup()
        self._plan(index)

    def run(self, until: Callable[[], bool] | None, time_limit_ms: int) -> RunOutcome:
        """Set up new devices, then step until ``until()`` holds or nothing can happen.

        With ``until=None`` the run's goal is quiescence: no frame in flight, no timer.

        Python's cycle collector is off while it runs (``collector_paused``): a run makes
        no reference cycles (reference counting frees what it drops;
        ``tests/test_scheduler_scale.py`` checks every mode), yet the collector, triggered
        by the frames in flight, would walk them and, in its full collections, every bus,
        HAL and firmware of the field: a cost per delivery that grows with the field
        (2 s of 14.5 s at 10,000 nodes).
        """
        with collector_paused():
            return self._run(until, time_limit_ms)

    def _run(self, until: Callable[[], bool] | None, time_limit_ms: int) -> RunOutcome:
        fresh = [index for index, entry in enumerate(self._entries) if not entry.started]
        self._rng.shuffle(fresh)
        for index in fresh:
            self._entries[index].started = True
            self._entries[index].device.setup()
        self._collect()
        for index in range(len(self._entries)):
            self._plan(index)
        while until is None or not until():
            ready = self._pop_ready(time_limit_ms)
            if ready is None:
                if until is None:
                    return RunOutcome(True, self.now, "quiescent")
                return RunOutcome(False, self.now, "stalled: no frame in flight, no timer set")
            if not ready:
                return RunOutcome(False, self.now, f"time limit of {time_limit_ms} ms reached")
            self._rng.shuffle(ready)
            idle = []
            entries = self._entries
            for index in ready:
                entry = entries[index]
                if entry.alive:
                    taken = entry.delivered()
                    entry.device.loop()
                    if entry.delivered() == taken:
                        idle.append(index)
            self._collect()
            for index in ready:
                self._plan(index)
            for index in idle:  # it left its frames unread: wake it for them only later
                self._defer(index)
            for observer in self.observers:
                observer()
        return RunOutcome(True, self.now, "done")

    def flush(self) -> None:
        """Take every frame sent so far off the buses now, e.g. before range changes,
        so that a frame is heard with the filters in force when it was sent, on any
        interface."""
        self._collect()

    def watch(self, observer: Device) -> None:
        """A device (so that its timers move the clock) and an observer of every step."""
        self.add(observer)
        self.observers.append(observer)

    def stop(self) -> None:
        """Let the frames still waiting for a bit-timed bus go out (the devices sent
        them; only the bus held them), the clock following, with no device running."""
        while events := [t for w in self.wires.values() if (t := w.next_event_ms()) is not None]:
            self.now = max(self.now, min(events))
            for wire in self.wires.values():
                wire.advance(self.now)
            self._collect()
        for observer in self.observers:
            observer()

    def _plan(self, index: int) -> None:
        entry = self._entries[index]
        if not entry.alive:
            entry.planned = None
            return
        due, timer = entry.next_due(), entry.device.wake_at()
        if due is None:
            when = timer
        elif timer is None or due < timer:
            when = due
        else:
            when = timer
        if when is not None and when < self.now:
            when = self.now
        if when is not None and when != entry.planned:
            self._at(when, index)
        entry.planned = when

    def _at(self, when: int, index: int) -> None:
        """Put entry ``index`` in the bucket of ``when``."""
        bucket = self._timeline.get(when)
        if bucket is None:
            self._timeline[when] = [index]
            heapq.heappush(self._times, when)
        else:
            bucket.append(index)

    def _defer(self, index: int) -> None:
        entry = self._entries[index]
        due, timer = entry.next_due(), entry.device.wake_at()
        if (
            entry.planned == self.now
            and due is not None
            and due <= self.now
            and (timer is None or timer > self.now)
        ):
            entry.planned = self.now + 1
            self._at(entry.planned, index)

    def _pop_ready(self, time_limit_ms: int) -> list[int] | None:
        """Advance the clock to the next event; the devices due then (None: no events),
        in the order of their indices. A bit-timed wire's events (a frame's end,
        arbitration) are handled on the way."""
        while True:
            planned, ready = self._next_planned()
            events = [t for wire in self.wires.values() if (t := wire.next_event_ms()) is not None]
            wire_when = min(events, default=None)
            if planned is not None:
                events.append(planned)
            if not events:
                return None
            when = min(events)
            if when > time_limit_ms:
                return []
            self.now = max(self.now, when)
            if wire_when is None or wire_when > self.now:
                break
            for wire in self.wires.values():
                wire.advance(self.now)
            self._collect()
        # the wires' events are later: the devices' plans are the next event, now
        del self._timeline[heapq.heappop(self._times)]
        entries = self._entries
        for index in ready:
            entries[index].planned = None
        return ready

    def _next_planned(self) -> tuple[int | None, list[int]]:
        """The earliest time some device is planned at, and those devices (each once,
        by index); buckets left with no device planned there are dropped."""
        timeline, times, entries = self._timeline, self._times, self._entries
        while times:
            when = times[0]
            ready = sorted({i for i in timeline[when] if entries[i].planned == when})
            if ready:
                timeline[when] = ready
                return when, ready
            del timeline[heapq.heappop(times)]
        return None, []

    def _collect(self) -> None:
        """Read the buses that may hold frames; re-plan the devices that got any.

        A bus that raises RX is read after it did, any other bus after a send on its
        group; either way only a data frame taken in for a powered device re-plans it,
        so both ways of learning of arrivals give the same events.
        """
        if not self._dirty:
            return
        dirty, self._dirty = self._dirty, set()
        self._frames.clear()
        signalled = list(self._signalled)
        self._signalled.clear()
        arrived = set()
        for index in signalled:
            for hal in self._entries[index].hals:
                if hal.collect():
                    arrived.add(index)
        for index, hal in self._polled:
            if hal.group in dirty and hal.collect():
                arrived.add(index)
        for index in sorted(arrived):
            self._plan_arrival(index)

    def _plan_arrival(self, index: int) -> None:
        """Re-plan a device frames arrived for. Its firmware has not run since it was
        last planned, so its timers stand: only its earliest frame can bring the plan
        forward (``wake_at``, the hot path's most called function, is not asked again).
        A device that is running now (no plan) is planned in full after its step."""
        entry = self._entries[index]
        due = entry.next_due()
        if not entry.alive or due is None:
            return
        if entry.planned is None or due < entry.planned:
            when = max(due, self.now)
            if when != entry.planned:
                self._at(when, index)
            entry.planned = when


class _Thread:
    """A device of the threaded runtime: its image, HALs and power, under one lock."""

    def __init__(self, device: Device, hals: tuple[ThreadedHal, ...]) -> None:
        self.device, self.hals = device, hals
        self.lock = threading.Lock()
        self.alive = True
        self.restart = False  # set up the (new) image before its next loop

    def idle(self) -> bool:
        return all(hal.idle() for hal in self.hals)

    def next_due(self) -> int | None:
        """When the next frame held back for this device is due, if any."""
        return min((due for hal in self.hals if (due := hal.next_due()) is not None), default=None)


class ThreadsRefused(OSError):
    """The system would not start another device thread (its limit on processes, or on
    memory for the threads' stacks): a refusal of the system, an ``OSError``, so that a
    command reports it in one line."""


class ThreadedRuntime(Runtime):
    """One thread per device on the wall clock.

    A device thread sleeps on its bus until a frame arrives or its next timer is due,
    and at most ``poll_s`` (to see a power change or the end of the run): frames and
    timers never wait for the poll. Each wake-up of an idle thread costs CPU that the
    busy ones lack: 400 threads polling every 20 ms used 2.6 s of CPU for a 3 s flood,
    every 100 ms 1 s.
    """

    def __init__(
        self, poll_s: float = 0.1, seed: int = 1, faults: ChannelFaults | None = None
    ) -> None:
        self.seed = seed
        self.faults = faults if faults is not None and faults.active else None
        self._start = time.monotonic()
        self._poll_s = poll_s
        self._entries: list[_Thread] = []
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._errors: list[BaseException] = []
        self.observers: list[Callable[[], None]] = []

    def clock(self) -> int:
        """Wall-clock ms since the runtime was made."""
        return int((time.monotonic() - self._start) * 1000)

    def hal(self, bus: can.BusABC, name: object, group: str = "network") -> ThreadedHal:
        """A HAL for ``bus``: the asynchrony is real; on the network, the receiver
        ``name``'s channel faults (the same draws as under the scheduler)."""
        link = None
        if self.faults is not None and group == "network":
            link = LinkFaults(self.faults, self.seed, name)
        return ThreadedHal(bus, self.clock, link)

    def add(self, device: Device, *hals: ThreadedHal) -> int:
        """Register a device and its HAL(s); its thread starts with the next ``run``."""
        self._entries.append(_Thread(device, hals))
        return len(self._entries) - 1

    def replace(self, index: int, device: Device) -> None:
        """Flash another firmware image into a registered device (before it starts)."""
        self._entries[index].device = device

    def power_off(self, index: int) -> None:
        """The device's thread stops looping and its bus is drained unread."""
        entry = self._entries[index]
        with entry.lock:
            entry.alive = False

    def power_on(self, index: int, device: Device | None = None) -> None:
        """The device loops again (a fresh image if given, set up in its own thread)."""
        entry = self._entries[index]
        with entry.lock:
            if device is not None:
                entry.device = device
            entry.alive = entry.restart = True

    def watch(self, observer: Device) -> None:
        """Observers are called every 10 ms of the run: often enough for timed work."""
        self.observers.append(observer)

    def run(self, until: Callable[[], bool] | None, time_limit_ms: int) -> RunOutcome:
        """Start threads for new devices; return when ``until()`` holds or at the limit.

        Threads keep running between runs (a later run adds devices to a live
        network); ``stop()`` ends them all. The cycle collector is off meanwhile
        (``collector_paused``).
        """
        with collector_paused():
            return self._run(until, time_limit_ms)

    def _run(self, until: Callable[[], bool] | None, time_limit_ms: int) -> RunOutcome:
        for index in range(len(self._threads), len(self._entries)):
            self._start_thread(index)
        deadline = self.clock() + time_limit_ms
        quiet_since = None
        while self.clock() < deadline:
            for observer in self.observers:
                observer()
            if self._errors:
                self.stop()
                [error, *_] = self._errors
                if isinstance(error, MemoryError | OSError):  # the system's, not a bug
                    raise error  # (a command says it in one line)
                raise RuntimeError("a device thread failed") from error
            if until is not None and until():
                return RunOutcome(True, self.clock(), "done")
            if until is None:
                quiet = all(
                    entry.device.wake_at() is None and entry.idle() and entry.next_due() is None
                    for entry in self._entries
                )
                quiet_since = (quiet_since or self.clock()) if quiet else None
                if quiet_since is not None and self.clock() - quiet_since >= 100:
                    return RunOutcome(True, self.clock(), "quiescent")
            time.sleep(0.01)
        return RunOutcome(False, self.clock(), f"time limit of {time_limit_ms} ms reached")

    def _start_thread(self, index: int) -> None:
        """Start device ``index``'s thread; if the system will not, stop those started
        and raise ``ThreadsRefused`` (a thread is kept only once started: ``stop`` joins
        them all)."""
        thread = threading.Thread(
            target=self._superloop,
            args=(self._entries[index],),
            daemon=True,
            name=f"device-{index}",
        )
        try:
            thread.start()
        except RuntimeError as error:  # "can't start new thread"
            self.stop()
            raise ThreadsRefused(
                f"--runtime threads: the system would not start device thread {index + 1} of "
                f"{len(self._entries)} ({error}): its limit on processes (ulimit -u) or memory "
                "(ulimit -v) is below a thread per device; --runtime sched needs one thread"
            ) from None
        self._threads.append(thread)

    def stop(self) -> None:
        """Stop and join every device thread."""
        self._stop.set()
        for thread in self._threads:
            thread.join()
        for observer in self.observers:
            observer()

    def _superloop(self, entry: _Thread) -> None:
        # a device on several buses sleeps on the first and polls the others
        poll_s = self._poll_s if len(entry.hals) == 1 else min(self._poll_s, 0.002)
        try:
            entry.device.setup()
            while not self._stop.is_set():
                with entry.lock:
                    if entry.restart:
                        entry.restart = False
                        entry.device.setup()
                    if entry.alive:
                        entry.device.loop()
                    else:
                        for hal in entry.hals:
                            hal.discard()
                    wake = entry.device.wake_at() if entry.alive else None
                due = entry.next_due()
                if due is not None and (wake is None or due < wake):
                    wake = due  # a frame the channel faults hold back: sleep until then
                if entry.idle():
                    timeout = poll_s
                    if wake is not None:
                        timeout = min(timeout, max(0.0, (wake - self.clock()) / 1000.0))
                    entry.hals[0].wait(timeout)
        except BaseException as error:  # reported by run()
            self._errors.append(error)
