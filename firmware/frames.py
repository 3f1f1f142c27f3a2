"""Build and parse wsan-nav frames with cantools from ``dbc/wsan.dbc``.

This is the firmware's only view of the wire format; no byte is packed by hand.
"""

from __future__ import annotations

from enum import Enum
from typing import TYPE_CHECKING, NamedTuple

from wsan_nav.dbc import SENDER_MASK, TYPE_MASK, load_database
from wsan_nav.firmware.hal import Frame

if TYPE_CHECKING:
    import cantools


class DropReason(str, Enum):
    """Why a received frame was not acted on."""

    STANDARD_ID = "standard_id"
    UNKNOWN_ID = "unknown_id"
    WRONG_LENGTH = "wrong_length"
    OUT_OF_RANGE = "out_of_range"
    UNAUTHENTICATED = "unauthenticated"  # a plain radio frame in authenticated mode
    BAD_MAC = "bad_mac"
    STALE = "stale"  # freshness older than the acceptance window
    FUTURE = "future"  # freshness further ahead than clocks may be apart
    REPLAYED = "replayed"  # a freshness value this sender already used


class FrameError(ValueError):
    """A received frame that cannot be acted on; ``reason`` says why."""

    def __init__(self, reason: DropReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason


class Decoded(NamedTuple):
    """A parsed frame: message name, sender id and raw signal values."""

    name: str
    sender: int
    signals: dict[str, int]


class _Layout(NamedTuple):
    message: cantools.database.can.Message
    length: int
    ranges: tuple[tuple[str, int, int], ...]


class Codec:
    """Encode and decode every message of the DBC, with range checks both ways.

    With ``cache_size``, decoded frames are remembered (a broadcast heard by ten
    nodes is parsed once); the ``Decoded`` values handed out are then shared, and
    handlers must not change them.
    """

    def __init__(
        self, database: cantools.database.can.Database | None = None, cache_size: int = 0
    ) -> None:
        self.database = database or load_database()
        self._cache: dict[Frame, Decoded] = {}
        self._cache_size = cache_size
        self._by_name: dict[str, _Layout] = {}
        self._by_type: dict[int, _Layout] = {}
        for message in self.database.messages:
            ranges = tuple((s.name, int(s.minimum), int(s.maximum)) for s in message.signals)
            layout = _Layout(message, message.length, ranges)
            self._by_name[message.name] = layout
            self._by_type[message.frame_id & TYPE_MASK] = layout

    def frame_id(self, name: str, sender: int) -> int:
        """The 29-bit id of message ``name`` sent by ``sender``."""
        if not 0 <= sender <= SENDER_MASK:
            raise ValueError(f"sender id {sender} does not fit in the id's sender bits")
        return self._by_name[name].message.frame_id | sender

    def wire_name(self, name: str) -> str:
        """The name message ``name`` goes out under: itself (a secured link differs)."""
        return name

    def encode(self, name: str, sender: int, **signals: int) -> Frame:
        """Build a frame; raises ``cantools`` ``EncodeError`` on a missing or
        out-of-range value. The DBC's ranges are checked here, as ``decode`` does, and
        cantools packs without checking them again (its checks, made for scaled and
        named values, were a third of the cost of sending a frame)."""
        layout = self._by_name[name]
        for signal, low, high in layout.ranges:
            value = signals.get(signal)
            if value is None or not low <= value <= high:
                _refuse(layout.message.name, signal, value, low, high)
        data = layout.message.encode(signals, scaling=False, strict=False)
        return Frame(layout.message.frame_id | sender, bytes(data), True)

    def decode(self, frame: Frame) -> Decoded:
        """Parse a frame; raises ``FrameError`` for anything not exactly as the DBC says."""
        cached = self._cache.get(frame)
        if cached is not None:
            return cached
        decoded = self._decode(frame)
        if self._cache_size:
            if len(self._cache) >= self._cache_size:
                self._cache.clear()
            self._cache[frame] = decoded
        return decoded

    def _decode(self, frame: Frame) -> Decoded:
        if not frame.extended:
            raise FrameError(DropReason.STANDARD_ID, f"standard id 0x{frame.can_id:03X}")
        layout = self._by_type.get(frame.can_id & TYPE_MASK)
        if layout is None:
            raise FrameError(DropReason.UNKNOWN_ID, f"id 0x{frame.can_id:08X}")
        if len(frame.data) != layout.length:
            raise FrameError(
                DropReason.WRONG_LENGTH,
                f"{layout.message.name} has {len(frame.data)} bytes, expected {layout.length}",
            )
        signals = layout.message.decode(frame.data, decode_choices=False, scaling=False)
        for signal, low, high in layout.ranges:
            value = signals[signal]
            if not low <= value <= high:
                raise FrameError(
                    DropReason.OUT_OF_RANGE,
                    f"{layout.message.name}.{signal} = {value} outside [{low}, {high}]",
                )
        return Decoded(layout.message.name, frame.can_id & SENDER_MASK, signals)


def _refuse(message: str, signal: str, value: object, low: int, high: int) -> None:
    from cantools.database import EncodeError

    if value is None:
        raise EncodeError(f"{message}: the signal {signal} is required for encoding")
    raise EncodeError(f"{message}.{signal} = {value!r} outside [{low}, {high}]")
