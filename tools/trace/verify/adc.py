"""The ADC front end's feed, checked as every device's frames are: ``ADC_SAMPLE`` frames
come from the ADC, in complete sets (the DBC's layout: ``Part`` 0.. in turn, slots past
the set's end 0), numbered by ``Set`` in turn and by ``Seq``, the moves the drive had
made (at most one more per set: the controller moves once per set it takes); the zero
and saturated readings the run counts lie within what the sets its decisions may have
taken hold; and, without ADC noise where the trace rebuilds the actuators exactly, every
code is the one the field equations give (Eqs. 1-2 and the ADC's transfer, computed
here from the scenario's geometry and parameters, not with the plant's code).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from wsan_nav.dbc import ADC_ID
from wsan_nav.dbc.protocol import adc_code_signals, choices
from wsan_nav.tools.trace.records import Record
from wsan_nav.tools.trace.verify.checks import FAIL, PASS, SKIP, UNCHECKED, Check, check, listing
from wsan_nav.tools.trace.verify.navigation import F1, F2, F3, RECOVERY, Navigation, members_of

_CODES, _ = adc_code_signals()
_CHANNELS = (F1, F2, F3)  # the UGV's listener channels, in the DBC's order (code i % 3)
_MINIMUM = choices("UGV_OFF", "Reason")["MINIMUM"]
_SETS, _SEQS = 4, 256  # Set and Seq count modulo these (their DBC widths: 2 and 8 bits)
READINGS = "ADC readings as counted"
_MIN_DISTANCE = 1e-6  # Eq. 1 at a listener on top of an actuator: the plant's floor


@dataclass(frozen=True)
class SampleSet:
    """One published set: its frames, and the codes listener by listener."""

    frames: list[Record]
    rows: list[list[int]] | None  # None: incomplete

    @property
    def seq(self) -> int:
        return self.frames[0].signals["Seq"]

    @property
    def number(self) -> int:
        return self.frames[0].signals["Set"]

    @property
    def first(self) -> int:
        return self.frames[0].line

    @property
    def last(self) -> int:
        return self.frames[-1].line


def frames_per_set(listeners: int) -> int:
    """Frames of a set of ``listeners`` + 1 listeners on three channels, four codes each."""
    return -(-len(_CHANNELS) * (listeners + 1) // len(_CODES))


def sample_sets(records: list[Record], listeners: int) -> list[SampleSet]:
    """The trace's sets in order: runs of ADC frames of one ``Seq`` and ``Set`` whose
    ``Part`` climbs (a set's frames keep their order on the UGV's bus)."""
    runs: list[list[Record]] = []
    for record in records:
        if record.name != "ADC_SAMPLE":
            continue
        key = (record.signals["Seq"], record.signals["Set"])
        last = runs[-1][-1] if runs else None
        if last is None or (last.signals["Seq"], last.signals["Set"]) != key or (
            record.signals["Part"] <= last.signals["Part"]
        ):
            runs.append([])
        runs[-1].append(record)
    count = frames_per_set(listeners)
    return [SampleSet(run, _rows(run, listeners) if len(run) == count else None) for run in runs]


def _rows(run: list[Record], listeners: int) -> list[list[int]]:
    flat = [code for record in run for code in (record.signals[name] for name in _CODES)]
    width = len(_CHANNELS)
    return [flat[j * width : (j + 1) * width] for j in range(listeners + 1)]


def checks(nav: Navigation) -> list[Check]:
    """The ADC's feed, the readings the run counts and the codes, from the trace's sample
    sets, read once."""
    sets = sample_sets(nav.records, int(nav.params["listeners"]))
    return [feed(nav, sets), readings(nav, sets), codes(nav, sets)]


def feed(nav: Navigation, sets: list[SampleSet]) -> Check:
    """The frames of the ADC's sets are the ADC's, and the sets are whole and in turn."""
    params, records = nav.params, nav.records
    listeners, bits = int(params["listeners"]), int(params["adc"]["bits"])
    bad = [
        f"line {r.line}: ADC_SAMPLE from sender {r.sender}, not the ADC's {ADC_ID}"
        for r in records
        if r.name == "ADC_SAMPLE" and r.sender != ADC_ID
    ]
    bad += _set_faults(sets, listeners, (1 << bits) - 1, _unsent_adc_frames(nav))
    bad += _sequence_faults(sets, records)
    return check(
        "ADC feed: sender, sets, sequence",
        bad,
        f"{len(sets)} sets of {frames_per_set(listeners)} frames from the ADC, in turn",
    )


def _unsent_adc_frames(nav: Navigation) -> int:
    """ADC frames the scenario says were sent but never got onto the bus (a bit-timed
    bus still busy when the run ended): only the last set may lack them."""
    bus = nav.scenario.document.get("bus", {})
    return sum(
        int(count)
        for report in bus.values()
        for by_name in report.get("unsent", {}).values()
        for name, count in by_name.items()
        if name == "ADC_SAMPLE"
    )


def _set_faults(sets: list[SampleSet], listeners: int, top: int, unsent: int) -> list[str]:
    bad, count = [], frames_per_set(listeners)
    used = len(_CHANNELS) * (listeners + 1)  # codes of a set; the slots after it are 0
    for index, one in enumerate(sets):
        where = f"line {one.first}: set {one.number}, Seq {one.seq}"
        parts = [r.signals["Part"] for r in one.frames]
        last = index == len(sets) - 1
        if parts != list(range(len(parts))) or (
            len(parts) != count and not (last and len(parts) + unsent == count)
        ):
            bad.append(f"{where}: parts {parts}, not 0..{count - 1}")
        if one.number != index % _SETS:
            bad.append(f"{where}: the {index + 1}th set published is numbered {one.number}")
        flat = [r.signals[name] for r in one.frames for name in _CODES]
        if any(code > top for code in flat):
            bad.append(f"{where}: a code above the ADC's {top}")
        if any(flat[used:]):
            bad.append(f"{where}: a slot past the set's {used} codes is not 0")
    return bad


def _sequence_faults(sets: list[SampleSet], records: list[Record]) -> list[str]:
    """``Seq`` is the drive's moves when the set was taken: 0 at first, at most one more
    from one set to the next, never more than the moves commanded before it, nor fewer
    than those commanded before the set before it (the drive had made each of them,
    or the controller would not have taken a set of that Seq and moved again)."""
    bad, moves, commanded = [], 0, {}
    for record in records:
        commanded[record.line] = moves
        moves += record.name == "MOVE_CMD"
    made, before = 0, 0
    for index, one in enumerate(sets):
        where = f"line {one.first}: Seq {one.seq}"
        step = (one.seq - made) % _SEQS
        if index == 0 and one.seq != 0:
            bad.append(f"{where}: the first set is taken after {one.seq} moves")
        elif index and step not in (0, 1):
            bad.append(f"{where} after Seq {made % _SEQS}: the drive moved {step} times")
        made += step if index else 0
        if made > commanded[one.first] or made < before - 1:
            bad.append(f"{where}: {made} moves made, {commanded[one.first]} commanded")
        before = commanded[one.first]
    return bad


def readings(nav: Navigation, sets: list[SampleSet]) -> Check:
    """The run's count of zero and saturated readings (the controller counts the codes
    of its active channels in each set it decides on) is one the trace allows: the sum,
    over its decisions, of what the sets it may have taken hold. Where one set per
    decision is possible (``_last_set_decides``), the count is exact; otherwise it is
    only bounded, and so not checked in full."""
    summary, top = nav.summary, (1 << int(nav.params["adc"]["bits"])) - 1
    if "zero_readings" not in summary or "saturated_readings" not in summary:
        return Check(READINGS, SKIP, "the scenario does not count them")
    low, high = [0, 0], [0, 0]
    listeners, last_only = int(nav.params["listeners"]), _last_set_decides(nav)
    for channels, candidates, sure in _decisions(nav, sets):
        if sure and last_only:
            candidates = candidates[-1:]
        counts = [_counted(rows, channels, top) for rows in candidates]
        most = (listeners + 1) * len(channels)
        for k in range(2):
            values = [count[k] for count in counts] or [0, most]
            low[k] += min(values) if sure and counts else 0
            high[k] += max(values)
    bad = [
        f"{what} readings: the run says {summary[key]!r:.20}, the trace allows {lo}..{hi}"
        for what, key, lo, hi in (
            ("zero", "zero_readings", low[0], high[0]),
            ("saturated", "saturated_readings", low[1], high[1]),
        )
        if type(summary[key]) is not int or not lo <= summary[key] <= hi
    ]
    counted = f"{summary['zero_readings']} zero, {summary['saturated_readings']} saturated"
    if bad:
        return Check(READINGS, FAIL, listing(bad))
    if low != high:
        bounds = f"zero {low[0]}..{high[0]}, saturated {low[1]}..{high[1]}"
        return Check(READINGS, UNCHECKED, f"{counted}: the trace bounds them only ({bounds})")
    return Check(READINGS, PASS, counted)


def _last_set_decides(nav: Navigation) -> bool:
    """Whether a decision weighed the last set published before it: the controller
    decides as a set is delivered, and on the scheduler's clock, with deliveries shorter
    than the ADC's period, the next set is published only after that."""
    mode = nav.scenario.mode
    if not mode.bounded:
        return False
    return mode.delay_ms[1] + mode.late_ms < int(nav.params["adc_period_ms"])


def _counted(rows: list[list[int]], channels: tuple[int, ...], top: int) -> tuple[int, int]:
    codes = [row[k] for row in rows for k in channels]
    return sum(code == 0 for code in codes), sum(code == top for code in codes)


def _decisions(
    nav: Navigation, sets: list[SampleSet]
) -> Iterator[tuple[tuple[int, ...], list, bool]]:
    """Per decision the controller made on a set: its active channels, the complete sets
    it may have taken (published after the phase's triplet or its previous move, before
    the decision, of its Seq), and whether it surely took one (a move, a minimum, the
    step limit, the oscillation guard; a recovery may come without one)."""
    sets = [s for s in sets if s.rows is not None]
    moves = [r for r in nav.records if r.name == "MOVE_CMD"]
    done = 0
    for phase in nav.phases:
        announced = [r.ids[0] for r in phase.rounds if r.ids]
        if not announced or phase.triplet is None:
            continue
        channels = tuple(_CHANNELS.index(f) for f in members_of(nav, phase).values())
        end = phase.offs[0].line if phase.offs else math.inf
        since = announced[0].line
        while done < len(moves) and moves[done].line < end:
            if moves[done].line > since:
                yield channels, _taken(sets, since, moves[done].line, done), True
                since = moves[done].line
            done += 1
        if phase.offs:
            sure = phase.offs[0].signals["Reason"] != RECOVERY
            yield channels, _taken(sets, since, phase.offs[0].line, done), sure


def _taken(sets: list[SampleSet], since: int, before: int, moves: int) -> list:
    return [s.rows for s in sets if since < s.first and s.last < before and s.seq == moves % _SEQS]


def codes(nav: Navigation, sets: list[SampleSet]) -> Check:
    """Without noise, each channel's codes are the ADC's transfer of Eq. 1's field at the
    listeners, from one choice of actuators at its frequency: where the trace rebuilds
    the actuators exactly, those on when the set was taken (a switch within the delivery
    window before it either way); elsewhere any that a frame had switched on by then."""
    name = "ADC codes as the field gives them"
    params = nav.params
    if params["adc"].get("noise_lsb"):
        return Check(name, SKIP, "ADC noise: a code is not a function of the field")
    transfer = Transfer(**{k: params["adc"][k] for k in Transfer.KEYS})
    listeners = int(params["listeners"])
    commanded = _commanded(nav)
    bad, checked, open_sets = [], 0, 0
    for one in sets:
        if one.rows is None:
            continue
        choices = _choices(nav, one, commanded)
        wrong = [f"line {one.first}: Seq {one.seq}, a pose the path does not have"]
        for point in _poses(nav, one):
            spots = np.array(_listeners(point, listeners, float(params["rho"])))
            wrong = []
            for k, frequency in enumerate(_CHANNELS):
                fixed, maybe = choices(frequency, point)
                if len(maybe) > _MOST_UNDECIDED:
                    open_sets += 1
                    continue
                column = np.array([row[k] for row in one.rows])
                if not _explained(nav, transfer, spots, column, fixed, maybe):
                    wrong.append(f"line {one.first}: channel {k} codes {column.tolist()}")
            if not wrong:
                break
        bad += wrong
        checked += 1
    left = f", {open_sets} channels of them with too many actuators maybe on" * bool(open_sets)
    how = "rebuilt" if nav.actuators.exact else "any switched on by then"
    return check(name, bad, f"{checked} sets re-derived from Eq. 1 (actuators {how}){left}")


#: undecided actuators of one channel tried in every combination, at most (2^12 choices)
_MOST_UNDECIDED = 12


def _commanded(nav: Navigation) -> list[tuple[int, int, int]]:
    """(line, node, frequency) of every switch-on a frame may have made: the nodes an
    accepted NB_ACTUATE names, and each B a UGV_NB_ON named or that reported its triplet
    (its own, F2: B may switch it on as it picks A and C, before its NB_IDS is on the
    wire, which on a bit-timed bus may wait long)."""
    switched = []
    for event in nav.events:
        if not event.accepted:
            continue
        if event.name == "NB_ACTUATE":
            switched.append((event.line, event.signals["Dest"], event.signals["Frequency"]))
        elif event.name == "UGV_NB_ON":
            switched.append((event.line, event.signals["Dest"], F2))
        elif event.name == "NB_IDS" and not event.hostile:
            switched.append((event.line, event.sender, F2))
    return switched


def _choices(nav: Navigation, one: SampleSet, commanded):
    """For a set: frequency, point -> (actuators surely on, those maybe on) in reach."""
    reach = float(nav.params["ra"]) + float(nav.params["rho"])
    positions = nav.scenario.geometry.positions
    if nav.actuators.exact:
        at = one.frames[0].timestamp * 1000.0
        sure, unsure = _actuators_at(nav.actuators.log, at, nav.scenario.mode.delay_ms)
    else:
        sure, unsure = {}, {}
        for line, node, frequency in commanded:
            if line < one.last and 0 <= node < len(positions):
                unsure.setdefault(node, {None}).add(frequency)

    def choose(frequency: int, point) -> tuple[list[int], list[int]]:
        def near(node: int) -> bool:
            return math.dist(positions[node], point) <= reach * (1 + 1e-9)

        fixed = [n for n, f in sure.items() if f == frequency and n not in unsure and near(n)]
        maybe = [n for n, options in unsure.items() if frequency in options and near(n)]
        return fixed, maybe

    return choose


def _poses(nav: Navigation, one: SampleSet) -> list:
    """Where the UGV was when the set was taken: the pose its Seq counts the moves to
    (the plant reads the count and the pose together, ``Plant.sample``, also with a
    thread per device)."""
    made, path = _moves_made(nav, one), nav.pose.path
    if not 0 <= made < len(path):
        return []  # the path does not go there (path follows MOVE_CMD says why)
    return [path[made]]


def _moves_made(nav: Navigation, one: SampleSet) -> int:
    """The path index of a set: the moves commanded before it, less what its Seq says
    the drive had not made yet."""
    commanded = nav.pose.moves_at(one.first)
    return commanded - (commanded - one.seq) % _SEQS


def _actuators_at(log, at: float, window: tuple[int, int]):
    """(node -> frequency surely on, node -> frequencies it may have) at ``at`` ms, from
    the rebuilt switches (ms, node, frequency or None): one takes effect between its
    frame and the delivery window's end (a B switches its own at once)."""
    sure: dict[int, int] = {}
    unsure: dict[int, set[int | None]] = {}
    for ms, node, frequency in log:
        if ms > at + 0.5:
            break
        if ms + window[1] + 0.5 < at:
            unsure.pop(node, None)
        else:
            unsure.setdefault(node, {sure.get(node)}).add(frequency)
        if frequency is None:
            sure.pop(node, None)
        else:
            sure[node] = frequency
    return sure, unsure


def _explained(nav, transfer, spots, column, fixed: list[int], maybe: list[int]) -> bool:
    """Some choice of the undecided actuators gives these codes at every listener."""
    a, m, ra = (float(nav.params[key]) for key in ("a", "m", "ra"))
    positions = nav.scenario.geometry.positions
    base = _field(positions[fixed], spots, a, m, ra).sum(axis=0)
    each = _field(positions[maybe], spots, a, m, ra)  # (undecided, listeners)
    chosen = np.array(list(itertools.product((0.0, 1.0), repeat=len(maybe))))
    values = base + (chosen @ each if maybe else np.zeros((1, len(spots))))
    return bool(transfer.matches(column, values).all(axis=1).any())


def _listeners(point, count: int, rho: float) -> list[tuple[float, float]]:
    """The centre, then listener j at angle 2 pi (j - 1) / N on the circle of radius rho."""
    ring = [2 * math.pi * j / count for j in range(count)]
    return [tuple(point)] + [
        (point[0] + rho * math.cos(angle), point[1] + rho * math.sin(angle)) for angle in ring
    ]


def _field(sources: np.ndarray, spots: np.ndarray, a: float, m: float, ra: float) -> np.ndarray:
    """Eq. 1 of each source at each listener: a d^-m within r_a, else 0 (sources x spots)."""
    if len(sources) == 0:
        return np.zeros((0, len(spots)))
    distance = np.sqrt(((sources[:, None, :] - spots[None, :, :]) ** 2).sum(axis=2))
    with np.errstate(over="ignore", divide="ignore"):
        strength = a * np.maximum(distance, _MIN_DISTANCE) ** -m
    return np.where(distance <= ra, strength, 0.0)


@dataclass(frozen=True)
class Transfer:
    """The listener ADC's transfer as the README states it: ``linear``, the code
    proportional to the field up to full scale; ``log``, proportional to dB over the
    dynamic range below full scale; rounded, and clipped to 0..2^bits - 1."""

    KEYS = ("bits", "transfer", "full_scale", "dynamic_range_db")
    bits: int
    transfer: str
    full_scale: float
    dynamic_range_db: float

    def ideal(self, values: np.ndarray) -> np.ndarray:
        top = (1 << self.bits) - 1
        if self.transfer == "linear":
            return values / self.full_scale * top
        with np.errstate(divide="ignore", invalid="ignore"):
            db = 10 * np.log10(values / self.full_scale)
        return np.where(values > 0, (1 + db / self.dynamic_range_db) * top, -np.inf)

    def matches(self, codes: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Whether each code is that of its value, allowing the rounding of a value on a
        half code (codes broadcast against values)."""
        top, ideal = (1 << self.bits) - 1, self.ideal(values)
        slack = 0.5 + 1e-6
        return np.where(
            codes == 0,
            ~(ideal >= slack),
            np.where(codes == top, ideal >= top - slack, np.abs(ideal - codes) <= slack),
        )
