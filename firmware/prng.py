"""A 32-bit xorshift PRNG: the firmware's reproducible draws (ports to C as is).

Each purpose has its own stream (``TIES``, ``JITTER``), so that one feature's draws
never shift another's: the soft-state refresh jitter of hardened mode leaves the
tie-breaks of Algorithm 2 as the paper's mode draws them.
"""

from __future__ import annotations

_MASK = 0xFFFFFFFF
TIES = 0  # choosing B, A and C among equal levels
JITTER = 1  # hardened mode: when to refresh a level
TURNS = 2  # a UGV sharing the field: how long to wait for its turn


class XorShift32:
    """Marsaglia's xorshift32; never zero-state."""

    def __init__(self, seed: int) -> None:
        self.state = (seed & _MASK) or 0x9E3779B9
        for _ in range(4):  # spread nearby seeds apart
            self.next()

    def next(self) -> int:
        """The next 32-bit value."""
        x = self.state
        x ^= (x << 13) & _MASK
        x ^= x >> 17
        x ^= (x << 5) & _MASK
        self.state = x
        return x

    def below(self, bound: int) -> int:
        """A value in 0..bound-1."""
        return self.next() % bound

    def pick(self, items: list[int]) -> int:
        """One of ``items`` (which must not be empty)."""
        return items[self.below(len(items))]


def mix_seed(seed: int, device_id: int, purpose: int = TIES) -> int:
    """A per-device, per-purpose seed derived from the mission seed (FNV-1a over them;
    the tie-break stream's is that of seed and device alone, as before streams)."""
    h = 0x811C9DC5
    values = (seed & _MASK, device_id & _MASK) + ((purpose,) if purpose != TIES else ())
    for value in values:
        for shift in (0, 8, 16, 24):
            h ^= (value >> shift) & 0xFF
            h = (h * 0x01000193) & _MASK
    return h
