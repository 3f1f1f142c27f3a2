"""The UGV steered by what its listeners read, computed here from the ``ADC_SAMPLE``
codes of the trace: with the paper's step, each ``MOVE_CMD`` goes toward the listener
that Eq. 3 puts lowest, and each phase that ended at a minimum ended with the centre
lowest; with the adaptive step, each move is Newton's step to the minimum of the
quadratic that least squares fit to the listeners' potentials (numpy's, not the
controller's Fourier closed form), and a minimum is where that step is shorter than the
tolerance.

Which sample set the controller used is not in the trace (its deliveries take 1..10
ms), but all sets published between the triplet's announcement (or the previous move)
and the decision are candidates; where they all point the same way, the decision must
too. With ADC noise the sets differ and nothing is claimed.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from wsan_nav.dbc.protocol import adc_code_signals, choices
from wsan_nav.tools.trace.records import Record
from wsan_nav.tools.trace.verify.checks import SKIP, Check, check
from wsan_nav.tools.trace.verify.navigation import (
    F1,
    F2,
    F3,
    Navigation,
    Phase,
    listener_of,
    members_of,
)
from wsan_nav.ugv.adc import AdcSpec

_MINIMUM = choices("UGV_OFF", "Reason")["MINIMUM"]
_CODES, _ = adc_code_signals()
_CHANNELS = 3  # a listener reads A's, B's and C's frequency
_CHANNEL = {F1: 0, F2: 1, F3: 2}  # the ADC channel of each of the UGV's frequencies


def steering(nav: Navigation) -> Check:
    """Moves and minima against the listeners' readings."""
    adc = AdcSpec(**nav.params["adc"])
    if adc.noise_lsb:
        return Check("steered by the listeners", SKIP, "ADC noise: sample sets differ")
    listeners = int(nav.params["listeners"])
    sets = _sample_sets(nav.records, listeners)
    stepping = nav.params.get("stepping", "fixed")  # a known one (unknown_modes)
    decide = _adaptive(nav, adc) if stepping == "adaptive" else _fixed(adc)
    bad, checked = [], 0
    ordered = nav.scenario.mode.delay_ms is not None  # one emulated clock for every channel
    for phase, decisions in _decisions(nav):
        channels = tuple(_CHANNEL[f] for f in members_of(nav, phase).values())
        for since, seq, decision in decisions:
            wanted = {
                decide(codes, channels)
                for first, last, codes in sets.get(seq, ())
                if since < first and last < decision.line
            }
            if not wanted:  # the controller decides on a complete set taken after its move
                if ordered:  # (on the wall clock the channels' taps may lag each other)
                    bad.append(f"line {decision.line}: {decision.name} without a sample set")
                continue
            if len(wanted) != 1 or None in wanted:
                continue  # sets that disagree (actuators switching), a close call
            checked += 1
            (expected,) = wanted
            got = _decision(decision, nav.params.get("stepping"), listeners)
            if not _agrees(got, expected):
                bad.append(f"line {decision.line}: {decision.name} {got}, listeners say {expected}")
    return check("steered by the listeners", bad, f"{checked} decisions follow the readings")


def _decision(record: Record, stepping: str | None, listeners: int):
    """What the UGV decided: 0 (a minimum), the listener it stepped toward (the paper's
    step), or its move (heading, distance)."""
    if record.name != "MOVE_CMD":
        return 0
    if stepping == "adaptive":
        return record.signals["Heading"], record.signals["Distance"]
    return listener_of(record.signals["Heading"], listeners)


def _agrees(got, expected) -> bool:
    """Equal, a move's heading and distance within one unit (rounding of floats that two
    ways of fitting compute a little differently)."""
    if isinstance(got, tuple) and isinstance(expected, tuple):
        turn = 1 << 16
        heading = min((got[0] - expected[0]) % turn, (expected[0] - got[0]) % turn)
        return heading <= 1 and abs(got[1] - expected[1]) <= 1
    return got == expected


def _fixed(adc: AdcSpec):
    def decide(codes, channels):
        return _lowest(codes, channels, adc)

    return decide


def _adaptive(nav: Navigation, adc: AdcSpec):
    """The adaptive step's decision from one sample set: where readings of zero leave
    no bowl to fit, the paper's rule; else 0 (a minimum) or (heading, distance)."""
    params = nav.params
    rho, step, tolerance = float(params["rho"]), float(params["step"]), float(params["tolerance"])
    longest = round(float(params.get("controller", {}).get("max_step", 8.0)) * 1024)

    def paper(codes, channels):  # where no bowl is fitted: the paper's step, as a move
        lowest = _lowest(codes, channels, adc)
        return 0 if lowest == 0 else (round((lowest - 1) * (1 << 16) / (len(codes) - 1)), 1024)

    def decide(codes, channels):
        if any(row[k] == 0 for row in codes for k in channels):
            return paper(codes, channels)
        potentials = [sum(1.0 / adc.from_code(row[k]) for k in channels) for row in codes]
        newton = _fitted_newton(potentials)
        if newton is None:
            return paper(codes, channels)
        length = float(np.hypot(*newton)) * rho
        if abs(length - tolerance) <= 1e-6 * tolerance:
            return None  # a close call: the two fits may round it either way
        if length <= tolerance:
            return 0
        distance = min(longest, round(length / step * 1024))
        if distance < 1:
            return 0  # shorter than the drive can go: the UGV stands at the minimum
        heading = round(math.atan2(newton[1], newton[0]) / (2 * math.pi) * (1 << 16)) % (1 << 16)
        return heading, distance

    return decide


def _fitted_newton(potentials: list[float]):
    """Newton's step (in ring radii) to the minimum of the least-squares quadratic
    through the centre and the ring, isotropic for fewer than 5 ring listeners; None if
    it is not a bowl."""
    n = len(potentials) - 1
    angles = 2 * np.pi * np.arange(n) / n
    x = np.concatenate(([0.0], np.cos(angles)))
    y = np.concatenate(([0.0], np.sin(angles)))
    if n >= 5:
        design = np.column_stack((np.ones_like(x), x, y, x * x / 2, x * y, y * y / 2))
        c, gx, gy, hxx, hxy, hyy = np.linalg.lstsq(design, potentials, rcond=None)[0]
    else:
        design = np.column_stack((np.ones_like(x), x, y, (x * x + y * y) / 2))
        c, gx, gy, hxx = np.linalg.lstsq(design, potentials, rcond=None)[0]
        hyy, hxy = hxx, 0.0
    hessian = np.array([[hxx, hxy], [hxy, hyy]])
    if not (hxx > 0 and np.linalg.det(hessian) > 0):
        return None
    return -np.linalg.solve(hessian, [gx, gy])


def _sample_sets(records: list[Record], listeners: int) -> dict[int, list]:
    """Complete sample sets by Seq: (first line, last line, codes per listener).

    A set is a run of ADC frames with one ``Seq`` and ``Set`` (one sender's frames keep
    their order on its bus), unpacked here as the DBC's comment lays a set out, not
    with the ADC's own code: ``Code1``.. of Part 0, 1, ... in turn, listener by listener."""
    frames = math.ceil(_CHANNELS * (listeners + 1) / len(_CODES))
    runs: list[tuple[tuple[int, int], dict[int, Record]]] = []
    for record in records:
        if record.name == "ADC_SAMPLE":
            key = (record.signals["Seq"], record.signals["Set"])
            if not runs or runs[-1][0] != key or record.signals["Part"] in runs[-1][1]:
                runs.append((key, {}))
            runs[-1][1][record.signals["Part"]] = record
    sets: dict[int, list] = defaultdict(list)
    for (seq, _), found in runs:
        if all(part in found for part in range(frames)):
            flat = [found[part].signals[name] for part in range(frames) for name in _CODES]
            rows = [flat[j * _CHANNELS : (j + 1) * _CHANNELS] for j in range(listeners + 1)]
            lines = [record.line for record in found.values()]
            sets[seq].append((min(lines), max(lines), rows))
    return sets


def _decisions(nav: Navigation) -> list[tuple[Phase, list[tuple[int, int, Record]]]]:
    """Per phase with a triplet: each decision (a MOVE_CMD, or the UGV_OFF of a minimum),
    the line after which the sets it may have used were published, and their Seq."""
    moves = [r for r in nav.records if r.name == "MOVE_CMD"]
    spans, done = [], 0
    for phase in nav.phases:
        announced = [r.ids[0] for r in phase.rounds if r.ids]
        if not announced or phase.triplet is None:
            continue
        end = phase.offs[0].line if phase.offs else float("inf")
        decisions, since = [], announced[0].line
        while done < len(moves) and moves[done].line < end:
            if moves[done].line > since:
                decisions.append((since, done % 256, moves[done]))
                since = moves[done].line
            done += 1
        if phase.offs and phase.offs[0].signals["Reason"] == _MINIMUM:
            decisions.append((since, done % 256, phase.offs[0].record))
        spans.append((phase, decisions))
    return spans


def _lowest(codes: list, channels: tuple[int, ...], adc: AdcSpec) -> int:
    """Eq. 3 at every listener (the sum over active frequencies of 1/U_jk) and Eq. 4:
    the lowest listener, ties to the lower index (0: the centre, a minimum)."""
    potentials = [sum(1.0 / adc.from_code(row[k]) for k in channels) for row in codes]
    return min(range(len(potentials)), key=lambda j: (potentials[j], j))
