"""A concrete database for one deployment: every message at each sender's exact id.

``wsan.dbc`` describes each message once, by type, for any sender: the sender lives
in the id's low bits, and only a tool told the type mask (``cantools decode -m``)
finds the message. Tools that match exact ids (asammdf's bus logging, canmatrix,
CANoe- and SavvyCAN-style tools, cantools without a mask) need one message per id.
``concrete_database`` writes them out for the devices of one deployment: a message
sent by nodes becomes ``LEVEL_N17`` at ``LEVEL``'s type | 17, one ``BU_`` node per
device (``N17``, ``UGV``, ``UGV2``, ``ADC``, ...), the signals, value tables, comments
and attributes as in ``wsan.dbc``. A message with a single sender keeps its name.

cantools is imported where a database is built or read, so that ``FORMATS`` (the
choices of ``wsan dbc export --format``) costs nothing to import.
"""

from __future__ import annotations

import copy
from collections.abc import Collection
from typing import TYPE_CHECKING

from wsan_nav.dbc import (
    ADC_ID,
    CONTROLLER_ID,
    DRIVE_ID,
    MAX_NODE_ID,
    SENDER_MASK,
    SIM_SENDER,
    load_database,
)
from wsan_nav.dbc.protocol import channels, choices, ugv_ids

if TYPE_CHECKING:
    from cantools.database.can import Database, Message

#: the sender id of each device on the UGV's internal channel (the DBC's comments)
INTERNAL_IDS = {"UGV": CONTROLLER_ID, "ADC": ADC_ID, "DRIVE": DRIVE_ID}


def ugv_names() -> dict[int, str]:
    """UGV sender id -> its name in the DBC's node tables (UGV, UGV2, ...)."""
    return {value: name for name, value in choices("LEVEL_REPLY", "Dest").items()}


def device_name(sender: int) -> str:
    """The name of the radio device with sender id ``sender`` (SIM: simulation frames)."""
    if sender == SIM_SENDER:
        return "SIM"
    return f"N{sender}" if sender <= MAX_NODE_ID else ugv_names()[sender]


def concrete_database(nodes: Collection[int], ugvs: int = 1) -> Database:
    """The database of a deployment whose radio devices are ``nodes`` (their ids,
    attackers' included) and the first ``ugvs`` UGVs."""
    from cantools.database.can import Database, Node

    generic = load_database()
    bad = [node for node in nodes if not 0 <= node <= MAX_NODE_ID]
    if bad:
        raise ValueError(f"node ids must be 0..{MAX_NODE_ID}, got {bad[0]}")
    radios = {"NODE": sorted(set(nodes)), "UGV": list(ugv_ids()[:ugvs])}
    messages = []
    for message in generic.messages:
        senders = _senders(message, radios)
        signals = _signals(message)
        for sender, device in senders:
            name = message.name if len(senders) == 1 else f"{message.name}_{device}"
            messages.append(_at(message, signals, sender, name, device))
    devices = [device_name(sender) for sender in radios["NODE"] + radios["UGV"]]
    devices += [name for name in INTERNAL_IDS if name != "UGV"]
    return Database(
        messages,
        [Node(name) for name in devices],
        version=generic.version,
        dbc_specifics=generic.dbc,
        strict=True,
    )


def _senders(message: Message, radios: dict[str, list[int]]) -> list[tuple[int, str]]:
    """Every (sender id, device name) that sends ``message`` on its channel."""
    channel = channels()[message.name]
    if channel == "simulation":
        return [(SIM_SENDER, device_name(SIM_SENDER))]
    if channel == "internal":
        return [(INTERNAL_IDS[kind], kind) for kind in message.senders]
    return [
        (sender, device_name(sender)) for kind in message.senders for sender in radios.get(kind, [])
    ]


def _signals(message: Message) -> list:
    """The message's signals, once for all its senders: without receivers (every node,
    or the addressed one: not a fixed set of devices)."""
    signals = copy.deepcopy(message.signals)
    for signal in signals:
        signal.receivers = []
    return signals


def _at(message: Message, signals: list, sender: int, name: str, device: str) -> Message:
    """``message`` at one sender's exact id, sent by ``device``."""
    from cantools.database.can import Message

    return Message(
        frame_id=message.frame_id | (sender & SENDER_MASK),
        name=name,
        length=message.length,
        signals=list(signals),
        comment=message.comment,
        senders=[device] if device != "SIM" else [],
        dbc_specifics=message.dbc,
        is_extended_frame=True,
    )


#: ``--format``: cantools writes the first three itself (``Database.as_*_string``),
#: ``arxml.py`` the last
FORMATS = ("dbc", "kcd", "sym", "arxml")


def dump(database: Database, format: str) -> str:
    """The database as text in ``format`` (one of ``FORMATS``)."""
    if format == "arxml":
        from wsan_nav.dbc.arxml import arxml_text

        return arxml_text(database)
    return getattr(database, f"as_{format}_string")()


def load_concrete(path: str) -> Database:
    """Read an exported database as tools without a mask do (exact ids)."""
    import cantools

    return cantools.database.load_file(path, strict=True)
