"""The wsan-nav CAN database (``wsan.dbc``) and its frame-id layout.

Every frame id is a 29-bit extended id laid out J1939-style::

    bits 28..17  message type (lower value = higher CAN priority)
    bits 16..0   sender id (nodes 0..131068, the UGVs 131070 and 131069, NONE 131071)

``TYPE_MASK`` selects the message type: ``python -m cantools decode -m 0x1FFE0000``.
Every signal that holds a node id is as wide as the sender bits; the DBC's ``VERSION``
names the layout, and ``FORMER_LAYOUTS`` the sender bits of the earlier ones, so that
a file written with another is refused rather than misread.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import cantools

DBC_PATH = Path(__file__).with_name("wsan.dbc")

SENDER_BITS = 17
SENDER_MASK = (1 << SENDER_BITS) - 1  # 0x0001FFFF
TYPE_MASK = 0x1FFFFFFF & ~SENDER_MASK  # 0x1FFE0000
NONE_ID = SENDER_MASK  # "no node" in id-valued signals; never a device's sender id
UGV_ID = NONE_ID - 1  # the first UGV; UGV2 is UGV_ID - 1
MAX_NODE_ID = NONE_ID - 3  # 131068: the ids below the UGVs'
#: the sender bits of the DBC's earlier layouts, by its ``VERSION`` (a trace or a
#: scenario file of one is refused: its frame ids mean other messages and senders)
FORMER_LAYOUTS = {"wsan-nav 1": 15}
FIRST_LAYOUT = "wsan-nav 1"
SIM_SENDER = NONE_ID  # the sender bits of SIM_* frames: no node's filter passes them
UNASSIGNED_LEVEL = 65535  # a level of "infinity" in LEVEL_REPLY

# sender ids on the UGV's internal channel
CONTROLLER_ID = 0
ADC_ID = 1
DRIVE_ID = 2


@lru_cache(maxsize=1)
def load_database() -> cantools.database.can.Database:
    """Load ``wsan.dbc`` with the type mask applied to frame-id lookups (cantools is
    imported here, when the DBC is first needed: the id layout above needs none)."""
    import cantools

    return cantools.database.load_file(str(DBC_PATH), frame_id_mask=TYPE_MASK, strict=True)


def stream_id(sender: int) -> int:
    """The number a device's random streams are seeded with: its id in the first layout
    (a node's is its id; the reserved ids, the UGVs', count down from the top of the
    sender bits), so that a seed's run stays the same run whatever the layout."""
    if sender <= MAX_NODE_ID:
        return sender
    return sender - NONE_ID + (1 << FORMER_LAYOUTS[FIRST_LAYOUT]) - 1


def stream_frame_id(can_id: int) -> int:
    """A frame id as the first layout wrote it (type and ``stream_id`` of the sender):
    what the channel faults' draws of a frame are keyed on, for the same reason."""
    kind, sender = (can_id & TYPE_MASK) >> SENDER_BITS, can_id & SENDER_MASK
    return kind << FORMER_LAYOUTS[FIRST_LAYOUT] | stream_id(sender)


def dbc_version() -> str:
    """The layout's name: the DBC's ``VERSION`` ("wsan-nav 2")."""
    return load_database().version


def layout_text(version: str) -> str:
    """A layout's name and sender bits, for a refusal: "wsan-nav 1 (15 sender bits)"."""
    bits = SENDER_BITS if version == dbc_version() else FORMER_LAYOUTS.get(version)
    return f"{version} ({bits} sender bits)" if bits else repr(version)
