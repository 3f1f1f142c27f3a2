"""Authenticated frames in the manner of AUTOSAR SecOC: a link layer between the
codec and the handlers, so that handlers see every frame by its plain meaning.

Every message that crosses the radio has a secured form in ``dbc/wsan.dbc`` (its
attribute ``SecOCPlain``): the plain signals, the low bits of a freshness value and a
truncated MAC, within 8 bytes. The widths are the DBC's signal lengths.

- **Keys.** Provisioned per deployment: every legitimate device holds the deployment's
  master key and derives each sender's key from it (HMAC-SHA256 here; a microcontroller
  port would use its AES-CMAC peripheral the same way). A device without the master key
  cannot make a frame that verifies.
- **Freshness.** One time base for the whole network, in ms: a sender's freshness
  value is its clock, made unique per frame (never below the last one + 1); the low
  bits travel and a receiver restores the rest from its own clock. A frame is accepted
  from ``WINDOW_MS`` old to ``SKEW_MS`` ahead, and each value once per sender (a
  sliding replay window, as IPsec's, tolerates reordering of up to ``REPLAY_SPAN`` ms).
- **Responses** (attribute ``SecOCAnswers``: LEVEL_REPLY, NB_REPLY, NB_IDS) carry no
  freshness of their own: their MAC covers the freshness value of the request they
  answer, which the requester knows, so a recorded response answers nothing later. A
  response to a UGV does not carry its ``Dest``; the MAC covers it, so with two UGVs
  one cannot take the other's answers for its own.

A frame addressed (``Dest``) to another device is passed up unverified: its handler
ignores it, and a receiver need not spend a MAC on it.
"""

from __future__ import annotations

import hashlib
import hmac
from collections import deque
from collections.abc import Callable

from wsan_nav.dbc import NONE_ID
from wsan_nav.dbc.protocol import FRESH, MAC, SecuredForm, plain_of, secured_forms
from wsan_nav.firmware.frames import Codec, Decoded, DropReason, FrameError
from wsan_nav.firmware.hal import Frame

WINDOW_MS = 400  # accepted age of a frame's freshness value
SKEW_MS = 100  # accepted lead: clocks apart, or a sender ahead after a burst
REPLAY_SPAN = 128  # freshness values remembered below a sender's newest
CHALLENGES = 4  # a requester accepts answers to its last this many requests of a kind
_FRESHNESS_MASK = 0xFFFFFFFF


class Keys:
    """The deployment's master key and the per-sender keys derived from it."""

    def __init__(self, master_key: bytes) -> None:
        if len(master_key) < 16:
            raise ValueError("the deployment key must be at least 16 bytes")
        self._master = master_key
        self._keys: dict[int, bytes] = {}

    def mac(self, form: SecuredForm, sender: int, values: tuple[int, ...], freshness: int) -> int:
        """The MAC of a secured frame, truncated to the form's MAC width."""
        key = self._keys.get(sender)
        if key is None:
            key = hmac.new(self._master, b"node:%d" % sender, hashlib.sha256).digest()[:16]
            self._keys[sender] = key
        text = f"{form.name}|{sender}|{','.join(map(str, values))}|{freshness}".encode()
        digest = hmac.new(key, text, hashlib.sha256).digest()
        return int(digest[:8].hex(), 16) >> (64 - form.mac_bits)


def restore(low: int, bits: int, now_ms: int) -> int:
    """The full freshness value nearest ``now_ms`` whose low ``bits`` are ``low``."""
    span = 1 << bits
    base = now_ms - span // 2
    return base + ((low - base) % span)


def same_mac(one: int, other: int) -> bool:
    """Compare MACs in constant time."""
    return hmac.compare_digest(f"{one:016x}", f"{other:016x}")


def too_old_or_new(freshness: int, now_ms: int) -> DropReason | None:
    """Why a freshness value is outside the acceptance window now (None: inside)."""
    if freshness < now_ms - WINDOW_MS:
        return DropReason.STALE
    if freshness > now_ms + SKEW_MS:
        return DropReason.FUTURE
    return None


class ReplayWindow:
    """Freshness values accepted per sender: the newest and a bitmap below it."""

    def __init__(self) -> None:
        self._state: dict[int, tuple[int, int]] = {}  # sender -> (newest, bitmap)

    def accept(self, sender: int, freshness: int) -> bool:
        """Record ``freshness`` from ``sender``; False if it was seen or is too far back."""
        newest, bitmap = self._state.get(sender, (freshness - 1, 0))
        if freshness > newest:
            shift = freshness - newest
            bitmap = (
                ((bitmap << shift) | 1) & ((1 << REPLAY_SPAN) - 1) if shift < REPLAY_SPAN else 1
            )
            self._state[sender] = (freshness, bitmap)
            return True
        back = newest - freshness
        if back >= REPLAY_SPAN or bitmap >> back & 1:
            return False
        self._state[sender] = (newest, bitmap | 1 << back)
        return True


class SecuredLink:
    """The codec of one device in authenticated mode (same calls as ``Codec``)."""

    def __init__(
        self, codec: Codec, master_key: bytes, device_id: int, clock: Callable[[], int]
    ) -> None:
        self.codec, self.device_id, self._clock = codec, device_id, clock
        self.database = codec.database
        self._keys = Keys(master_key)
        self._forms = secured_forms()
        self._plain_of = plain_of()
        self._last = -1  # the last freshness value this device used
        self._replays = ReplayWindow()
        self._challenges: dict[tuple[str, int], int] = {}  # (request, requester) -> value
        self._issued: dict[str, deque[int]] = {}  # own requests' values, newest last

    def wire_name(self, name: str) -> str:
        """The name a message ``name`` goes out under (its secured form's, if any)."""
        form = self._forms.get(name)
        return name if form is None else form.name

    def frame_id(self, name: str, sender: int) -> int:
        return self.codec.frame_id(self.wire_name(name), sender)

    def encode(self, name: str, sender: int, **signals: int) -> Frame:
        """A plain message in its secured form (messages without one go out plain)."""
        form = self._forms.get(name)
        if form is None:
            return self.codec.encode(name, sender, **signals)
        values = tuple(signals[signal] for signal in form.covered)
        if form.answers is None:
            freshness = self._last = max(self._clock(), self._last + 1) & _FRESHNESS_MASK
            self._issued.setdefault(name, deque(maxlen=CHALLENGES)).append(freshness)
            secured = {FRESH: freshness & ((1 << form.fresh_bits) - 1)}
        else:
            freshness = self._challenges[(form.answers, signals["Dest"])]
            secured = {}
        secured[MAC] = self._keys.mac(form, sender, values, freshness)
        carried = {signal: signals[signal] for signal in form.carried}
        return self.codec.encode(form.name, sender, **carried, **secured)

    def decode(self, frame: Frame) -> Decoded:
        """The plain meaning of an authentic frame; ``FrameError`` for a plain radio
        frame (unauthenticated), a wrong MAC, or a stale, future or replayed one."""
        decoded = self.codec.decode(frame)
        plain = self._plain_of.get(decoded.name)
        if plain is None:
            if decoded.name in self._forms:
                raise FrameError(DropReason.UNAUTHENTICATED, f"plain {decoded.name}")
            return decoded  # a frame of the UGV's internal channel
        form = self._forms[plain]
        signals = {**dict(form.constants), **decoded.signals}
        asker = self.device_id if form.answers in self._issued else NONE_ID  # we asked?
        signals.update(dict.fromkeys(form.to_asker, asker))
        mac = signals.pop(MAC)
        low = signals.pop(FRESH, None)
        meaning = Decoded(plain, decoded.sender, signals)
        values = tuple(signals[signal] for signal in form.covered)
        if form.answers is not None:
            if signals.get("Dest", self.device_id) != self.device_id:
                return meaning  # another's answer: its MAC covers what only the asker knows
            self._check_answer(form, decoded.sender, values, mac)
            return meaning
        now = self._clock()
        freshness = restore(low, form.fresh_bits, now)
        if not same_mac(self._keys.mac(form, decoded.sender, values, freshness), mac):
            raise FrameError(DropReason.BAD_MAC, f"{form.name} from {decoded.sender}")
        late = too_old_or_new(freshness, now)
        if late is not None:
            raise FrameError(late, f"{form.name} freshness {freshness} at {now} ms")
        if not self._replays.accept(decoded.sender, freshness):
            raise FrameError(DropReason.REPLAYED, f"{form.name} freshness {freshness} again")
        self._challenges[(plain, decoded.sender)] = freshness
        return meaning

    def _check_answer(
        self, form: SecuredForm, sender: int, values: tuple[int, ...], mac: int
    ) -> None:
        """A response must answer one of this device's recent requests of its kind."""
        for freshness in reversed(self._issued.get(form.answers, ())):
            if same_mac(self._keys.mac(form, sender, values, freshness), mac):
                return
        raise FrameError(DropReason.BAD_MAC, f"{form.name} from {sender} answers no request")


def link(codec: Codec, master_key: bytes | None, device_id: int, clock: Callable[[], int]):
    """The device's codec: plain, or secured in authenticated mode."""
    return codec if master_key is None else SecuredLink(codec, master_key, device_id, clock)
