"""``radio``: a python-can interface like ``virtual`` that routes at send time.

python-can's ``VirtualBus.send`` deep-copies every frame into every bus on the
channel and filters at ``recv``: O(buses) per frame. ``RadioBus`` keeps an index of
its channel's acceptance filters (by id kind, mask, and masked id) and hands each
frame only to the buses whose filters accept it. Each of them gets its own
``Message`` with its own data buffer, as from ``virtual``'s deep copy (python-can's
back-to-back contract: received messages are unique instances, and changing one, or
the sent message after ``send``, changes no other); the copies are filled field by
field, a third of the cost of the ``Message`` constructor, which re-checks fields
the sent message already has in converted form.
A bus whose filters the index cannot hold gets every frame and python-can's own
software filtering. Semantics follow ``virtual``: ``set_filters`` at run time also
applies to frames already queued, ``receive_own_messages``, ``preserve_timestamps``,
``rx_queue_size``, shutdown. One difference: a frame the filters in force at its send
rejected is never queued, as with a controller's hardware filters, so filters widened
later do not bring it back (on ``virtual`` they do).

A receiver may instead take its frames as they are sent (``hand_over``: an RX
interrupt that reads the frame out of the controller's mailbox): the bus then queues
nothing for it and makes no copy; ``routing_generation`` and ``accepts`` let it
check later, as ``recv`` would, frames routed by filters changed since.

Registered as the python-can interface ``radio`` (entry point ``can.interface``), so
``can.Bus(interface="radio", channel=...)`` and python-can's CLIs open it.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from can import CanOperationError, Message
from can.bus import BusABC, CanProtocol
from can.interfaces.virtual import VirtualBus

_channels: dict[Any, _Channel] = {}
_channels_lock = threading.RLock()


class _Channel:
    """The buses on one channel and the index of their filters."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.buses: list[RadioBus] = []
        # (extended, mask) -> masked id -> receivers; rebuilt per bus on set_filters
        self.index: dict[tuple[bool, int], dict[int, dict[RadioBus, None]]] = {}
        self.unfiltered: dict[RadioBus, None] = {}  # every frame, no recv-time check
        self.software: dict[RadioBus, None] = {}  # every frame, python-can filters at recv

    def add(self, bus: RadioBus) -> None:
        with self.lock:
            self.buses.append(bus)
            self._index(bus)

    def remove(self, bus: RadioBus) -> None:
        with self.lock:
            self._unindex(bus)
            self.buses.remove(bus)

    def refilter(self, bus: RadioBus) -> None:
        with self.lock:
            self._unindex(bus)
            self._index(bus)

    def receivers(self, can_id: int, extended: bool) -> list[RadioBus]:
        hits = [
            hit
            for (kind, mask), by_id in self.index.items()
            if kind == extended and (hit := by_id.get(can_id & mask))
        ]
        if len(hits) == 1 and not self.unfiltered and not self.software:
            return list(hits[0])
        found: dict[RadioBus, None] = dict(self.unfiltered)
        found.update(self.software)
        for hit in hits:
            found.update(hit)
        return list(found)

    def _index(self, bus: RadioBus) -> None:
        filters = bus.filters
        if not filters:
            self.unfiltered[bus] = None
            return
        entries = _index_entries(filters)
        if entries is None:
            self.software[bus] = None
            return
        for kind, mask, masked in entries:
            self.index.setdefault((kind, mask), {}).setdefault(masked, {})[bus] = None
        bus._indexed = entries

    def _unindex(self, bus: RadioBus) -> None:
        self.unfiltered.pop(bus, None)
        self.software.pop(bus, None)
        for kind, mask, masked in bus._indexed:
            by_id = self.index.get((kind, mask))
            if by_id is not None and masked in by_id:
                by_id[masked].pop(bus, None)
                if not by_id[masked]:
                    del by_id[masked]
                if not by_id:
                    del self.index[(kind, mask)]
        bus._indexed = []


def _index_entries(filters: list[dict]) -> list[tuple[bool, int, int]] | None:
    """(extended, mask, masked id) for each filter, or None if one cannot be indexed."""
    entries = []
    for entry in filters:
        try:
            can_id, mask = int(entry["can_id"]), int(entry["can_mask"])
        except (KeyError, TypeError, ValueError):
            return None
        if set(entry) - {"can_id", "can_mask", "extended"}:
            return None
        kinds = (bool(entry["extended"]),) if "extended" in entry else (False, True)
        entries.extend((kind, mask, can_id & mask) for kind in kinds)
    return entries


_new_message = Message.__new__


def _copy(msg: Message, timestamp: float, channel: Any, is_rx: bool) -> Message:
    """What ``virtual`` queues for one receiver of ``msg``: a deep copy of its fields
    (a remote frame carries no data), with the send's timestamp and the channel."""
    copy = _new_message(Message)
    copy.timestamp = timestamp
    copy.arbitration_id = msg.arbitration_id
    copy.is_extended_id = msg.is_extended_id
    copy.is_remote_frame = msg.is_remote_frame
    copy.is_error_frame = msg.is_error_frame
    copy.channel = channel
    copy.dlc = msg.dlc
    copy.data = bytearray() if msg.is_remote_frame or not msg.data else bytearray(msg.data)
    copy.is_fd = msg.is_fd
    copy.is_rx = is_rx
    copy.bitrate_switch = msg.bitrate_switch
    copy.error_state_indicator = msg.error_state_indicator
    return copy


class RadioBus(VirtualBus):
    """A virtual bus whose channel delivers each frame only to the buses that accept it.

    ``rx_callback``, if set, is called (in the sender's thread) each time a frame is
    queued here: an emulated RX interrupt, so a scheduler need not poll idle buses.
    """

    def __init__(
        self,
        channel: Any = "channel-0",
        receive_own_messages: bool = False,
        rx_queue_size: int = 0,
        preserve_timestamps: bool = False,
        protocol: CanProtocol = CanProtocol.CAN_20,
        **kwargs: Any,
    ) -> None:
        self.channel_id = channel
        self._can_protocol = protocol
        self.channel_info = f"Radio bus channel {channel}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        # an unbounded SimpleQueue is several times cheaper than a Queue
        self.queue: queue.Queue | queue.SimpleQueue = (
            queue.Queue(rx_queue_size) if rx_queue_size > 0 else queue.SimpleQueue()
        )
        self.rx_callback: Callable[[], None] | None = None
        self.rx_handler: Callable[[Message], None] | None = None  # see hand_over
        self._indexed: list[tuple[bool, int, int]] = []
        self._generation = 0
        self._software_filtered = False
        self._radio: _Channel | None = None
        self._open = True
        BusABC.__init__(self, channel=channel, **kwargs)  # applies can_filters
        with _channels_lock:
            self._radio = _channels.setdefault(channel, _Channel())
            self._radio.add(self)
            self._software_filtered = self in self._radio.software

    def _apply_filters(self, filters: Any) -> None:
        self._generation += 1
        if self._radio is not None:
            self._radio.refilter(self)
            self._software_filtered = self in self._radio.software

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        self._check_if_open()
        try:
            message, generation = self.queue.get(block=True, timeout=timeout)
        except queue.Empty:
            return None, False
        # routed by the filters in force when it was sent; if they changed since,
        # python-can checks again at recv, as it does for every frame on ``virtual``
        return message, generation == self._generation and not self._software_filtered

    def pending(self) -> list[Message]:
        """Take every queued frame that passes the bus's filters, without blocking.

        The fast path of ``bus.medium.drain``: what ``_recv_internal(0)`` and python-can's
        filters let through, until the queue is empty, in one call.
        """
        self._check_if_open()
        taken, get, empty = [], self.queue.get_nowait, self.queue.empty
        generation, trusted = self._generation, not self._software_filtered
        matches = self._matches_filters
        while not empty():
            message, stamped = get()
            if (trusted and stamped == generation) or matches(message):
                taken.append(message)
        return taken

    def hand_over(self, handler: Callable[[Message], None] | None) -> bool:
        """From now on, give each frame that the filters in force at its send accept
        to ``handler`` at once, in the sender's thread, instead of queueing a copy of
        it (None: queue again). The message is the sender's own: the handler reads
        what it needs before it returns and changes nothing. Frames queued before
        stay queued. With a bounded rx queue (a full one is an error the sender
        sees) nothing changes: False."""
        if handler is not None and not isinstance(self.queue, queue.SimpleQueue):
            return False
        self.rx_handler = handler
        return True

    def routing_generation(self) -> int | None:
        """A number that changes whenever the filters do, or None if the index cannot
        hold them (every frame then reaches this bus, to be checked by ``accepts``)."""
        return None if self._software_filtered else self._generation

    def accepts(self, can_id: int, extended: bool) -> bool:
        """Whether the filters in force now pass a frame with this id (python-can's
        own check, as at ``recv``)."""
        probe = Message(arbitration_id=can_id, is_extended_id=extended, check=False)
        return self._matches_filters(probe)

    def send(self, msg: Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        radio = self._radio
        with radio.lock:
            receivers = radio.receivers(msg.arbitration_id, msg.is_extended_id)
        all_sent = True
        for bus in receivers:
            if bus is self and not self.receive_own_messages:
                continue
            if bus.rx_handler is not None:
                bus.rx_handler(msg)
                continue
            copy = _copy(msg, timestamp, self.channel_id, is_rx=bus is not self)
            try:
                bus.queue.put((copy, bus._generation), True, timeout)
            except queue.Full:
                all_sent = False
                continue
            if bus.rx_callback is not None:
                bus.rx_callback()
        if not all_sent:
            raise CanOperationError("Could not send message to one or more recipients")

    def shutdown(self) -> None:
        BusABC.shutdown(self)
        if self._open:
            self._open = False
            with _channels_lock:
                self._radio.remove(self)
                if not self._radio.buses:
                    del _channels[self.channel_id]

    @staticmethod
    def _detect_available_configs() -> list:
        with _channels_lock:
            return [{"interface": "radio", "channel": channel} for channel in _channels]
