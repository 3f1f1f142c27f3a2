"""A 32-bit xorshift PRNG: the firmware's reproducible tie-breaker (ports to C as is)."""

from __future__ import annotations

_MASK = 0xFFFFFFFF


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


def mix_seed(seed: int, device_id: int) -> int:
    """A per-device seed derived from the mission seed (FNV-1a over both)."""
    h = 0x811C9DC5
    for value in (seed & _MASK, device_id & _MASK):
        for shift in (0, 8, 16, 24):
            h ^= (value >> shift) & 0xFF
            h = (h * 0x01000193) & _MASK
    return h
