"""The listener ADC: its transfer function, shared by the plant and the controller.

The plant quantizes field values into codes (``to_code``); the controller, which
knows its own ADC's calibration but nothing of geometry, turns codes back into field
values (``from_code``). Codes are what travels in ``ADC_SAMPLE`` frames, packed as the
DBC lays them out (``sample_frames``, ``sample_rows``): a set of 9 listeners on three
channels, 27 codes of 12 bits, fills 7 frames instead of one frame per listener, so the
UGV channel of the default mission fits under half of 125 kbit/s. The layout is the
DBC's, read when first needed (not on import: the command line's help reads this module).
"""

from __future__ import annotations

import math
import numbers
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache

from wsan_nav.dbc.protocol import adc_code_signals, frequency_set, ugv_ids

TRANSFERS = ("log", "linear")

#: The magnitudes a length, amplitude or full scale may have: the squares, products
#: and reciprocals of two of them are still normal floats (no overflow to infinity,
#: no underflow to zero), which is what the geometry and Eq. 3 compute with.
TINY = math.sqrt(sys.float_info.min)
HUGE = math.sqrt(sys.float_info.max)


class ParamError(ValueError):
    """A parameter outside its domain.

    ``name`` is the parameter's own name (``rho``, ``adc.noise_lsb``): the command
    line turns it into its option, a mission file into its key, so that each error
    names what to fix. Every parameter check of the ADC, the physics, the deployment
    and the UGV raises it.
    """

    def __init__(self, name: str, problem: str) -> None:
        super().__init__(f"{name} {problem}")
        self.name, self.problem = name, problem

    def within(self, prefix: str) -> ParamError:
        """The same error, for a parameter nested in ``prefix`` (``adc.bits``)."""
        return ParamError(f"{prefix}.{self.name}", self.problem)


def _is_number(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def check_int(name: str, value: object, low: int, high: int) -> int:
    """An integer (not a bool, not a float) in ``low..high``."""
    if not (
        isinstance(value, numbers.Integral) and not isinstance(value, bool) and low <= value <= high
    ):
        raise ParamError(name, f"must be an integer in {low}..{high}, got {value!r}")
    return int(value)


def check_magnitude(name: str, value: object, zero: bool = False) -> float:
    """A positive real number between ``TINY`` and ``HUGE`` (or 0 when ``zero``)."""
    if _is_number(value) and (TINY <= value <= HUGE or (zero and value == 0)):
        return float(value)
    kind = "zero or a positive" if zero else "a positive"
    raise ParamError(name, f"must be {kind} number in [{TINY:.3g}, {HUGE:.3g}], got {value!r}")


def check_finite(name: str, value: object, low: float = -HUGE, high: float = HUGE) -> float:
    """A real number in ``[low, high]`` (never NaN or an infinity)."""
    if _is_number(value) and low <= value <= high:
        return float(value)
    raise ParamError(name, f"must be a number in [{low:.6g}, {high:.6g}], got {value!r}")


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
        _, code_bits = adc_code_signals()  # what an ADC_SAMPLE code carries
        check_int("bits", self.bits, 4, code_bits)
        if self.transfer not in TRANSFERS:
            raise ParamError("transfer", f"must be one of {', '.join(TRANSFERS)}")
        check_magnitude("full_scale", self.full_scale)
        check_magnitude("dynamic_range_db", self.dynamic_range_db)
        check_magnitude("noise_lsb", self.noise_lsb, zero=True)
        if not TINY <= self.floor:  # the controller divides by readings (Eq. 3)
            blame = "dynamic_range_db" if self.transfer == "log" else "full_scale"
            raise ParamError(
                blame,
                f"puts the smallest reading at {self.floor:.3g}, below {TINY:.3g} "
                f"(full scale {self.full_scale:g}, {self.dynamic_range_db:g} dB, {self.bits} bits)",
            )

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
        if not ideal > 0.0:  # NaN or below range
            return 0
        if ideal >= self.max_code:  # saturated, infinity included
            return self.max_code
        return math.floor(ideal + 0.5)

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


@cache
def _channels() -> int:
    """A listener's channels: one per frequency of a triplet (the DBC's)."""
    return len(frequency_set(ugv_ids()[0]))


def frames_per_set(listeners: int) -> int:
    """How many ``ADC_SAMPLE`` frames one sample set of ``listeners`` + 1 listeners takes."""
    signals, _ = adc_code_signals()
    return -(-(listeners + 1) * _channels() // len(signals))


def sample_frames(seq: int, rows: Sequence[Sequence[int]], number: int = 0) -> list[dict[str, int]]:
    """The signals of each ``ADC_SAMPLE`` frame of one sample set, the ``number``-th
    published: the codes listener by listener (row ``j`` holds listener ``j``'s
    channels), as many as the frame has code signals, numbered by ``Part``; the slots
    after the last code are 0; ``Set`` is ``number`` mod 4, to tell consecutive sets apart."""
    signals, _ = adc_code_signals()
    flat = [code for row in rows for code in row]
    width = len(signals)
    flat += [0] * (-len(flat) % width)
    return [
        {
            "Seq": seq,
            "Part": start // width,
            "Set": number % 4,
            **dict(zip(signals, flat[start : start + width], strict=True)),
        }
        for start in range(0, len(flat), width)
    ]


def sample_rows(parts: Mapping[int, Mapping[str, int]], listeners: int) -> list[tuple[int, ...]]:
    """The codes of a complete sample set, one row per listener, from its frames' signals
    by ``Part`` (the inverse of ``sample_frames``)."""
    signals, _ = adc_code_signals()
    flat = [parts[part][name] for part in range(frames_per_set(listeners)) for name in signals]
    channels = _channels()
    return [tuple(flat[j * channels : (j + 1) * channels]) for j in range(listeners + 1)]
