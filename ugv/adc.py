"""The listener ADC: its transfer function, shared by the plant and the controller.

The plant quantizes field values into codes (``to_code``); the controller, which
knows its own ADC's calibration but nothing of geometry, turns codes back into field
values (``from_code``). Codes are what travels in ``ADC_SAMPLE`` frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TRANSFERS = ("log", "linear")


@dataclass(frozen=True)
class AdcSpec:
    """Resolution, full scale and transfer of one listener channel.

    ``linear``: code proportional to the field, 0..full_scale.
    ``log`` (an RSSI detector): code proportional to dB over ``dynamic_range_db``
    below full scale. ``noise_lsb`` is the standard deviation of the additive noise,
    in codes, that the plant adds before quantization.
    """

    bits: int = 12
    transfer: str = "log"
    full_scale: float = 1.0
    dynamic_range_db: float = 60.0
    noise_lsb: float = 0.0

    def __post_init__(self) -> None:
        if not 4 <= self.bits <= 16:
            raise ValueError(f"ADC resolution must be 4..16 bits, got {self.bits}")
        if self.transfer not in TRANSFERS:
            raise ValueError(f"ADC transfer must be one of {', '.join(TRANSFERS)}")
        if not (self.full_scale > 0 and math.isfinite(self.full_scale)):
            raise ValueError(f"ADC full scale must be positive, got {self.full_scale}")
        if not (self.dynamic_range_db > 0 and math.isfinite(self.dynamic_range_db)):
            raise ValueError("ADC dynamic range must be a positive number of dB")
        if not (self.noise_lsb >= 0 and math.isfinite(self.noise_lsb)):
            raise ValueError("ADC noise must be a non-negative number of LSB")

    @property
    def max_code(self) -> int:
        """The saturated code."""
        return (1 << self.bits) - 1

    @property
    def floor(self) -> float:
        """The smallest field value above code 0."""
        if self.transfer == "linear":
            return self.full_scale / self.max_code
        return self.full_scale * 10.0 ** (-self.dynamic_range_db / 10.0)

    def ideal_code(self, value: float) -> float:
        """The unquantized code of a field value (may lie outside 0..max_code)."""
        if self.transfer == "linear":
            return value / self.full_scale * self.max_code
        if value <= 0.0:
            return -math.inf
        db_below = 10.0 * math.log10(value / self.full_scale)
        return (1.0 + db_below / self.dynamic_range_db) * self.max_code

    def to_code(self, value: float, noise: float = 0.0) -> int:
        """Quantize: add ``noise`` codes, round, clip (saturate) to 0..max_code."""
        ideal = self.ideal_code(value) + noise
        if ideal != ideal or ideal <= 0.0:  # NaN or below range
            return 0
        return min(self.max_code, math.floor(ideal + 0.5))

    def from_code(self, code: int) -> float:
        """The field value a code stands for.

        Code 0 means "at or below the floor" and reads as half the floor; the
        saturated code reads as full scale. Never zero, never infinite.
        """
        code = min(max(int(code), 0), self.max_code)
        if code == 0:
            return self.floor / 2.0
        if self.transfer == "linear":
            return self.full_scale * code / self.max_code
        db_below = (code / self.max_code - 1.0) * self.dynamic_range_db
        return self.full_scale * 10.0 ** (db_below / 10.0)

    def saturated(self, code: int) -> bool:
        """True for the top code."""
        return code >= self.max_code
