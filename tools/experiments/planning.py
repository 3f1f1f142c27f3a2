"""What every experiment's plan shares: the paper's field, and the checks of a plan's
values (each a ValueError whose message starts with the parameter's name, which is
the option's: ``wsan sweep`` puts ``--`` before it)."""

from __future__ import annotations

import argparse
import math
import statistics
from collections.abc import Callable, Iterable

from wsan_nav.ugv.plant.limits import MAX_SEED

NODES, WIDTH, HEIGHT = 400, 800.0, 600.0  # the paper's field
FIGURE_DENSITIES = (6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.0, 22.0, 24.0)  # Figs. 4 and 5
MAX_RUNS = 1_000_000  # trials a sweep plans at once


def g(value: float) -> str:
    """A number as short as ``:g`` writes it, unless that would merge two values
    (a trial's key must name it exactly)."""
    short = f"{value:g}"
    return short if float(short) == value else repr(value)


def numbers(
    name: str, values: Iterable[float], valid: Callable[[float], bool], what: str
) -> list[float]:
    """Distinct values, sorted; a NaN or an infinity never passes."""
    values = [float(value) + 0.0 for value in values]  # -0.0 is 0.0: one trial, one key
    bad = [value for value in values if not (math.isfinite(value) and valid(value))]
    if not values or bad:
        raise ValueError(f"{name} must be {what}, got {listed(bad or values)}")
    return sorted(set(values))


def choices(name: str, values: Iterable[str], allowed: tuple[str, ...]) -> list[str]:
    """Distinct values, in the order given."""
    values = list(dict.fromkeys(values))
    bad = [repr(value) for value in values if value not in allowed]
    if not values or bad:
        raise ValueError(f"{name}: unknown {listed(bad)}: choose from {listed(allowed)}")
    return values


def field_densities(densities: Iterable[float]) -> list[float]:
    """Densities the paper's field can have (checked as a run would check them)."""
    from wsan_nav.ugv.plant.deployment import resolve_rc

    densities = numbers("densities", densities, lambda d: d > 0, "finite and > 0")
    for density in densities:
        try:
            resolve_rc(NODES, WIDTH, HEIGHT, None, density)
        except ValueError as error:
            raise ValueError(f"densities: {error}") from None
    return densities


def seeds(trials: int, seed: int) -> range:
    """The seeds of ``trials`` trials from ``seed`` on."""
    if trials < 1:
        raise ValueError(f"trials must be at least 1, got {trials}")
    if not 0 <= seed <= MAX_SEED - trials + 1:
        raise ValueError(f"seed: seeds {seed}..{seed + trials - 1} must lie in 0..{MAX_SEED}")
    return range(seed, seed + trials)


def fits(runs: int, trials: int) -> None:
    """A plan small enough to hold in memory (and to finish)."""
    if runs > MAX_RUNS:
        raise ValueError(f"trials: {trials} per point make {runs:,} runs, over {MAX_RUNS:,}")


def mean_ci(values: Iterable[float], confidence: float = 0.95) -> tuple[float, float, float]:
    """The mean of independent trials and its ``confidence`` interval from Student's t
    (the trials' spread, not the model's: ``nan`` bounds for a single trial)."""
    values = [float(value) for value in values]
    mean = statistics.fmean(values)
    if len(values) < 2:
        return mean, math.nan, math.nan
    half = t_quantile(confidence, len(values) - 1) * statistics.stdev(values, mean)
    half /= math.sqrt(len(values))
    return mean, mean - half, mean + half


def wilson(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float, float]:
    """A proportion and its Wilson score interval: honest at 0 and 1, where the normal
    interval collapses. The bounds are clamped to the proportion and to [0, 1]: in
    floating point the closed form misses them by an ulp (at 10 of 10, an upper bound of
    0.9999999999999999, a negative error bar that matplotlib refuses)."""
    if not (trials >= 1 and 0 <= successes <= trials):
        raise ValueError(f"successes must be in 0..trials, trials >= 1, got {successes}, {trials}")
    z = statistics.NormalDist().inv_cdf((1 + confidence) / 2)
    rate, spread = successes / trials, z * z / trials
    centre = (rate + spread / 2) / (1 + spread)
    half = z * math.sqrt(rate * (1 - rate) / trials + spread / (4 * trials)) / (1 + spread)
    return rate, min(rate, max(0.0, centre - half)), max(rate, min(1.0, centre + half))


def t_quantile(confidence: float, df: int) -> float:
    """The t with P(|T| <= t) = ``confidence`` for Student's T of ``df`` degrees of
    freedom: bisection on the closed form of that probability (Abramowitz and Stegun
    26.7.3-4), to 1e-9 (no scipy for one number)."""
    if not (0.0 < confidence < 1.0 and df >= 1):
        raise ValueError(f"confidence must be in (0, 1) and df >= 1, got {confidence}, {df}")
    low, high = 0.0, 1.0
    while _t_central(high, df) < confidence:
        high *= 2.0
    while high - low > 1e-9:
        middle = (low + high) / 2.0
        low, high = (middle, high) if _t_central(middle, df) < confidence else (low, middle)
    return (low + high) / 2.0


def _t_central(t: float, df: int) -> float:
    """P(|T| <= t) for Student's T of ``df`` degrees of freedom."""
    theta = math.atan(t / math.sqrt(df))
    cos2, term, total = math.cos(theta) ** 2, 1.0, 1.0
    for k in range(2 if df % 2 else 1, df - 1, 2):  # odd df: 2/3 c^2, 2*4/(3*5) c^4 ...
        term *= cos2 * k / (k + 1)
        total += term
    if df % 2 == 0:
        return math.sin(theta) * total
    if df == 1:
        return 2.0 * theta / math.pi
    return 2.0 / math.pi * (theta + math.sin(theta) * math.cos(theta) * total)


def listed(values: Iterable) -> str:
    return ",".join(str(value) for value in values) or "nothing"


def number(value: str) -> float | None:
    """A CSV cell as a number (None for an empty or None cell)."""
    return None if value in ("", "None") else float(value)


def floats(text: str) -> tuple[float, ...]:
    """An option's comma-separated numbers (argparse type)."""
    try:
        return tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like 4,6,8, got {text!r}") from None


def ints(text: str) -> tuple[int, ...]:
    """An option's comma-separated integers (argparse type)."""
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers like 4,8,16, got {text!r}") from None


def words(text: str) -> tuple[str, ...]:
    """An option's comma-separated words (argparse type)."""
    return tuple(text.split(","))
