"""The one conversion between the firmware's ``Frame`` and python-can's ``Message``
(the firmware never sees python-can; every bus-side HAL goes through here)."""

from __future__ import annotations

import can

from wsan_nav.firmware.hal import Frame


def to_message(frame: Frame, timestamp: float = 0.0) -> can.Message:
    """A python-can message carrying ``frame`` (sent at ``timestamp`` seconds)."""
    return can.Message(
        timestamp=timestamp,
        arbitration_id=frame.can_id,
        is_extended_id=frame.extended,
        data=frame.data,
        check=False,
    )


def to_frame(message: can.Message) -> Frame:
    """The firmware's view of a received data frame."""
    return Frame(message.arbitration_id, bytes(message.data), message.is_extended_id)
