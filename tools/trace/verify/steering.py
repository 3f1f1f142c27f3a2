"""The UGV steered by what its listeners read: each ``MOVE_CMD`` goes toward the
listener that Eq. 3 puts lowest, and each phase that ended at a minimum ended with the
centre lowest, computed here from the ``ADC_SAMPLE`` codes of the trace.

Which sample set the controller used is not in the trace (its deliveries take 1..10
ms), but all sets published between the triplet's announcement (or the previous move)
and the decision are candidates; where they all point the same way, the decision must
too. With ADC noise the sets differ and nothing is claimed.
"""

from __future__ import annotations

import math
from collections import defaultdict

from wsan_nav.dbc.protocol import adc_code_signals, choices
from wsan_nav.tools.trace.records import Record
from wsan_nav.tools.trace.verify.checks import SKIP, Check, check
from wsan_nav.tools.trace.verify.navigation import Navigation, Phase
from wsan_nav.ugv.adc import AdcSpec

_MINIMUM = choices("UGV_OFF", "Reason")["MINIMUM"]
_CODES, _ = adc_code_signals()
_CHANNELS = 3  # a listener reads A's, B's and C's frequency


def steering(nav: Navigation) -> Check:
    """Moves and minima against the listeners' readings."""
    adc = AdcSpec(**nav.params["adc"])
    if adc.noise_lsb:
        return Check("steered by the listeners", SKIP, "ADC noise: sample sets differ")
    sets = _sample_sets(nav.records, int(nav.params["listeners"]))
    bad, checked = [], 0
    for phase, decisions in _decisions(nav):
        channels = tuple(k for k, node in enumerate(phase.triplet) if node is not None)
        for since, seq, decision in decisions:
            best = {
                _lowest(codes, channels, adc)
                for first, last, codes in sets.get(seq, ())
                if since < first and last < decision.line
            }
            if len(best) != 1:
                continue  # no set, or sets that disagree (actuators switching)
            checked += 1
            (wanted,) = best
            got = decision.signals["Direction"] if decision.name == "MOVE_CMD" else 0
            if got != wanted:
                bad.append(f"line {decision.line}: {decision.name} {got}, listeners say {wanted}")
    return check("steered by the listeners", bad, f"{checked} decisions follow Eqs. 3 and 4")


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
