"""A careful tamperer's tools: change one frame's signals (or its sender) in a trace and
re-encode it with the DBC, re-computing its MAC with the deployment's key in an
``--auth`` run (as one who holds the key would), so only the checks of meaning can
catch it."""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path

from wsan_nav.bus.trace import time_origin
from wsan_nav.dbc import SENDER_MASK, TYPE_MASK, UGV_ID, load_database
from wsan_nav.dbc.protocol import FRESH, MAC, plain_of, secured_forms
from wsan_nav.firmware.frames import Codec
from wsan_nav.firmware.hal import Frame
from wsan_nav.firmware.secoc import Keys, restore
from wsan_nav.tools.security import deployment_key

_DB = load_database()
_CODEC = Codec()
_END_TYPE = _DB.get_message_by_name("SIM_TRACE_END").frame_id & TYPE_MASK

Change = Callable[[dict[str, int]], dict[str, int]]


def split(line: str) -> tuple[float, str, int, bytes]:
    """(seconds on the run's clock, channel, 29-bit id, data) of a candump line (a trace
    is stamped from ``TRACE_EPOCH_S``: the freshness its MACs are over counts from 0)."""
    stamp, channel, frame, *_ = line.split()
    can_id, _, data = frame.partition("#")
    seconds = float(stamp.strip("()"))
    return seconds - time_origin(seconds), channel, int(can_id, 16), bytes.fromhex(data)


def joined(line: str, can_id: int, data: bytes) -> str:
    stamp, channel, _, *rest = line.split()
    return " ".join([stamp, channel, f"{can_id:08X}#{data.hex().upper()}", *rest])


def decoded(line: str):
    _, _, can_id, data = split(line)
    return _CODEC.decode(Frame(can_id, data, True))


def name_of(line: str) -> str | None:
    """The DBC name of a line's frame (None: not one, or the end record)."""
    try:
        return decoded(line).name
    except ValueError:
        return None


def write(path: Path, lines: list[str]) -> Path:
    """The lines as a trace whose end-of-trace record counts them."""
    end = [i for i, line in enumerate(lines) if split(line)[2] & TYPE_MASK == _END_TYPE]
    if end:
        _, channel, can_id, _ = split(lines[end[0]])
        lines = [*lines[: end[0]], *lines[end[0] + 1 :]]
        count = struct.pack("<I", len(lines)).hex().upper()
        lines.append(f"{lines[-1].split(')')[0]}) {channel} {can_id:08X}#{count} R")
    path.write_text("\n".join(lines) + "\n")
    return path


class Tamperer:
    """Edits frames of one trace; ``seed`` is the run's (its deployment key)."""

    def __init__(self, lines: list[str], seed: int | None, auth: bool) -> None:
        self.lines = lines
        self.keys = Keys(deployment_key(seed)) if auth else None

    def edit(self, index: int, change: Change | None = None, sender: int | None = None) -> str:
        """Line ``index`` with its signals changed by ``change`` (on the wire's names)
        and, if given, another sender; its MAC made good again in an --auth run."""
        line = self.lines[index]
        frame = decoded(line)
        signals = dict(frame.signals)
        new = dict(signals) if change is None else change(dict(signals))
        who = frame.sender if sender is None else sender
        plain = plain_of().get(frame.name)
        if plain is not None and self.keys is not None:
            new = self._remac(index, secured_forms()[plain], frame.sender, signals, who, new)
        encoded = _CODEC.encode(frame.name, who, **new)
        return joined(line, encoded.can_id, encoded.data)

    def _remac(self, index, form, sender, old, who, new):
        for freshness, asker in self._freshness(index, form):
            values = _covered(form, old, asker)
            if self.keys.mac(form, sender, values, freshness) == old[MAC]:
                return {**new, MAC: self.keys.mac(form, who, _covered(form, new, asker), freshness)}
        raise AssertionError(f"line {index}: no freshness value makes its MAC")

    def _freshness(self, index: int, form):
        """(freshness, asker) values the frame's MAC may be over: its sender's clock (a
        request), or an earlier request of the kind it answers."""
        stamp = split(self.lines[index])[0]
        if form.answers is None:
            low = decoded(self.lines[index]).signals[FRESH]
            yield restore(low, form.fresh_bits, round(stamp * 1000)), UGV_ID
            return
        asked = secured_forms()[form.answers]
        for line in reversed(self.lines[:index]):
            if name_of(line) != asked.name:
                continue
            request = decoded(line)
            when = round(split(line)[0] * 1000)
            yield restore(request.signals[FRESH], asked.fresh_bits, when), request.sender


def _covered(form, signals: dict[str, int], asker: int) -> tuple[int, ...]:
    full = {**signals, **dict.fromkeys(form.to_asker, asker & SENDER_MASK)}
    return tuple(full[name] for name in form.covered)
