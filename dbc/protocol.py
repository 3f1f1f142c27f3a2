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
    ``to_asker``: plain signals a response leaves out that stand for the device that
    asked, its receiver (``Dest`` of ``LEVEL_REPLY_AUTH``): the MAC covers them;
    ``fresh_bits``: how many low bits of the freshness value travel (0 for a response:
    its freshness is that of the request it ``answers``).
    """

    name: str
    plain: str
    carried: tuple[str, ...]
    constants: tuple[tuple[str, int], ...]
    to_asker: tuple[str, ...]
    fresh_bits: int
    mac_bits: int
    answers: str | None

    @property
    def covered(self) -> tuple[str, ...]:
        """The plain signals the MAC covers: those carried, and those naming the asker."""
        return self.carried + self.to_asker


def meaning(name: str) -> str:
    """The plain message a frame named ``name`` carries (itself if not secured)."""
    return plain_of().get(name, name)


def _attribute(message, name: str):
    attribute = (message.dbc.attributes or {}).get(name) if message.dbc else None
    return None if attribute is None else attribute.value


def _left_out_value(secured: str, signal, answers: str | None) -> int | None:
    """What a signal the secured form does not carry stands for: its one value, the
    value its table calls NONE (UGV_OFF_AUTH names B only), or, for a response's
    ``Dest``, the device that asked (None)."""
    if signal.minimum == signal.maximum:
        return int(signal.minimum)
    named = {str(name): value for value, name in (signal.choices or {}).items()}
    if "NONE" in named:
        return named["NONE"]
    if answers and signal.name == "Dest":
        return None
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
        answers = _attribute(message, "SecOCAnswers") or None
        left_out = {
            s.name: _left_out_value(message.name, s, answers)
            for s in plain.signals
            if s.name not in signals
        }
        fresh = signals.get(FRESH)
        forms[plain_name] = SecuredForm(
            message.name,
            plain_name,
            carried,
            tuple((name, value) for name, value in left_out.items() if value is not None),
            tuple(name for name, value in left_out.items() if value is None),
            fresh.length if fresh is not None else 0,
            signals[MAC].length,
            answers,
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


@cache
def ugv_ids() -> tuple[int, ...]:
    """The UGVs' sender ids, the first UGV's first: the ids the DBC's table of
    ``LEVEL_REPLY.Dest`` names UGV, UGV2, ..."""
    named = choices("LEVEL_REPLY", "Dest")
    return tuple(named[name] for name in sorted(named, key=lambda n: (len(n), n)))


@cache
def frequency_set(ugv: int) -> tuple[int, int, int]:
    """The frequencies A, B and C of a triplet actuate at for the UGV of sender id
    ``ugv``: F1-F3 for the first UGV, F4-F6 for the second (``NB_ACTUATE.Frequency``)."""
    first = 3 * ugv_ids().index(ugv) + 1
    table = choices("NB_ACTUATE", "Frequency")
    return table[f"F{first}"], table[f"F{first + 1}"], table[f"F{first + 2}"]


@cache
def frequency_owner(frequency: int) -> int:
    """The sender id of the UGV whose triplets actuate at ``frequency``."""
    return next(ugv for ugv in ugv_ids() if frequency in frequency_set(ugv))


@cache
def phase_numbers() -> int:
    """How many phase numbers the ``Phase`` signal carries before it wraps to 0."""
    found = load_database().get_message_by_name("UGV_REQUEST").get_signal_by_name("Phase")
    return 1 << found.length


def later_phase(phase: int, than: int) -> bool:
    """``phase`` comes after ``than`` (within half the wrap): a late frame of an
    earlier phase is not mistaken for the next one."""
    return 0 < (phase - than) % phase_numbers() < phase_numbers() // 2


@cache
def adc_code_signals() -> tuple[tuple[str, ...], int]:
    """The ``ADC_SAMPLE`` signals that carry listener codes (``Code1``.., in order) and
    their width: how many codes one frame packs, and the finest ADC they can carry."""
    message = load_database().get_message_by_name("ADC_SAMPLE")
    codes = [signal for signal in message.signals if signal.name.startswith("Code")]
    return tuple(signal.name for signal in codes), codes[0].length
