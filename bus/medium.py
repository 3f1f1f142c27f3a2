"""The radio medium: one python-can bus per device, range emulated by acceptance filters.

A node hears exactly the senders within r_c of it, because its bus carries one
exact-match filter per neighbour on the sender-id bits of the frame id. Each UGV's
filters, and each node's filter entry for that UGV, follow the UGV as it moves.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Collection, Iterable, Iterator, Mapping
from typing import Protocol

import can

from wsan_nav.bus.factory import BusConfig
from wsan_nav.dbc import NONE_ID, SENDER_MASK, UGV_ID


def sender_filters(senders: Collection[int]) -> list[dict]:
    """Acceptance filters that pass exactly the frames of ``senders``.

    An empty set gets one filter on the never-used sender id ``NONE_ID``:
    python-can treats an empty filter list as "accept everything".
    """
    ids = sorted(senders) or [NONE_ID]
    return [{"can_id": sender, "can_mask": SENDER_MASK, "extended": True} for sender in ids]


def drain(bus: can.BusABC) -> Iterable[can.Message]:
    """Every queued frame that passes the bus's filters, taken without blocking.

    ``BusABC.recv(timeout=0)`` gives up after the first frame its filters reject,
    leaving matching frames queued (python-can PR #1686); this reads on until the
    queue is really empty. A bus that offers ``pending()`` (the ``radio`` interface)
    is emptied in one call. A bus that overrides ``recv`` itself instead of
    ``_recv_internal`` (python-can-remote's ``remote``) filters on its server: it is
    read with ``recv(timeout=0)``.
    """
    pending = getattr(bus, "pending", None)
    if pending is not None:
        return pending()
    return _read_on(bus)


def _read_on(bus: can.BusABC) -> Iterator[can.Message]:
    if type(bus)._recv_internal is can.BusABC._recv_internal:
        while (message := bus.recv(timeout=0)) is not None:
            yield message
        return
    while True:
        message, already_filtered = bus._recv_internal(timeout=0)
        if message is None:
            return
        if already_filtered or bus._matches_filters(message):
            yield message


class Medium(Protocol):
    """What the world asks of a radio medium: every device hears the senders in its
    range (the medium delivers each frame to exactly those), and a UGV's range moves.
    In one process it is ``RadioMedium`` (a bus per device, range = acceptance
    filters); split over programs it is ``bus/segment.py``'s ``FieldSegment`` per node
    program, with the plant's ``UgvRadio`` moving the range (``SIM_RANGE``)."""

    def set_ugv_in_range(self, nodes: Collection[int], ugv: int = UGV_ID) -> None:
        """The UGV ``ugv`` now hears ``nodes`` (and they hear it)."""

    def shutdown(self) -> None:
        """Close every bus of the medium."""


_STOPS = {signal.SIGINT, signal.SIGTERM}


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM while one bus is opened and kept: a signal between the
    two would leave a bus no one can close (python-can then warns it "was not properly
    shut down" as it is collected); it is taken as soon as the bus is in the medium."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, _STOPS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


class RadioMedium:
    """Buses for every node (and each of ``ugvs``, by sender id) of one deployment."""

    def __init__(
        self,
        config: BusConfig,
        neighbours: Mapping[int, Collection[int]],
        ugvs: Collection[int] = (),
    ) -> None:
        self.config = config
        self._neighbours = {node: frozenset(nbrs) for node, nbrs in neighbours.items()}
        self._in_range: dict[int, frozenset[int]] = dict.fromkeys(ugvs, frozenset())
        self.buses: dict[int, can.BusABC] = {}
        self.ugv_buses: dict[int, can.BusABC] = {}
        try:
            for node in sorted(self._neighbours):
                with _signals_held():
                    filters = sender_filters(self._neighbours[node])
                    self.buses[node] = config.open(can_filters=filters)
            for ugv in self._in_range:
                with _signals_held():
                    self.ugv_buses[ugv] = config.open(can_filters=sender_filters(()))
        except BaseException:  # a signal (KeyboardInterrupt) too: no bus left open
            self.shutdown()
            raise

    @property
    def ugv_bus(self) -> can.BusABC | None:
        """The first UGV's bus (None without a UGV)."""
        return next(iter(self.ugv_buses.values()), None)

    def neighbours(self, node: int) -> frozenset[int]:
        """The senders ``node`` can hear (its neighbours, plus each UGV in range)."""
        heard = self._neighbours[node]
        return heard | {ugv for ugv, nodes in self._in_range.items() if node in nodes}

    def set_ugv_in_range(self, nodes: Collection[int], ugv: int = UGV_ID) -> None:
        """Move a UGV's radio range: re-filter it and every node that changed."""
        if ugv not in self.ugv_buses:
            raise RuntimeError(f"this medium was built without the UGV {ugv}")
        new = frozenset(nodes)
        changed = new ^ self._in_range[ugv]
        self._in_range[ugv] = new
        self.ugv_buses[ugv].set_filters(sender_filters(new))
        for node in changed:
            self.buses[node].set_filters(sender_filters(self.neighbours(node)))

    def shutdown(self) -> None:
        """Close every bus."""
        for bus in [*self.buses.values(), *getattr(self, "ugv_buses", {}).values()]:
            bus.shutdown()
