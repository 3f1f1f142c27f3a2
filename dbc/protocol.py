"""What the DBC says about the protocol, read from it once: who may send a message,
its value tables, which channel it belongs to, and its authenticated (SecOC) form.

Everything here comes from ``wsan.dbc``: transmitters (``BO_ ... UGV``, ``BO_TX_BU_``),
``VAL_`` tables, signal lengths, and the attributes ``Channel`` (radio, internal,
simulation), ``SecOCPlain`` (the message a secured one carries) and ``SecOCAnswers``
(the request whose freshness value a secured response is bound to).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, lru_cache

from wsan_nav.dbc import load_database

FRESH, MAC = "Fresh", "Mac"  # the SecOC signals of a secured message


@dataclass(frozen=True)
class SecuredForm:
    """A plain message's authenticated layout.

    ``carried``: the plain signals it carries (the MAC covers them, in DBC order);
    ``constants``: plain signals it leaves out, with the value they stand for (the one
    value the DBC allows, or NONE);
    ``fresh_bits``: how many low bits of the freshness value travel (0 for a response:
    its freshness is that of the request it ``answers``).
    """

    name: str
    plain: str
    carried: tuple[str, ...]
    constants: tuple[tuple[str, int], ...]
    fresh_bits: int
    mac_bits: int
    answers: str | None


def meaning(name: str) -> str:
    """The plain message a frame named ``name`` carries (itself if not secured)."""
    return plain_of().get(name, name)


def _attribute(message, name: str):
    attribute = (message.dbc.attributes or {}).get(name) if message.dbc else None
    return None if attribute is None else attribute.value


def _left_out_value(secured: str, signal) -> int:
    """What a signal the secured form does not carry stands for: its one value, or the
    value its table calls NONE (UGV_OFF_AUTH names B only)."""
    if signal.minimum == signal.maximum:
        return int(signal.minimum)
    named = {str(name): value for value, name in (signal.choices or {}).items()}
    if "NONE" in named:
        return named["NONE"]
    raise ValueError(f"{secured} leaves out {signal.name}, which has neither one value nor NONE")


@lru_cache(maxsize=1)
def secured_forms() -> dict[str, SecuredForm]:
    """Every secured form, by the plain message's name."""
    database, forms = load_database(), {}
    for message in database.messages:
        plain_name = _attribute(message, "SecOCPlain")
        if not plain_name:
            continue
        plain = database.get_message_by_name(plain_name)
        signals = {s.name: s for s in message.signals}
        carried = tuple(s.name for s in plain.signals if s.name in signals)
        constants = tuple(
            (s.name, _left_out_value(message.name, s))
            for s in plain.signals
            if s.name not in signals
        )
        fresh = signals.get(FRESH)
        forms[plain_name] = SecuredForm(
            message.name,
            plain_name,
            carried,
            constants,
            fresh.length if fresh is not None else 0,
            signals[MAC].length,
            _attribute(message, "SecOCAnswers") or None,
        )
    return forms


@lru_cache(maxsize=1)
def plain_of() -> dict[str, str]:
    """Secured message name -> the plain message it carries."""
    return {form.name: plain for plain, form in secured_forms().items()}


@cache
def sent_by(kind: str) -> frozenset[str]:
    """The messages a device of ``kind`` (NODE, UGV, ...) may transmit."""
    return frozenset(m.name for m in load_database().messages if kind in m.senders)


@cache
def choices(message: str, signal: str) -> dict[str, int]:
    """A signal's value table, name -> raw value (``VAL_``)."""
    found = load_database().get_message_by_name(message).get_signal_by_name(signal)
    return {str(name): value for value, name in (found.choices or {}).items()}


@lru_cache(maxsize=1)
def channels() -> dict[str, str]:
    """Message name -> its channel class: radio, internal or simulation."""
    database = load_database()
    definition = database.dbc.attribute_definitions["Channel"]
    default = definition.default_value
    result = {}
    for message in database.messages:
        value = _attribute(message, "Channel")
        result[message.name] = default if value is None else definition.choices[value]
    return result


def on_channel(kind: str) -> frozenset[str]:
    """The names of the messages of channel class ``kind``."""
    return frozenset(name for name, channel in channels().items() if channel == kind)
