"""The wsan-nav CAN database (``wsan.dbc``) and its frame-id layout.

Every frame id is a 29-bit extended id laid out J1939-style::

    bits 28..15  message type (lower value = higher CAN priority)
    bits 14..0   sender id (nodes 0..32764, the UGVs 32766 and 32765)

``TYPE_MASK`` selects the message type: ``python -m cantools decode -m 0x1FFF8000``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import cantools

DBC_PATH = Path(__file__).with_name("wsan.dbc")

SENDER_BITS = 15
SENDER_MASK = (1 << SENDER_BITS) - 1  # 0x00007FFF
TYPE_MASK = 0x1FFFFFFF & ~SENDER_MASK  # 0x1FFF8000
MAX_NODE_ID = 32764
UGV_ID = 32766
NONE_ID = 32767  # "no node" in id-valued signals; never a device's sender id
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
