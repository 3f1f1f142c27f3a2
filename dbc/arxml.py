"""An AUTOSAR 4 system description (ARXML) of a concrete database (``wsan dbc export``).

A deployment's database repeats each message type once per sender (``LEVEL_N0`` ...
``LEVEL_N399``), all with the same layout. The ARXML says that layout once: one
I-SIGNAL-I-PDU per message type, its I-SIGNALs, system signals and compu methods in a
package of the type's name (``/ISignal/LEVEL/Level``: two types may both have a
``Phase``, a path may not appear twice), and per concrete message only what differs:
a CAN-FRAME of its name mapping the type's PDU and a frame triggering with its id and
the frame port of the ECU that sends it.

Why not canmatrix's writer: it names every element by the signal's name alone
(``/ISignal/Phase`` once per message that has one: the paths cantools refuses as
"multiple elements with path") and writes a PDU, signals and compu methods per frame
(68 MB at 400 nodes); canmatrix's own reader looks up who references an I-SIGNAL by
scanning every reference to its path, so shared names make its load quadratic.

Senders: AUTOSAR names a frame's sender by the frame port its triggering refers to,
which canmatrix reads; cantools takes senders only from I-PDU groups, which name PDUs,
not frames, so a PDU shared by 400 senders cannot say which of them sent a frame, and
cantools reads these messages without senders.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from typing import TYPE_CHECKING

from wsan_nav.dbc import load_database

if TYPE_CHECKING:
    from cantools.database.can import Database, Message, Signal

NAMESPACE = "http://autosar.org/schema/r4.0"
_XSI = "http://www.w3.org/2001/XMLSchema-instance"
SCHEMA = f"{NAMESPACE} AUTOSAR_4-3-0.xsd"
CLUSTER = "CAN"  # the cluster and its one physical channel
LITTLE_ENDIAN = "MOST-SIGNIFICANT-BYTE-LAST"


def arxml_text(database: Database) -> str:
    """The ARXML of a concrete database (``concrete_database``)."""
    types, type_of = _types(database.messages)
    root = ET.Element(
        "AUTOSAR", {"xmlns": NAMESPACE, "xmlns:xsi": _XSI, "xsi:schemaLocation": SCHEMA}
    )
    packages = ET.SubElement(root, "AR-PACKAGES")
    _cluster(_package(packages, "Cluster"), database.messages, types, type_of)
    _frames(_package(packages, "Frame"), database.messages, type_of)
    _pdus(_package(packages, "Pdu"), types)
    _signals(packages, types)
    _base_types(_package(packages, "BaseType"), types)
    _units(_package(packages, "Unit"), types)
    _ecus(_package(packages, "Ecu"), database)
    _check_unique_paths(root)
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _types(messages: Iterable[Message]) -> tuple[dict[str, Message], dict[str, str]]:
    """The types of ``messages`` (their messages in ``wsan.dbc``, found through the
    type mask) by name, and each message's type name. A type's PDU is written once
    for all its messages: each must have its layout, little-endian integers."""
    generic = load_database()
    types, type_of = {}, {}
    for message in messages:
        kind = generic.get_message_by_frame_id(message.frame_id)
        if _layout(message) != _layout(kind):
            raise ValueError(f"{message.name}: not the layout of {kind.name}, its PDU")
        types[kind.name], type_of[message.name] = kind, kind.name
    for kind in types.values():
        for signal in kind.signals:
            if signal.byte_order != "little_endian" or signal.is_float or signal.multiplexer_ids:
                raise ValueError(f"{kind.name}.{signal.name}: not a little-endian integer")
    return types, type_of


def _layout(message: Message) -> tuple:
    """What the ARXML says of a message's payload (not its receivers)."""
    signals = tuple(
        (
            s.name, s.start, s.length, s.byte_order, s.is_signed, s.is_float, s.scale,
            s.offset, s.minimum, s.maximum, s.unit, s.comment, s.multiplexer_ids,
            tuple((int(value), str(text)) for value, text in (s.choices or {}).items()),
        )
        for s in message.signals
    )  # fmt: skip
    return message.length, signals


def _sub(parent: ET.Element, tag: str, text: object = None, **attributes: str) -> ET.Element:
    element = ET.SubElement(parent, tag, attributes)
    if text is not None:
        element.text = str(text)
    return element


def _named(parent: ET.Element, tag: str, name: str) -> ET.Element:
    element = _sub(parent, tag)
    _sub(element, "SHORT-NAME", name)
    return element


def _ref(parent: ET.Element, tag: str, dest: str, path: str) -> ET.Element:
    return _sub(parent, tag, path, DEST=dest)


def _desc(parent: ET.Element, comment: str | None) -> None:
    if comment:
        _sub(_sub(parent, "DESC"), "L-2", comment, L="FOR-ALL")


def _package(parent: ET.Element, name: str) -> ET.Element:
    """A package's ELEMENTS."""
    return _sub(_named(parent, "AR-PACKAGE", name), "ELEMENTS")


def _path(package: str, *names: str) -> str:
    return "/" + "/".join((package, *names))


def _cluster(
    elements: ET.Element,
    messages: list[Message],
    types: dict[str, Message],
    type_of: dict[str, str],
) -> None:
    """The CAN cluster and its one channel, with its triggerings."""
    cluster = _named(elements, "CAN-CLUSTER", CLUSTER)
    conditional = _sub(_sub(cluster, "CAN-CLUSTER-VARIANTS"), "CAN-CLUSTER-CONDITIONAL")
    channel = _named(_sub(conditional, "PHYSICAL-CHANNELS"), "CAN-PHYSICAL-CHANNEL", CLUSTER)
    _frame_triggerings(_sub(channel, "FRAME-TRIGGERINGS"), messages, type_of)
    _signal_triggerings(_sub(channel, "I-SIGNAL-TRIGGERINGS"), types)
    _pdu_triggerings(_sub(channel, "PDU-TRIGGERINGS"), types)


_CHANNEL = f"/Cluster/{CLUSTER}/{CLUSTER}"  # the channel's path


def _frame_triggerings(
    elements: ET.Element, messages: list[Message], type_of: dict[str, str]
) -> None:
    """A frame triggering per message: its id, its frame, its type's PDU triggering and
    the frame port of the device that sends it."""
    for message in messages:
        triggering = _named(elements, "CAN-FRAME-TRIGGERING", message.name)
        if message.senders:  # none for the simulation's frames
            ports = _sub(triggering, "FRAME-PORT-REFS")
            for sender in message.senders:
                _ref(ports, "FRAME-PORT-REF", "FRAME-PORT", _port_path(sender, message.name))
        _ref(triggering, "FRAME-REF", "CAN-FRAME", _path("Frame", message.name))
        pdu = _sub(_sub(triggering, "PDU-TRIGGERINGS"), "PDU-TRIGGERING-REF-CONDITIONAL")
        path = f"{_CHANNEL}/PDU_{type_of[message.name]}"
        _ref(pdu, "PDU-TRIGGERING-REF", "PDU-TRIGGERING", path)
        mode = "EXTENDED" if message.is_extended_frame else "STANDARD"
        _sub(triggering, "CAN-ADDRESSING-MODE", mode)
        _sub(triggering, "IDENTIFIER", message.frame_id)


def _signal_triggerings(elements: ET.Element, types: dict[str, Message]) -> None:
    for kind in types.values():
        for signal in kind.signals:
            name = _signal_triggering(kind, signal)
            triggering = _named(elements, "I-SIGNAL-TRIGGERING", name)
            _ref(triggering, "I-SIGNAL-REF", "I-SIGNAL", _path("ISignal", kind.name, signal.name))


def _pdu_triggerings(elements: ET.Element, types: dict[str, Message]) -> None:
    """A PDU triggering per type, with its signals' triggerings."""
    for kind in types.values():
        triggering = _named(elements, "PDU-TRIGGERING", f"PDU_{kind.name}")
        _ref(triggering, "I-PDU-REF", "I-SIGNAL-I-PDU", _path("Pdu", kind.name))
        refs = _sub(triggering, "I-SIGNAL-TRIGGERINGS")
        for signal in kind.signals:
            conditional = _sub(refs, "I-SIGNAL-TRIGGERING-REF-CONDITIONAL")
            path = f"{_CHANNEL}/{_signal_triggering(kind, signal)}"
            _ref(conditional, "I-SIGNAL-TRIGGERING-REF", "I-SIGNAL-TRIGGERING", path)


def _signal_triggering(kind: Message, signal: Signal) -> str:
    return f"SIGNAL_{kind.name}_{signal.name}"


def _port_path(device: str, message: str) -> str:
    return _path("Ecu", device, f"CN_{device}", message)


def _frames(elements: ET.Element, messages: list[Message], type_of: dict[str, str]) -> None:
    """A CAN frame per message, named as in the DBC, carrying its type's PDU."""
    for message in messages:
        frame = _named(elements, "CAN-FRAME", message.name)
        _desc(frame, message.comment)
        _sub(frame, "FRAME-LENGTH", message.length)
        kind = type_of[message.name]
        mapping = _named(_sub(frame, "PDU-TO-FRAME-MAPPINGS"), "PDU-TO-FRAME-MAPPING", kind)
        _sub(mapping, "PACKING-BYTE-ORDER", LITTLE_ENDIAN)
        _ref(mapping, "PDU-REF", "I-SIGNAL-I-PDU", _path("Pdu", kind))
        _sub(mapping, "START-POSITION", 0)


def _pdus(elements: ET.Element, types: dict[str, Message]) -> None:
    """One PDU per message type; unused bits 0, as cantools encodes a DBC's."""
    for kind in types.values():
        pdu = _named(elements, "I-SIGNAL-I-PDU", kind.name)
        _sub(pdu, "LENGTH", kind.length)
        mappings = _sub(pdu, "I-SIGNAL-TO-PDU-MAPPINGS")
        for signal in kind.signals:
            mapping = _named(mappings, "I-SIGNAL-TO-I-PDU-MAPPING", signal.name)
            _ref(mapping, "I-SIGNAL-REF", "I-SIGNAL", _path("ISignal", kind.name, signal.name))
            _sub(mapping, "PACKING-BYTE-ORDER", LITTLE_ENDIAN)
            _sub(mapping, "START-POSITION", signal.start)
        _sub(pdu, "UNUSED-BIT-PATTERN", 0)


def _signals(packages: ET.Element, types: dict[str, Message]) -> None:
    """I-SIGNALs, system signals and compu methods, a package per message type each."""
    for package, write in (
        ("ISignal", _i_signal),
        ("SystemSignal", _system_signal),
        ("CompuMethod", _compu_method),
    ):
        sub_packages = _sub(_named(packages, "AR-PACKAGE", package), "AR-PACKAGES")
        for kind in types.values():
            elements = _package(sub_packages, kind.name)
            for signal in kind.signals:
                write(elements, kind.name, signal)


def _i_signal(elements: ET.Element, kind: str, signal: Signal) -> None:
    element = _named(elements, "I-SIGNAL", signal.name)
    _sub(element, "LENGTH", signal.length)
    props = _sub(_sub(element, "NETWORK-REPRESENTATION-PROPS"), "SW-DATA-DEF-PROPS-VARIANTS")
    conditional = _sub(props, "SW-DATA-DEF-PROPS-CONDITIONAL")
    _ref(conditional, "BASE-TYPE-REF", "SW-BASE-TYPE", _path("BaseType", _base_type(signal)))
    _ref(element, "SYSTEM-SIGNAL-REF", "SYSTEM-SIGNAL", _path("SystemSignal", kind, signal.name))


def _system_signal(elements: ET.Element, kind: str, signal: Signal) -> None:
    element = _named(elements, "SYSTEM-SIGNAL", signal.name)
    _desc(element, signal.comment)
    props = _sub(_sub(element, "PHYSICAL-PROPS"), "SW-DATA-DEF-PROPS-VARIANTS")
    conditional = _sub(props, "SW-DATA-DEF-PROPS-CONDITIONAL")
    _ref(conditional, "COMPU-METHOD-REF", "COMPU-METHOD", _path("CompuMethod", kind, signal.name))


def _compu_method(elements: ET.Element, kind: str, signal: Signal) -> None:
    """Raw to physical: the linear scale over the raw range (the DBC's minimum and
    maximum), and a text for each value of the signal's table."""
    element = _named(elements, "COMPU-METHOD", signal.name)
    _sub(element, "CATEGORY", "SCALE_LINEAR_AND_TEXTTABLE" if signal.choices else "LINEAR")
    if signal.unit:
        _ref(element, "UNIT-REF", "UNIT", _path("Unit", _unit_name(signal.unit)))
    scales = _sub(_sub(element, "COMPU-INTERNAL-TO-PHYS"), "COMPU-SCALES")
    linear = _sub(scales, "COMPU-SCALE")
    low, high = _raw_range(signal)
    _limits(linear, low, high)
    coefficients = _sub(linear, "COMPU-RATIONAL-COEFFS")
    numerator = _sub(coefficients, "COMPU-NUMERATOR")
    _sub(numerator, "V", _number(signal.offset))
    _sub(numerator, "V", _number(signal.scale))
    _sub(_sub(coefficients, "COMPU-DENOMINATOR"), "V", 1)
    for value, text in sorted((signal.choices or {}).items()):
        scale = _sub(scales, "COMPU-SCALE")
        _limits(scale, value, value)
        _sub(_sub(scale, "COMPU-CONST"), "VT", str(text))


def _limits(scale: ET.Element, low: int, high: int) -> None:
    _sub(scale, "LOWER-LIMIT", low, **{"INTERVAL-TYPE": "CLOSED"})
    _sub(scale, "UPPER-LIMIT", high, **{"INTERVAL-TYPE": "CLOSED"})


def _raw_range(signal: Signal) -> tuple[int, int]:
    """The raw values the DBC allows (its physical minimum and maximum, unscaled)."""
    bits = signal.length - signal.is_signed
    low = signal.minimum if signal.minimum is not None else -(1 << bits) * signal.is_signed
    high = signal.maximum if signal.maximum is not None else (1 << bits) - 1
    return round(signal.scaled_to_raw(low)), round(signal.scaled_to_raw(high))


def _number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


def _base_type(signal: Signal) -> str:
    """The smallest of uint8..uint64 (sint8..) that holds the signal."""
    size = next(size for size in (8, 16, 32, 64) if signal.length <= size)
    return f"{'sint' if signal.is_signed else 'uint'}{size}"


def _base_types(elements: ET.Element, types: dict[str, Message]) -> None:
    names = sorted({_base_type(signal) for kind in types.values() for signal in kind.signals})
    for name in names:
        base = _named(elements, "SW-BASE-TYPE", name)
        _sub(base, "CATEGORY", "FIXED_LENGTH")
        _sub(base, "BASE-TYPE-SIZE", name[4:])
        _sub(base, "BASE-TYPE-ENCODING", "2C" if name.startswith("s") else "NONE")


def _unit_name(unit: str) -> str:
    return re.sub(r"\W", "_", unit) if re.match(r"[A-Za-z]", unit) else f"U_{unit}"


def _units(elements: ET.Element, types: dict[str, Message]) -> None:
    units = sorted({signal.unit for kind in types.values() for signal in kind.signals} - {None, ""})
    for unit in units:
        _sub(_named(elements, "UNIT", _unit_name(unit)), "DISPLAY-NAME", unit)


def _ecus(elements: ET.Element, database: Database) -> None:
    """An ECU instance per device, with a frame port (OUT) for each frame it sends."""
    sent: dict[str, list[str]] = {node.name: [] for node in database.nodes}
    for message in database.messages:
        for sender in message.senders:
            sent[sender].append(message.name)
    for node in database.nodes:
        ecu = _named(elements, "ECU-INSTANCE", node.name)
        _desc(ecu, node.comment)
        connector = _named(
            _sub(ecu, "CONNECTORS"), "CAN-COMMUNICATION-CONNECTOR", f"CN_{node.name}"
        )
        if sent[node.name]:  # not a device that only listens (DRIVE)
            ports = _sub(connector, "ECU-COMM-PORT-INSTANCES")
            for name in sent[node.name]:
                _sub(_named(ports, "FRAME-PORT", name), "COMMUNICATION-DIRECTION", "OUT")


def _check_unique_paths(root: ET.Element) -> None:
    """Every short-name path once: what AUTOSAR requires, and cantools checks."""
    seen: set[str] = set()

    def visit(element: ET.Element, path: str) -> None:
        name = element.find("SHORT-NAME")
        if name is not None:
            path = f"{path}/{name.text}"
            if path in seen:
                raise ValueError(f"ARXML: two elements at {path}")
            seen.add(path)
        for child in element:
            visit(child, path)

    visit(root, "")
