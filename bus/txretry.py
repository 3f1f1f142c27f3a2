"""A full transmit queue is not fatal: a send that finds it full is retried, briefly.

On SocketCAN a frame goes from the socket to the interface's queue (its qdisc, at
most ``txqueuelen`` frames) and from there to the controller; a controller that
cannot put frames on the wire as fast as a program writes them (a burst, a slow
bit rate, a bus without another node to acknowledge) leaves the queue full, and
``send()`` then fails with ``ENOBUFS`` (python-can: ``CanOperationError`` whose
``error_code`` is ``errno.ENOBUFS``). A controller's driver does not block for the
sender; firmware on a real microcontroller would find its mailboxes full and try
again on a later pass. The rehearsal's programs do the same here, for every send:
``retry_sends(bus, stats)`` makes ``bus.send`` wait and retry a full queue with a
bounded backoff, counts each retry (``TxStats.full_retries``) and each frame given up
after the bound (``TxStats.dropped``), and never lets the firmware see the error.
Any other error (the interface went down: ``ENETDOWN``; a python-can error without
an errno) is not a full queue and propagates as before.

The bound, and why: the first wait is ``FIRST_WAIT_S`` (0.2 ms, about one extended
8-byte frame at 500 kbit/s), doubling up to ``MAX_WAIT_S`` (3.2 ms), until
``GIVE_UP_S`` (25 ms) have passed since the first failure. 25 ms lets a full
default queue (10 frames) drain twice over at 125 kbit/s (about 1.1 ms a frame) and
stays below the wall-clock profile's hop time (``tools/timing.py``: 40 ms), so one
stalled send cannot by itself stretch a flood hop past its bound; a queue still full
after that is not a burst but a bus that does not drain, and waiting longer would
only stall the program's superloop. A frame given up is lost, like a frame the
channel loses: the program's report counts it (``tx_dropped``), ``wsan hil``
prints the count, and with ``--check`` a dropped frame fails the rehearsal (the
in-process run sent that frame).
"""

from __future__ import annotations

import errno
import time
from collections.abc import Callable
from dataclasses import dataclass

import can

#: The errno of a full transmit queue (the only error that is retried).
TX_FULL_ERRNO = errno.ENOBUFS
FIRST_WAIT_S = 0.0002
MAX_WAIT_S = 0.0032
GIVE_UP_S = 0.025


@dataclass
class TxStats:
    """What full transmit queues did to one program's sends."""

    full_retries: int = 0  # sends retried because the queue was full
    dropped: int = 0  # frames given up after ``GIVE_UP_S`` of a full queue

    def to_json(self) -> dict[str, int]:
        """The report's keys: ``tx_full_retries`` and ``tx_dropped``."""
        return {"tx_full_retries": self.full_retries, "tx_dropped": self.dropped}


def is_tx_full(error: BaseException) -> bool:
    """True if ``error`` is python-can's report of a full transmit queue (ENOBUFS)."""
    return isinstance(error, can.CanOperationError) and error.error_code == TX_FULL_ERRNO


def send_with_retry(
    send: Callable[..., None],
    message: can.Message,
    stats: TxStats,
    timeout: float | None = None,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> bool:
    """``send(message, timeout)``, retried while the transmit queue is full, for at
    most ``GIVE_UP_S``; True if it went out, False if it was given up (counted)."""
    wait, deadline = FIRST_WAIT_S, None
    while True:
        try:
            send(message, timeout)
            return True
        except can.CanOperationError as error:
            if not is_tx_full(error):
                raise
            now = clock()
            if deadline is None:
                deadline = now + GIVE_UP_S
            if now >= deadline:
                stats.dropped += 1
                return False
            stats.full_retries += 1
            sleep(min(wait, deadline - now))
            wait = min(2 * wait, MAX_WAIT_S)


def retry_sends(bus: can.BusABC, stats: TxStats) -> can.BusABC:
    """Make ``bus.send`` retry a full transmit queue (``send_with_retry``, counted in
    ``stats``); the same bus, returned. The bus keeps its type and every other method
    (``bus/medium.py``'s ``drain`` looks at the type): only this instance's ``send``
    is replaced. Applying it twice keeps the first ``stats``."""
    if getattr(bus.send, "tx_stats", None) is not None:
        return bus
    send = bus.send

    def retrying_send(message: can.Message, timeout: float | None = None) -> None:
        send_with_retry(send, message, stats, timeout)

    retrying_send.tx_stats = stats
    bus.send = retrying_send
    return bus
