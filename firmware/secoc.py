"""Authenticated frames in the style of AUTOSAR SecOC: a truncated MAC and a freshness
value inside the 8-byte frame.

Keys are provisioned per deployment: every legitimate device holds the deployment's
master key and derives each sender's key from it (HMAC-SHA256 here; a microcontroller
port would use its AES-CMAC peripheral the same way). A device without the master key
cannot make a frame that verifies.
"""

from __future__ import annotations

import hashlib
import hmac

TICK_MS = 8  # LEVEL_AUTH freshness: a 16-bit time base in 8 ms ticks
WINDOW_TICKS = 64  # accepted age of a frame: 512 ms
SKEW_TICKS = 4  # accepted clock skew ahead of the receiver


class Authenticator:
    """MACs and freshness checks for one device."""

    def __init__(self, master_key: bytes) -> None:
        if len(master_key) < 16:
            raise ValueError("the deployment key must be at least 16 bytes")
        self._master = master_key
        self._keys: dict[int, bytes] = {}
        self._last: dict[int, tuple[int, int]] = {}  # sender -> (freshness, payload)

    def _key(self, sender: int) -> bytes:
        key = self._keys.get(sender)
        if key is None:
            key = hmac.new(self._master, b"node:%d" % sender, hashlib.sha256).digest()[:16]
            self._keys[sender] = key
        return key

    def mac(self, name: str, sender: int, values: tuple[int, ...], bits: int) -> int:
        """The MAC of a message's other signals, truncated to ``bits``."""
        text = f"{name}|{sender}|{','.join(map(str, values))}".encode()
        digest = hmac.new(self._key(sender), text, hashlib.sha256).digest()
        return int(digest[:8].hex(), 16) >> (64 - bits)

    def verify(self, name: str, sender: int, values: tuple[int, ...], mac: int, bits: int) -> bool:
        """True if ``mac`` is right for the sender's key."""
        return hmac.compare_digest(f"{self.mac(name, sender, values, bits):016x}", f"{mac:016x}")

    @staticmethod
    def freshness(now_ms: int) -> int:
        """The sender's freshness value: its clock in ticks, 16 bits."""
        return (now_ms // TICK_MS) & 0xFFFF

    def fresh(self, sender: int, freshness: int, payload: int, now_ms: int) -> str | None:
        """None if a time-based freshness value is acceptable now (and newer than the
        sender's last), else why not: "stale" (too old or replayed) or "future"."""
        age = ((now_ms // TICK_MS) - freshness) & 0xFFFF
        if age > 0x8000:
            if 0x10000 - age > SKEW_TICKS:
                return "future"
        elif age > WINDOW_TICKS:
            return "stale"
        last = self._last.get(sender)
        if last is not None:
            step = (freshness - last[0]) & 0xFFFF
            if step >= 0x8000 or (step == 0 and payload == last[1]):
                return "stale"
        self._last[sender] = (freshness, payload)
        return None
