"""Node faults of a mission: crash, reboot, removal, at a time or at a UGV step.

A fault names a node id, a role of the current triplet (``A``, ``B``, ``C``), or a
seeded random share of the running nodes. The injector decides when a fault is due and
which nodes it hits; the field it acts on applies it: in one process the ``Network``
itself (the injector runs as a device and an observer of the runtime), in a rehearsal
the master's view of the field, which publishes each fault as a ``SIM_EVENT`` frame
that the node programs obey. Every fault applied is recorded (scenario and trace). A
new kind of fault is one function and one entry of ``FAULT_KINDS`` (and its code in
the DBC's ``SimEvent`` table).
"""

from __future__ import annotations

import random
import re
from collections.abc import Callable, Collection
from dataclasses import asdict, dataclass
from typing import Protocol

from wsan_nav.dbc import SIM_SENDER
from wsan_nav.dbc.protocol import choices
from wsan_nav.firmware.frames import Codec
from wsan_nav.tools.network import Network
from wsan_nav.ugv.plant.deployment import Deployment


class Field(Protocol):
    """What faults act on: the nodes, which are down or removed, crash and reboot."""

    deployment: Deployment
    down: set[int]
    removed: set[int]

    @property
    def nodes(self) -> Collection[int]: ...

    def crash(self, node: int) -> None: ...

    def reboot(self, node: int) -> None: ...


#: (kind, node, ms, step) -> the fault made known: a SIM_EVENT in the trace or on the bus
Publish = Callable[[str, int, int, int], None]


def _crash(network: Field, node: int) -> bool:
    """Power lost: the node stops, and may be rebooted later."""
    network.crash(node)
    return True


def _reboot(network: Field, node: int) -> bool:
    """Power back with empty RAM (a running node is power-cycled); a removed node is
    gone for good: nothing to reboot (the fault is reported as never applied)."""
    if node in network.removed:
        return False
    if node not in network.down:
        network.crash(node)
    network.reboot(node)
    return True


def _remove(network: Field, node: int) -> bool:
    """Taken out of the field: it stops like a crash, and never comes back."""
    network.crash(node)
    network.removed.add(node)
    return True


#: fault kind -> how it is applied to a node (False: it cannot be, now or ever)
FAULT_KINDS: dict[str, Callable[[Field, int], bool]] = {
    "crash": _crash,
    "reboot": _reboot,
    "remove": _remove,
}
EVENT_CODES = {name.lower(): code for name, code in choices("SIM_EVENT", "Event").items()}
EVENT_KINDS = {code: kind for kind, code in EVENT_CODES.items()}
_SPEC = re.compile(
    rf"^(?P<kind>{'|'.join(FAULT_KINDS)}):(?P<target>\d+|[ABC]|random(?P<share>\d+(\.\d+)?)%)"
    r"@(?:(?P<ms>\d+)ms|step(?P<step>\d+))$"
)


@dataclass(frozen=True)
class NodeFault:
    """One planned fault."""

    kind: str
    target: str  # a node id, "A", "B", "C" or "random"
    at_ms: int | None = None
    at_step: int | None = None
    share: float = 0.0  # for "random": the fraction of running non-target nodes

    def __str__(self) -> str:
        """The fault as ``parse_fault`` reads it."""
        target = f"random{100 * self.share:g}%" if self.target == "random" else self.target
        when = f"{self.at_ms}ms" if self.at_ms is not None else f"step{self.at_step}"
        return f"{self.kind}:{target}@{when}"


def parse_fault(text: str) -> NodeFault:
    """``KIND:TARGET@WHEN``, e.g. ``crash:17@500ms``, ``remove:B@step40``,
    ``crash:random5%@step30``, ``reboot:12@900ms``."""
    match = _SPEC.match(text.strip())
    if match is None:
        raise ValueError(
            f"bad fault {text!r}: expected KIND:TARGET@WHEN, e.g. crash:17@500ms, "
            f"remove:B@step40, crash:random5%@step30 (KIND {'|'.join(FAULT_KINDS)})"
        )
    share = float(match["share"]) / 100 if match["share"] else 0.0
    target = "random" if match["share"] else match["target"]
    at_ms = int(match["ms"]) if match["ms"] else None
    at_step = int(match["step"]) if match["step"] else None
    if not 0 < share <= 1 and target == "random":
        raise ValueError(f"bad fault {text!r}: the random share must be in (0, 100]%")
    return NodeFault(match["kind"], target, at_ms, at_step, share)


def check_faults(faults: list[NodeFault], nodes: int, navigation: bool) -> None:
    """Refuse, before a run starts, a fault that could never apply: a node id not in
    the field, or (``navigation`` False: Algorithm 1 alone, no UGV) a fault on a
    triplet role or at a UGV step."""
    for fault in faults:
        if fault.target.isdigit() and int(fault.target) >= nodes:
            raise ValueError(f"{fault}: no node {fault.target} (the field has 0..{nodes - 1})")
        if not navigation and (fault.target in ("A", "B", "C") or fault.at_step is not None):
            raise ValueError(f"{fault}: without a UGV there is no triplet and no step")


class FaultInjector:
    """Applies planned faults to ``field`` when their time (``clock``) or step comes."""

    def __init__(
        self,
        field: Field,
        faults: list[NodeFault],
        seed: int,
        clock: Callable[[], int],
        publish: Publish | None = None,
    ) -> None:
        self.field = field
        self.pending = list(faults)
        #: came due, but could not apply: each with the removed nodes it named
        self.refused: list[tuple[NodeFault, list[int]]] = []
        self.applied: list[dict] = []
        self.steps: Callable[[], int] = lambda: 0
        self.triplet: Callable[[], dict[str, int | None]] = dict
        self._clock = clock
        self.origin_ms = 0  # when the field powered on: faults at a time count from there
        self._rng = random.Random(f"{seed}:node-faults")
        self._publish = publish

    # a device of the scheduler (for faults at a time) and an observer (at a step)
    def setup(self) -> None:
        pass

    def loop(self) -> None:
        self()

    def wake_at(self) -> int | None:
        times = [self.origin_ms + f.at_ms for f in self.pending if f.at_ms is not None]
        return min(times) if times else None

    def __call__(self) -> None:
        if not self.pending:
            return
        now, step = self._clock(), self.steps()
        due = [
            f
            for f in self.pending
            if (f.at_ms is not None and now >= self.origin_ms + f.at_ms)
            or (f.at_step is not None and step >= f.at_step)
        ]
        for fault in due:
            refused = []
            for node in self._resolve(fault):
                if FAULT_KINDS[fault.kind](self.field, node):
                    self._record(fault.kind, node, now, step)
                else:
                    refused.append(node)
            self.pending.remove(fault)
            if refused:
                self.refused.append((fault, refused))

    def _resolve(self, fault: NodeFault) -> list[int]:
        field = self.field
        if fault.target in ("A", "B", "C"):
            node = self.triplet().get(fault.target)
            return [] if node is None else [node]
        if fault.target == "random":
            running = sorted(
                n for n in field.nodes if n not in field.down and n not in field.deployment.targets
            )
            count = max(1, round(fault.share * field.deployment.n))
            return self._rng.sample(running, min(count, len(running)))
        node = int(fault.target)
        if node not in field.nodes:
            raise ValueError(f"fault on node {node}: no such node")
        return [node]

    def _record(self, kind: str, node: int, now: int, step: int) -> None:
        self.applied.append({"kind": kind, "node": node, "at_ms": now, "at_step": step})
        if self._publish is not None:
            self._publish(kind, node, now, step)

    def never_applied(self) -> list[NodeFault]:
        """Planned faults that did not happen: not yet due, or refused when due."""
        return [fault for fault, _ in self.refused] + self.pending

    def to_json(self) -> dict:
        """What was planned and what happened, for the scenario file; ``refused``: the
        faults that came due on removed nodes, and those nodes (why they never applied)."""
        return {
            "pending": [asdict(f) for f in self.never_applied()],
            "applied": self.applied,
            "refused": [{"fault": str(f), "removed": nodes} for f, nodes in self.refused],
        }


def never_applied_reasons(pending: list[str], refused: list[dict], end: str) -> list[str]:
    """Each planned fault that never applied (``pending``, as ``str(NodeFault)``), with
    why: a node it named was removed before it came due (``refused``, as ``to_json``
    gives them), or the mission ended first (at ``end``)."""
    removed = {entry["fault"]: entry["removed"] for entry in refused}
    return [
        f"{fault} (node {', '.join(map(str, removed[fault]))} was removed before it)"
        if fault in removed
        else f"{fault} (the mission ended first, at {end})"
        for fault in pending
    ]


def sim_event(codec: Codec, kind: str, node: int, step: int):
    """The ``SIM_EVENT`` frame of a fault (its step saturates at the signal's 16 bits)."""
    event, step = EVENT_CODES[kind], min(step, 65535)
    return codec.encode("SIM_EVENT", SIM_SENDER, Event=event, Node=node, Step=step)


def delivery_counters(network: Network) -> dict:
    """What the channel faults did to the deliveries of an in-process run."""
    hals = network.hals.values()
    links = [hal.link for hal in hals if getattr(hal, "link", None) is not None]
    return {
        "deliveries_lost": sum(link.lost for link in links),
        "deliveries_duplicated": sum(link.duplicated for link in links),
        "deliveries_reordered": sum(link.reordered for link in links),
        "frames_missed_while_down": sum(getattr(hal, "frames_missed", 0) for hal in hals),
    }


def attach(network: Network, faults: list[NodeFault], seed: int) -> FaultInjector:
    """Register an injector with the network's runtime (time and step faults)."""
    recorders = network.recorders

    def publish(kind: str, node: int, now: int, step: int) -> None:
        frame = sim_event(network.codec, kind, node, step)
        for recorder in recorders:
            recorder.event(frame.can_id, frame.data, now / 1000.0)

    clock = network.runtime.clock
    injector = FaultInjector(network, faults, seed, clock, publish if recorders else None)
    network.last_fault_ms = max((f.at_ms for f in faults if f.at_ms is not None), default=0)
    if faults:
        network.runtime.watch(injector)
    return injector
